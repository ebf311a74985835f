"""The environment map: lookups (Mitsuba's texel positions), sampling χ² against its pdf (plain
and MIS-compensated, rotated), support where bilinear interpolation lights a cell, light and
BSDF sampling agreeing on a lit plane, the MIS-compensation refusal, loading."""
import math

import pytest
import torch

from mcrender.camera import PerspectiveCamera, look_at
from mcrender.errors import ConfigError
from mcrender.lights import EnvironmentMap
from mcrender.render import render
from mcrender.scene import Scene, Shape
from mcrender.scene.shapes import rectangle
from mcrender.scene.transform import rotate
from mcrender.testing import chi2_sphere_test

G = torch.Generator().manual_seed(5)
DATA = torch.rand(8, 16, 3, generator=G) * 2
DATA[2, 5] = torch.tensor([40.0, 30.0, 20.0])


def test_lookup_at_texel_positions():
    em = EnvironmentMap(data=DATA)
    H, W = 8, 16
    # column i is centred at u = (i + 1/2) / W, row j at v = j / (H - 1): direction of (u, v)
    def d(u, v):
        th, ph = math.pi * v, 2 * math.pi * u
        return [math.sin(th) * math.sin(ph), math.cos(th), -math.sin(th) * math.cos(ph)]
    dirs = torch.tensor([d((5 + 0.5) / W, 2 / (H - 1)), d((0 + 0.5) / W, 3 / (H - 1)), d(0.0, 3 / (H - 1))])
    L = em.eval(dirs)
    assert torch.allclose(L[0], DATA[2, 5], rtol=1e-4)
    assert torch.allclose(L[1], DATA[3, 0], rtol=1e-4)
    assert torch.allclose(L[2], (DATA[3, 0] + DATA[3, W - 1]) / 2, rtol=1e-4)  # the seam wraps


@pytest.mark.parametrize("comp", [False, True])
def test_sampling_matches_pdf_chi2(comp):
    em = EnvironmentMap(data=DATA, to_world=rotate([1, 1, 0], 40), mis_compensation=comp)

    def sample(n):
        s = em.sample(torch.rand(n, 2), torch.ones(n))
        return s["wi"], s["pdf"] > 0
    r = chi2_sphere_test(sample, lambda w: em.pdf(w, 1.0), n=400_000, res_theta=24, res_phi=48, n_tests=2)
    assert r.passed, str(r)
    assert abs(r.integral - 1) < 5e-3, str(r)


def test_the_density_covers_every_lit_direction():
    """A map black but for one texel: bilinear interpolation lights the neighbouring cells too,
    and the density must be positive there (a density over the texel alone would lose them)."""
    d = torch.zeros(8, 16, 3)
    d[3, 7] = 1.0
    em = EnvironmentMap(data=d)
    w = torch.nn.functional.normalize(torch.randn(200_000, 3, generator=G), dim=-1)
    lit = em.eval(w).amax(-1) > 0
    assert lit.sum() > 100 and (em.pdf(w[lit], 1.0) > 0).all()


def _plane(env):
    cam = PerspectiveCamera(look_at([0, 2, 2], [0, 0, 0], [0, 1, 0]), 40, "x", 8, 8)
    from mcrender.bsdf import Lambertian
    return Scene([Shape("floor", rectangle().transformed(rotate([1, 0, 0], -90)), "m")], {"m": Lambertian(0.7)},
                 cam, environment=env)


def test_light_and_bsdf_sampling_agree_and_compensation_needs_mis():
    """Irradiance from a peaked map on a plane, by light sampling alone and by BSDF sampling
    alone (block z-test, whole image); MIS with compensation agrees too, light sampling alone
    with compensation is refused."""
    sc = _plane(EnvironmentMap(data=DATA, to_world=rotate([0, 1, 0], 30)))
    est = lambda **kw: {"type": "direct", "estimator": kw}  # noqa: E731
    a = render(sc, est(direction=None, light="solid_angle", heuristic=None), spp=256, seed=1)
    b = render(sc, est(direction="bsdf", light=None, heuristic=None), spp=1024, seed=2)
    z = (a.image.double().mean() - b.image.double().mean()) / math.sqrt(
        float(a.variance_of_mean().double().mean() + b.variance_of_mean().double().mean()) / 64)
    assert abs(z) < 4, z
    sc2 = _plane(EnvironmentMap(data=DATA, to_world=rotate([0, 1, 0], 30), mis_compensation=True))
    c = render(sc2, "direct", spp=256, seed=3)
    zc = (c.image.double().mean() - b.image.double().mean()) / math.sqrt(
        float(c.variance_of_mean().double().mean() + b.variance_of_mean().double().mean()) / 64)
    assert abs(zc) < 4, zc
    with pytest.raises(ConfigError, match="mis_compensation"):
        render(sc2, est(direction=None, light="solid_angle", heuristic=None), spp=1)


def test_envmap_loads_from_xml_and_yaml(tmp_path):
    from mcrender.io import write_exr
    from mcrender.scene import load_scene
    write_exr(tmp_path / "sky.exr", DATA)
    (tmp_path / "s.xml").write_text("""<scene version="3.0.0"><sensor type="perspective"><float name="fov" value="40"/>
      <film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/></film></sensor>
      <emitter type="envmap"><string name="filename" value="sky.exr"/><float name="scale" value="2"/>
      <transform name="to_world"><rotate y="1" angle="90"/></transform></emitter><shape type="rectangle"/></scene>""")
    sc = load_scene(tmp_path / "s.xml")
    assert sc.environment.name == "envmap" and float(sc.environment.scale) == 2.0
    assert torch.allclose(sc.environment.R, rotate([0, 1, 0], 90)[:3, :3].float(), atol=1e-6)
    (tmp_path / "s.yaml").write_text("""camera: {fov: 40, width: 4, height: 4, to_world: {look_at: {origin: [0, 0, 3], target: [0, 0, 0], up: [0, 1, 0]}}}
shapes: [{type: rectangle}]
lights: [{type: envmap, filename: sky.exr, to_world: {rotate: {axis: [0, 1, 0], angle: 90}}}]
""")
    assert torch.allclose(load_scene(tmp_path / "s.yaml").environment.R, sc.environment.R)
    (tmp_path / "s.yaml").write_text((tmp_path / "s.yaml").read_text().replace("sky.exr", "nope.exr"))
    with pytest.raises(ConfigError, match="nope.exr"):
        load_scene(tmp_path / "s.yaml")

"""Normal mapping: a flat map is the nested material itself; a tilted map samples what its pdf
says (χ²), weights are eval / pdf, light and BSDF sampling agree on a normal-mapped plane (the
values against Mitsuba, with its flip and bump-terminator terms, are in test_mitsuba_parity)."""
import math

import torch

from mcrender.bsdf import build_bsdf
from mcrender.shading import ShadingPoint
from mcrender.testing import chi2_sphere_test
from mcrender.types import Interaction


def _sp(n, wo):
    nrm = torch.tensor([[0.0, 0.0, 1.0]]).expand(n, 3)
    si = Interaction(p=torch.zeros(n, 3), ng=nrm, ns=nrm, uv=torch.full((n, 2), 0.3), t=torch.ones(n),
                     prim=torch.zeros(n, dtype=torch.long), shape=torch.zeros(n, dtype=torch.long),
                     valid=torch.ones(n, dtype=torch.bool), eps=torch.zeros(n),
                     dpdu=torch.tensor([[1.0, 0.0, 0.0]]).expand(n, 3))
    return ShadingPoint.make(si, wo.expand(n, 3), torch.zeros(n, dtype=torch.long))


def _nm(c, inner):
    return build_bsdf({"type": "normalmap", "normalmap": {"type": "bitmap", "data": torch.tensor(c).expand(2, 2, 3)},
                       "bsdf": inner})


def test_a_flat_map_is_the_nested_material():
    inner = {"type": "roughconductor", "alpha": 0.3}
    b, ref = _nm([0.5, 0.5, 1.0], inner), build_bsdf(inner)
    n = 2000
    wo = torch.nn.functional.normalize(torch.tensor([[0.4, 0.1, 0.9]]), dim=-1)
    sp = _sp(n, wo)
    wi = torch.nn.functional.normalize(torch.randn(n, 3, generator=torch.Generator().manual_seed(1)), dim=-1)
    (f, p), (f0, p0) = b.eval_pdf(sp, wi), ref.eval_pdf(sp, wi)
    assert torch.allclose(f, f0, atol=1e-6) and torch.allclose(p, p0, atol=1e-5)


def test_tilted_map_samples_its_pdf_and_weights_are_eval_over_pdf():
    b = _nm([0.75, 0.5, 0.93], {"type": "diffuse", "reflectance": 0.6})
    wo = torch.nn.functional.normalize(torch.tensor([[-0.3, 0.2, 0.9]]), dim=-1)

    def sample(m):
        s = b.sample(_sp(m, wo), torch.rand(m), torch.rand(m, 2))
        return s.wi, s.pdf > 0
    r = chi2_sphere_test(sample, lambda w: b.pdf(_sp(w.shape[0], wo), w), n=300_000, res_theta=24, res_phi=48)
    assert r.passed, str(r)
    n = 5000
    sp = _sp(n, wo)
    s = b.sample(sp, torch.rand(n), torch.rand(n, 2))
    ok = s.pdf > 0
    f, p = b.eval_pdf(sp, s.wi)
    assert torch.allclose(s.weight[ok], f[ok] / p[ok, None], rtol=1e-4, atol=1e-6)
    assert (s.weight[~ok] == 0).all() and ok.float().mean() > 0.8


def test_light_and_bsdf_sampling_agree_on_a_normal_mapped_plane():
    from mcrender.camera import PerspectiveCamera, look_at
    from mcrender.lights import ConstantEnvironment
    from mcrender.render import render
    from mcrender.scene import Scene, Shape
    from mcrender.scene.shapes import rectangle
    g = torch.Generator().manual_seed(2)
    n = torch.nn.functional.normalize(torch.randn(4, 4, 3, generator=g) * torch.tensor([0.4, 0.4, 0.0]) +
                                      torch.tensor([0.0, 0.0, 1.0]), dim=-1)
    b = build_bsdf({"type": "normalmap", "normalmap": {"type": "bitmap", "data": (n + 1) / 2},
                    "bsdf": {"type": "roughconductor", "alpha": 0.2}})
    cam = PerspectiveCamera(look_at([0, -2, 2], [0, 0, 0], [0, 0, 1]), 30, "x", 8, 8)
    sc = Scene([Shape("plate", rectangle(), "m")], {"m": b}, cam, environment=ConstantEnvironment(1.0))
    est = lambda **kw: {"type": "direct", "estimator": kw}  # noqa: E731
    a = render(sc, est(direction=None, light="solid_angle", heuristic=None), spp=1024, seed=1)
    c = render(sc, est(direction="bsdf", light=None, heuristic=None), spp=512, seed=2)
    ma, mc = float(a.image.double().mean()), float(c.image.double().mean())
    se = math.sqrt(float(a.variance_of_mean().double().mean() + c.variance_of_mean().double().mean()) / 64)
    assert abs(ma - mc) < 4 * se and ma > 0.3, (ma, mc, se)


def test_sample_weights_carry_the_normal_maps_gradient():
    """E[weight] of BSDF sampling, differentiated through the texels: autograd of the sample
    weights (choices detached) against central differences of the albedo-like mean, with
    common random numbers; a weight without the re-weighting would have no gradient."""
    n = 100_000
    wo = torch.nn.functional.normalize(torch.tensor([[0.5, 0.0, 0.8]]), dim=-1)
    u1, u2 = torch.rand(n, generator=torch.Generator().manual_seed(3)), torch.rand(n, 2, generator=torch.Generator().manual_seed(4))

    def mean_weight(c, grad=False):
        b = _nm(c, {"type": "diffuse", "reflectance": 0.8})
        if grad:
            b.set_param("normalmap.data", b.params()["normalmap.data"].clone().requires_grad_(True))
        s = b.sample(_sp(n, wo), u1, u2)
        return s.weight[:, 0].mean(), b
    m, b = mean_weight([0.7, 0.5, 0.9], grad=True)
    g, = torch.autograd.grad(m, b.params()["normalmap.data"])
    h = 1e-3
    with torch.no_grad():
        fd = (float(mean_weight([0.7 + h, 0.5, 0.9])[0]) - float(mean_weight([0.7 - h, 0.5, 0.9])[0])) / (2 * h)
    got = float(g[..., 0].sum())
    assert abs(fd) > 1e-3 and abs(got - fd) < 0.1 * abs(fd) + 2e-3, (got, fd)

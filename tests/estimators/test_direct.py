"""Direct-lighting estimators as plain functions: analytic irradiance, agreement, MIS variance."""
import math

import pytest
import torch

from mcrender.bsdf import Lambertian, RoughConductor
from mcrender.estimators import PRESETS, estimate_direct, estimator_config
from mcrender.lights import PointLight
from mcrender.sampler import Sampler
from mcrender.scene import Scene, Shape
from mcrender.scene.shapes import disk, rectangle
from mcrender.scene.transform import scale, translate
from tests.helpers import points_on_plane, polygon_irradiance, shading_points


def GGXConductor(*a, **k):  # the GGX rough conductor (the class defaults to Beckmann, as Mitsuba)
    return RoughConductor(*a, distribution="ggx", **k)


R = 0.6
ESTIMATORS = ["uniform", "cosine", "bsdf", "light_area", "light_solid_angle", "mis_balance", "mis_power",
              "mis_mean", "mis_maximum", "mis_cutoff", "mis_onesample"]


def light_over_plane(kind="rect", h=1.0, Le=2.0, bsdf=None):
    shape = rectangle() if kind == "rect" else disk(48)
    # emitter facing down (-z) at height h, plane z = 0 facing up
    m = translate([0.2, -0.1, h]) @ scale([0.8, 0.5, 1.0] if kind == "rect" else [0.7, 0.7, 1.0])
    light = shape.flipped().transformed(m.float())
    plane = rectangle().transformed(scale([20.0, 20.0, 1.0]).float())
    bs = {"plane": bsdf or Lambertian(R), "black": Lambertian(0.0)}
    return Scene([Shape("plane", plane, "plane"), Shape("light", light, "black", torch.full((3,), Le))], bs), light


@pytest.mark.parametrize("est", ESTIMATORS)
@pytest.mark.parametrize("kind", ["rect", "disk"])
def test_analytic_irradiance(est, kind):
    scene, light = light_over_plane(kind)
    x = [0.1, 0.3, 0.0]
    if kind == "rect":
        poly = (torch.tensor([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * torch.tensor([0.8, 0.5]) + torch.tensor([0.2, -0.1]))
    else:
        ang = torch.arange(48) * 2 * math.pi / 48
        poly = torch.stack([torch.cos(ang), torch.sin(ang)], -1) * 0.7 + torch.tensor([0.2, -0.1])
    poly3 = torch.cat([poly, torch.ones(poly.shape[0], 1)], -1)
    E = polygon_irradiance(x, [0, 0, 1], poly3, Le=2.0)
    expected = R / math.pi * E
    n = 200_000
    si = points_on_plane(x, count=n)
    wo = torch.tensor([[0.3, 0.0, 1.0]]) / math.sqrt(1.09)
    L = estimate_direct(scene, shading_points(scene, si, wo.expand(n, 3)), Sampler(11), est)[:, 0].double()
    mean, se = float(L.mean()), float(L.std()) / math.sqrt(n)
    assert abs(mean - expected) < 4.5 * se + 1e-4 * expected, (est, mean, expected, se)


def test_rectangle_formula_matches_lambert():
    a, b, h = 0.8, 0.5, 1.0
    x, y = a / h, b / h
    E_closed = 2 * (x / math.sqrt(1 + x * x) * math.atan(y / math.sqrt(1 + x * x)) +
                    y / math.sqrt(1 + y * y) * math.atan(x / math.sqrt(1 + y * y)))
    poly = [[-a, -b, h], [a, -b, h], [a, b, h], [-a, b, h]]
    assert abs(polygon_irradiance([0, 0, 0], [0, 0, 1], poly) - E_closed) < 1e-9


def _variance(scene, x, wo, est, n=100_000, seed=3):
    si = points_on_plane(x, count=n)
    L = estimate_direct(scene, shading_points(scene, si, wo.expand(n, 3)), Sampler(seed), est)[:, 0].double()
    return float(L.mean()), float(L.var())


def _check_mis(v):
    """Veach's bound for balance MIS with n = (1, 1): V[F] <= V_best / 2 + (1 - 1/2) μ²; within a
    small factor of the better single strategy up to a relative variance of 1e-3 (where the best
    strategy is nearly noise-free, the additive term of the bound dominates); far from the worse."""
    best = min(v["bsdf"][1], v["light"][1])
    worst = max(v["bsdf"][1], v["light"][1])
    mu2 = v["bsdf"][0] ** 2
    for e in ("mis_balance", "mis_power"):
        assert v[e][1] <= best / 2 + 0.5 * mu2, (e, v)
        assert v[e][1] < 2.0 * best + 1e-3 * mu2, (e, v)
        assert v[e][1] < 0.1 * worst, (e, v)


def test_mis_variance_close_to_best_strategy():
    wo = torch.tensor([[0.5, 0.0, 0.866]])
    # glossy plate + large light: BSDF sampling wins
    glossy, _ = light_over_plane("rect", h=0.5, Le=1.0, bsdf=GGXConductor(0.2))
    glossy.shapes[1].mesh = glossy.shapes[1].mesh.transformed(scale([2.0, 2.0, 1.0]).float())
    glossy.prepare(force=True)
    v = {e: _variance(glossy, [-0.2, 0.0, 0.0], wo, e) for e in ("bsdf", "light", "mis_balance", "mis_power")}
    assert v["bsdf"][1] < v["light"][1]
    _check_mis(v)
    # diffuse plate + tiny light: light sampling wins
    diffuse, _ = light_over_plane("disk", h=1.0, Le=2000.0)
    diffuse.shapes[1].mesh = diffuse.shapes[1].mesh.transformed(
        (translate([0.2, -0.1, 1.0]) @ scale([0.02, 0.02, 1.0]) @ translate([-0.2, 0.1, -1.0])).float())
    diffuse.prepare(force=True)
    v = {e: _variance(diffuse, [0.0, 0.0, 0.0], wo, e) for e in ("bsdf", "light", "mis_balance", "mis_power")}
    assert v["light"][1] < v["bsdf"][1]
    _check_mis(v)


def test_multi_sample_counts_and_delta_lights():
    """n_light samples of a point light scale exactly (Mitsuba's direct has a bug here)."""
    plane = rectangle().transformed(scale([5.0, 5.0, 1.0]).float())
    I, h = 3.0, 1.5
    scene = Scene([Shape("plane", plane, "d")], {"d": Lambertian(R)},
                  point_lights=[PointLight(torch.tensor([0.0, 0.0, h]), torch.full((3,), I))])
    x = [0.4, 0.0, 0.0]
    d2 = 0.16 + h * h
    expected = R / math.pi * I * (h / math.sqrt(d2)) / d2
    wo = torch.tensor([[0.0, 0.0, 1.0]])
    for nl, nd in ((1, 1), (4, 1), (4, 3), (1, 0)):
        cfg = estimator_config("mis_power", n_light=nl, n_dir=nd) if nd else estimator_config("light", n_light=nl)
        L = estimate_direct(scene, shading_points(scene, points_on_plane(x, count=64), wo.expand(64, 3)), Sampler(0), cfg)
        assert torch.allclose(L, torch.full_like(L, expected), rtol=1e-4), (nl, nd)


def test_estimator_config_errors():
    from mcrender.errors import ConfigError
    with pytest.raises(ConfigError):
        estimator_config("nonsense")
    with pytest.raises(ConfigError):
        estimator_config({"preset": "mis", "heuristc": "power"})
    with pytest.raises(ConfigError):
        estimator_config({"direction": None, "light": None})
    assert estimator_config({"preset": "mis", "heuristic": "balance", "n_light": 2}).n_light == 2
    assert set(ESTIMATORS) <= set(PRESETS)


@pytest.mark.parametrize("preset", ["mis_balance", "mis_power"])
def test_the_light_sum_inside_the_emission_stage_equals_the_general_sum(monkeypatch, preset):
    """estimate_direct with one light and one direction sample (MIS) adds the light sample's
    shadowed contribution inside the emission stage: the same values as the general sum
    (light, then direction), bit for bit."""
    from mcrender.estimators import direct as D
    scene, _ = light_over_plane("rect")
    n = 4096
    si = points_on_plane([0.1, 0.3, 0.0], count=n)
    wo = (torch.tensor([[0.3, 0.0, 1.0]]) / math.sqrt(1.09)).expand(n, 3)
    sp = shading_points(scene, si, wo)
    fused_sum = D.estimate_direct(scene, sp, Sampler(5), preset)
    monkeypatch.setattr(D, "LIGHT_IN_EMISSION_STAGE", False)
    general = D.estimate_direct(scene, sp, Sampler(5), preset)
    assert torch.equal(fused_sum, general) and float(general.abs().sum()) > 0


def test_the_emission_stage_without_its_hits_gives_the_same_emission():
    """estimate_direct asks the emission stage for its weighted emission alone (with_hit=False:
    the hit interactions, ~60 bytes a row of a fused stage's results, are not returned); the
    emission is the same bits as with them, and emission_along still returns both."""
    from mcrender.estimators import direct as D
    from mcrender.estimators.techniques import sample_direction
    scene, _ = light_over_plane("rect")
    n = 4096
    si = points_on_plane([0.1, 0.3, 0.0], count=n)
    wo = (torch.tensor([[0.3, 0.0, 1.0]]) / math.sqrt(1.09)).expand(n, 3)
    sp = shading_points(scene, si, wo)
    cfg = estimator_config("mis_balance")
    bs = sample_direction(scene, sp, cfg.direction, Sampler(4))
    rays = D.spawn_direction_rays(sp.si, bs.wi)
    hits = D.closest_hits(scene, rays)
    c1, hit = D._emission_stage(scene, sp.si, rays, hits, bs, cfg, 1.0, 1.0)
    c2, none = D._emission_stage(scene, sp.si, rays, hits, bs, cfg, 1.0, 1.0, False)
    assert none is None and hit is not None and bool(hit.valid.any())
    assert torch.equal(c1, c2) and float(c1.abs().sum()) > 0

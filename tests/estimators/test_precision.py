"""Tests with power: estimates precise enough that a 1% error is at least 4σ.

- irradiance from a rectangle light tilted by 50° against the receiver (so cos θ at the light
  and at the receiver differ and an area ↔ solid-angle Jacobian mix-up shows), exact by
  Lambert's polygon formula; 400 000 samples at one point per estimator (2.4M for direction
  sampling alone);
- the white furnace truncated at depth 3 (L = Le (1 + a + a²)), 65 536 camera samples.
False-failure probability per check: two-sided 4.5σ, about 7e-6 (independent fixed seeds).
"""
import math

import pytest
import torch

from mcrender.bsdf import Lambertian
from mcrender.estimators import estimate_direct
from mcrender.render import render
from mcrender.sampler import Sampler
from mcrender.scene import Scene, Shape
from mcrender.scene.shapes import rectangle
from mcrender.scene.transform import rotate, scale, translate
from tests.helpers import furnace, points_on_plane, polygon_irradiance, shading_points

R, LE, ALB = 0.6, 3.0, 0.6
X = [0.15, -0.1, 0.0]
Z_MAX = 4.5


def tilted_light_scene():
    m = translate([0.3, 0.2, 1.0]) @ rotate([1, 0, 0], 50.0) @ scale([0.6, 0.4, 1.0])
    light = rectangle().flipped().transformed(m.float())
    plane = rectangle().transformed(scale([20.0, 20.0, 1.0]).float())
    bs = {"plane": Lambertian(R), "black": Lambertian(0.0)}
    scene = Scene([Shape("plane", plane, "plane"), Shape("light", light, "black", torch.full((3,), LE))], bs)
    corners = (m.double() @ torch.tensor([[-1, -1, 0, 1], [1, -1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1]],
                                         dtype=torch.float64).T).T[:, :3]
    return scene, R / math.pi * polygon_irradiance(X, [0, 0, 1], corners, Le=LE)


def irradiance_z(est, n=400_000, seed=21):
    """z-score and relative error of the direct estimate against the exact value."""
    scene, expected = tilted_light_scene()
    wo = torch.tensor([[0.2, -0.3, 0.93]])
    wo = wo / wo.norm()
    sp = shading_points(scene, points_on_plane(X, count=n), wo.expand(n, 3))
    L = estimate_direct(scene, sp, Sampler(seed), est)[:, 0].double()
    mean, se = float(L.mean()), float(L.std()) / math.sqrt(n)
    return (mean - expected) / max(se, 1e-300), se / expected, (mean, expected)


def furnace_z(integ, spp=4096, seed=31):
    scene = furnace(ALB, 1.0, res=4)
    res = render(scene, integ, spp=spp, seed=seed, moments=True)
    expected = 1.0 + ALB + ALB ** 2
    mean = float(res.image.double().mean())
    se = math.sqrt(max(float(res.second_moment.double().mean()) - mean ** 2, 0.0) / res.samples)
    return (mean - expected) / max(se, 1e-12), se / expected, (mean, expected)


IRRADIANCE = ["light_area", "light_solid_angle", "mis_balance", "mis_power", "mis_onesample", "bsdf", "cosine"]
FURNACE = ["light", "mis", "mis_balance", "mis_onesample", "uniform"]


def check_irradiance(est):
    # direction sampling finds the small light rarely: 2.4M samples keep its se at 0.2%
    z, rel_se, vals = irradiance_z(est, n=2_400_000 if est in ("bsdf", "cosine") else 400_000)
    assert abs(z) < Z_MAX, (est, z, vals)
    return rel_se


def check_furnace(est):
    z, rel_se, vals = furnace_z({"type": "path", "estimator": est, "max_depth": 3, "rr": "none"})
    assert abs(z) < Z_MAX, (est, z, vals)
    return rel_se


@pytest.mark.parametrize("est", IRRADIANCE)
def test_tilted_light_irradiance_is_exact_to_a_quarter_percent(est):
    rel_se = check_irradiance(est)
    assert rel_se < 0.0025, (est, rel_se)  # 1% is >= 4σ


@pytest.mark.parametrize("est", FURNACE)
def test_furnace_is_exact_to_a_quarter_percent(est):
    rel_se = check_furnace(est)
    assert rel_se < 0.0025, (est, rel_se)


def check_furnace_roulette(rr):
    """Unlimited depth with Russian roulette from depth 0: L = Le / (1 - a)."""
    scene = furnace(ALB, 1.0, res=4)
    res = render(scene, {"type": "path", "estimator": "mis", "max_depth": -1, "rr": rr, "rr_depth": 0},
                 spp=10240, seed=41, moments=True)
    mean = float(res.image.double().mean())
    se = math.sqrt(max(float(res.second_moment.double().mean()) - mean ** 2, 0.0) / res.samples)
    z = (mean - 1.0 / (1 - ALB)) / se
    assert abs(z) < Z_MAX, (rr, z, mean)
    return se / mean


@pytest.mark.parametrize("rr", ["albedo", "throughput"])
def test_furnace_with_roulette_is_exact_to_a_quarter_percent(rr):
    assert check_furnace_roulette(rr) < 0.0025  # 1% is >= 4σ


def check_environment(est, n=None, seed=51):
    """A diffuse plane under a constant sky: L = R · L_env exactly (upper hemisphere, no occluder).
    Uniform sphere sampling of the sky is noisy: 1.6M samples keep its se near 0.1%."""
    n = n or (1_600_000 if est == "light" else 400_000)
    from mcrender.lights import ConstantEnvironment
    plane = rectangle().transformed(scale([20.0, 20.0, 1.0]).float())
    scene = Scene([Shape("plane", plane, "plane")], {"plane": Lambertian(R)},
                  environment=ConstantEnvironment(torch.full((3,), 2.0)))
    wo = torch.tensor([[0.3, 0.1, 0.95]])
    wo = wo / wo.norm()
    sp = shading_points(scene, points_on_plane([0.1, 0.0, 0.0], count=n), wo.expand(n, 3))
    L = estimate_direct(scene, sp, Sampler(seed), est)[:, 0].double()
    mean, se = float(L.mean()), float(L.std()) / math.sqrt(n)
    expected = R * 2.0
    # BSDF sampling of a diffuse plane under a constant sky is exact: every sample is R · L_env
    # (float32), so the standard error is floored at float32 round-off
    z = (mean - expected) / max(se, 1e-6 * expected)
    assert abs(z) < Z_MAX, (est, z, mean, expected)
    return se / expected


@pytest.mark.parametrize("est", ["light", "mis_power", "bsdf"])
def test_environment_is_exact_to_a_quarter_percent(est):
    assert check_environment(est) < 0.0025

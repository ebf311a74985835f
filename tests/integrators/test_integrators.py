"""Integrators: white furnace, truncated sums, agreement between estimators, deltas, the loop."""
import math

import pytest
import torch

from mcrender.bsdf import Lambertian, RoughConductor
from mcrender.camera import PerspectiveCamera, look_at
from mcrender.errors import ConfigError
from mcrender.integrators import make_integrator
from mcrender.lights import PointLight
from mcrender.render import render
from mcrender.scene import Scene, Shape
from mcrender.scene.shapes import rectangle
from mcrender.scene.transform import scale, translate
from tests.helpers import cornell, furnace


def GGXConductor(*a, **k):  # the GGX rough conductor (the class defaults to Beckmann, as Mitsuba)
    return RoughConductor(*a, distribution="ggx", **k)


A, LE = 0.6, 1.0


def overall(res):
    """Mean over all samples and its standard error (all pixels share one expectation)."""
    n = res.samples
    mean = float(res.image.mean())
    var = float(res.second_moment.mean()) - mean ** 2
    return mean, math.sqrt(max(var, 0.0) / n)


@pytest.mark.parametrize("integ", [
    {"type": "path", "estimator": "mis", "rr": "throughput", "rr_depth": 2},
    {"type": "path", "estimator": "bsdf", "rr": "albedo", "rr_depth": 0},
    {"type": "path", "estimator": "light", "rr": "albedo", "rr_depth": 1},
    {"type": "path", "estimator": "cosine", "rr": "throughput", "rr_depth": 1},
    {"type": "path", "estimator": "mis_balance", "rr": "throughput", "rr_depth": 3},
])
def test_white_furnace_unlimited(integ):
    scene = furnace(A, LE)
    res = render(scene, {**integ, "max_depth": -1}, spp=256, seed=1, moments=True)
    mean, se = overall(res)
    expected = LE / (1 - A)
    assert abs(mean - expected) < 4.5 * se + 1e-3, (mean, expected, se)
    assert res.invalid == 0


@pytest.mark.parametrize("est", ["bsdf", "mis", "mis_power", "light", "light_area", "uniform", "cosine", "mis_onesample"])
@pytest.mark.parametrize("depth", [1, 2, 4])
def test_white_furnace_truncated(est, depth):
    scene = furnace(A, LE)
    expected = LE * sum(A ** k for k in range(depth))
    res = render(scene, {"type": "path", "estimator": est, "max_depth": depth, "rr": "none"}, spp=64, seed=2,
                 moments=True)
    mean, se = overall(res)
    assert abs(mean - expected) < 4.5 * se + 1e-4, (mean, expected, se)
    if est in ("bsdf", "cosine"):  # ideal sampling of a constant integrand: every path weighs the same
        assert (res.image - expected).abs().max() < 1e-4 * expected


def test_white_furnace_direct_and_distribution():
    scene = furnace(A, LE)
    res = render(scene, {"type": "direct", "estimator": "mis"}, spp=64, seed=3, moments=True)
    mean, se = overall(res)
    assert abs(mean - LE * (1 + A)) < 4.5 * se + 1e-4
    for N, depth in ((2, 4), (3, 3)):
        integ = make_integrator({"type": "distribution", "branching": N, "max_depth": depth, "estimator": "light"})
        res = render(scene, integ, spp=16, seed=4, moments=True)
        mean, se = overall(res)
        assert abs(mean - LE * sum(A ** k for k in range(depth))) < 4.5 * se + 1e-4
        # cost grows as N^m: every ray of a closed furnace hits
        rays = res.rays_per_depth  # one chunk: the integrator's own LiStats
        n0 = rays[0]
        assert rays == [n0 * N ** k for k in range(len(rays))]
        assert len(rays) == depth - 1


def test_estimators_agree_on_cornell_box():
    scene = cornell(res=8)
    ref = None
    for est in ["mis_power", "mis_balance", "bsdf", "light", "cosine", "mis_onesample", "light_area"]:
        res = render(scene, {"type": "path", "estimator": est, "max_depth": 3}, spp=128, seed=5, moments=True)
        var = res.variance_of_mean()
        # four quadrant means as test statistics
        m = res.image.view(2, 4, 2, 4, 3).mean((1, 3))
        v = var.view(2, 4, 2, 4, 3).sum((1, 3)) / 16 ** 2
        if ref is None:
            ref = (m, v)
            continue
        z = (m - ref[0]) / (v + ref[1]).sqrt()
        assert z.abs().max() < 4.5, (est, z)


def test_point_light_and_near_mirror_are_finite_and_correct():
    # point light above a diffuse plane, seen from above: L = R/π I cosθ / d²
    plane = rectangle().transformed(scale([3.0, 3.0, 1.0]).float())
    I, h, R = 5.0, 2.0, 0.5
    cam = PerspectiveCamera(look_at([0, 0, 4], [0, 0, 0], [0, 1, 0]), 1.0, "x", 3, 3)
    scene = Scene([Shape("p", plane, "d")], {"d": Lambertian(R)}, cam,
                  point_lights=[PointLight(torch.tensor([0.0, 0.0, h]), torch.full((3,), I))])
    for integ in ("direct", "path"):
        img = render(scene, {"type": integ, "estimator": "mis"}, spp=4, seed=0).image
        assert torch.isfinite(img).all()
        assert abs(float(img[1, 1, 0]) - R / math.pi * I / h ** 2) < 2e-3 * R / math.pi * I / h ** 2
    # near-mirror plate (α = 1e-4, F = 1) reflecting a large emitter: L = Le
    mirror = rectangle().transformed(scale([2.0, 2.0, 1.0]).float())
    light = rectangle().flipped().transformed((translate([0, 0, 3.0]) @ scale([4.0, 4.0, 1.0])).float())
    cam = PerspectiveCamera(look_at([0.5, 0.2, 2.0], [0, 0, 0], [0, 1, 0]), 5.0, "x", 4, 4)
    scene = Scene([Shape("m", mirror, "glossy"), Shape("l", light, "black", torch.tensor([1.0, 2.0, 3.0]))],
                  {"glossy": GGXConductor(1e-4), "black": Lambertian(0.0)}, cam)
    for est in ("mis", "bsdf", "light"):
        # (64 spp: MIS here has rare samples whose BSDF direction falls in GGX's tail, where the
        # light's pdf competes: at 16 spp one in ~600 pixels is 3-6% off, at 64 spp none of
        # 20 seeds' pixels more than 0.7%)
        img = render(scene, {"type": "path", "estimator": est, "max_depth": 2}, spp=64, seed=1).image
        assert torch.isfinite(img).all()
        if est != "light":  # light sampling of a near-delta lobe is noisy; it stays finite
            assert torch.allclose(img, torch.tensor([1.0, 2.0, 3.0]).expand_as(img), rtol=0.02), est


def test_render_loop_determinism_moments_and_nan_guard():
    scene = cornell(res=4)
    a = render(scene, "path", spp=8, seed=9, moments=True)
    b = render(scene, "path", spp=8, seed=9, moments=True)
    c = render(scene, "path", spp=8, seed=10)
    assert torch.equal(a.image, b.image) and not torch.equal(a.image, c.image)
    assert (a.second_moment >= a.image ** 2 - 1e-5).all()
    small = render(scene, "path", spp=8, seed=9, chunk_size=37)  # many chunks, bounded memory
    assert small.image.shape == (4, 4, 3)

    from mcrender.integrators import Integrator, LiStats

    class Broken(Integrator):
        def Li(self, scene, rays, sampler, stats=None):
            L = torch.ones(len(rays), 3)
            L[::3] = float("nan")
            return L, LiStats()

        def describe(self):
            return {"type": "broken"}

    r = render(scene, Broken(), spp=3, seed=0)
    assert torch.isfinite(r.image).all() and r.invalid == 16


def test_integrator_config_errors():
    with pytest.raises(ConfigError, match="unknown integrator"):
        make_integrator("bidir")
    with pytest.raises(ConfigError, match="max_depth"):
        make_integrator({"type": "path", "max_depth": 0})
    with pytest.raises(ConfigError, match="rr"):
        make_integrator({"type": "path", "rr": "sometimes"})
    with pytest.raises(ConfigError, match="no parameter"):
        make_integrator({"type": "direct", "rr_depth": 3})


def test_interrupted_render_keeps_finished_chunks():
    from mcrender.integrators import PathIntegrator

    class Interrupting(PathIntegrator):
        calls = 0

        def Li(self, scene, rays, sampler, stats=None):
            Interrupting.calls += 1
            if Interrupting.calls == 3:
                raise KeyboardInterrupt
            return super().Li(scene, rays, sampler, stats)

    scene = cornell(res=4)
    full = render(scene, PathIntegrator(max_depth=2), spp=4, seed=1, chunk_size=8)
    part = render(scene, Interrupting(max_depth=2), spp=4, seed=1, chunk_size=8)
    assert part.interrupted and part.samples == 16 and not full.interrupted
    # the finished pass (16 samples = 1 spp over 16 pixels) is the first spp of the full render
    first = render(scene, PathIntegrator(max_depth=2), spp=1, seed=1, chunk_size=8)
    assert torch.allclose(part.image, first.image)


def test_distribution_chunks_scale_with_branching():
    from mcrender.render import effective_chunk
    integ = make_integrator({"type": "distribution", "branching": 4, "max_depth": 5})
    assert effective_chunk(integ, 1 << 16) == (1 << 16) // 64


@pytest.mark.parametrize("est", ["mis", "bsdf", "light"])
def test_lossless_delta_objects_vanish_in_the_furnace(est):
    """A glass sphere (smooth dielectric, radiance scaled by η² inside) and a perfect mirror do
    not absorb: inside a uniform furnace they are invisible, L = Le / (1 - a) everywhere."""
    from mcrender.bsdf import SmoothConductor, SmoothDielectric
    from mcrender.scene.shapes import cube, sphere
    box = cube("box").flipped()
    glass = sphere(3, center=(0.3, -0.2, -0.4), radius=0.35)
    mirror = cube("m").transformed((translate([-0.4, 0.3, -0.5]) @ scale(0.2)).float())
    cam = PerspectiveCamera(look_at([0.0, 0.0, 0.8], [0.0, 0.0, -1.0], [0, 1, 0]), 70.0, "x", 6, 6)
    scene = Scene([Shape("box", box, "wall", torch.full((3,), LE)), Shape("glass", glass, "glass"),
                   Shape("mirror", mirror, "mirror")],
                  {"wall": Lambertian(A), "glass": SmoothDielectric(1.5, 1.0), "mirror": SmoothConductor()}, cam)
    res = render(scene, {"type": "path", "estimator": est, "max_depth": -1, "rr": "throughput", "rr_depth": 3},
                 spp=256, seed=7, moments=True)
    mean, se = overall(res)
    assert abs(mean - LE / (1 - A)) < 4.5 * se + 1e-3, (mean, se)
    assert res.invalid == 0


@pytest.mark.parametrize("est", ["uniform", "bsdf", "light", "mis_power", "mis_onesample"])
def test_constant_environment_over_a_plane(est):
    """An unoccluded diffuse plane under a constant environment L reflects R·L."""
    from mcrender.lights import ConstantEnvironment
    plane = rectangle().transformed(scale([50.0, 50.0, 1.0]).float())
    cam = PerspectiveCamera(look_at([0, 0, 1.0], [0, 0, 0], [0, 1, 0]), 30.0, "x", 4, 4)
    scene = Scene([Shape("p", plane, "d")], {"d": Lambertian(0.6)}, cam,
                  environment=ConstantEnvironment(torch.tensor([0.5, 1.0, 2.0])))
    res = render(scene, {"type": "direct", "estimator": est}, spp=256, seed=3, moments=True)
    expected = 0.6 * torch.tensor([0.5, 1.0, 2.0])  # every pixel sees the plane
    m = res.image.mean((0, 1))
    se = (res.variance_of_mean().mean((0, 1)) / 16).sqrt()
    assert ((m - expected).abs() < 4.5 * se + 1e-4).all(), (m, expected, se)

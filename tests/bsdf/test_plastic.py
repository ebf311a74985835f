"""Plastics, the thin dielectric and the blend against closed forms (the registry contract runs
their χ², reciprocity and energy tests; tests/test_mitsuba_parity.py their images)."""
import math

import torch

from mcrender.bsdf import build_bsdf
from mcrender.bsdf.fresnel import fresnel_dielectric
from mcrender.bsdf.plastic import diffuse_fresnel_reflectance


def _wo(deg, n=1):
    t = math.radians(deg)
    return torch.tensor([[math.sin(t), 0.0, math.cos(t)]], dtype=torch.float64).expand(n, 3)


def test_diffuse_fresnel_reflectance():
    for eta in (1.2, 1.49, 2.0):
        mu = (torch.arange(200000, dtype=torch.float64) + 0.5) / 200000  # midpoint rule
        F = fresnel_dielectric(-mu, torch.tensor(eta, dtype=torch.float64))[0]
        assert abs(diffuse_fresnel_reflectance(eta) - float(2 * (F * mu).mean())) < 1e-5
        x = 1 / eta  # Mitsuba's fit is within 0.3% of the integral
        fit = -1.4399 * x * x + 0.7099 * x + 0.6681 + 0.0636 / x
        assert abs(fit / diffuse_fresnel_reflectance(eta) - 1) < 3e-3


def test_plastic_value_and_lobe_probabilities():
    b = build_bsdf({"type": "plastic", "diffuse_reflectance": 0.6, "int_ior": 1.5, "ext_ior": 1.0})
    wo = _wo(30).float()
    wi = torch.tensor([[-math.sin(math.radians(50)), 0.0, math.cos(math.radians(50))]])
    F = lambda c: float(fresnel_dielectric(torch.tensor([c], dtype=torch.float64), 1.5)[0])  # noqa: E731
    fdr = diffuse_fresnel_reflectance(1.5)
    co, ci = math.cos(math.radians(30)), math.cos(math.radians(50))
    want = 0.6 / (1 - fdr) / math.pi / 1.5 ** 2 * (1 - F(co)) * (1 - F(ci)) * ci
    assert abs(float(b.eval_local(wo, wi)[0, 0]) / want - 1) < 1e-5
    # specular probability ∝ F w_s against (1 - F)(1 - w_s), w_s = 1 / (1 + 0.6)
    ws = 1 / 1.6
    ps = F(co) * ws / (F(co) * ws + (1 - F(co)) * (1 - ws))
    assert abs(float(b.pdf_local(wo, wi)[0]) - (1 - ps) * ci / math.pi) < 1e-6
    n = 200000
    s = b.sample_local(wo.expand(n, 3), torch.rand(n), torch.rand(n, 2))
    assert abs(float(s.is_delta.double().mean()) - ps) < 4 * math.sqrt(ps * (1 - ps) / n)
    assert torch.allclose(s.weight[s.is_delta], torch.full((1, 3), F(co) / ps), rtol=1e-5)


def test_rough_coating_tends_to_the_smooth_one():
    """As α -> 0 the rough coating's transmittance T(μ) tends to 1 - F(μ) and its internal
    reflectance to F_dr: the tables' integrals are right (a 1% error in either fails)."""
    b = build_bsdf({"type": "roughplastic", "alpha": 0.002, "int_ior": 1.5, "ext_ior": 1.0})
    mu = torch.linspace(0.2, 1, 9)
    T = b._T(mu)
    want = 1 - fresnel_dielectric(mu.double(), 1.5)[0]
    assert (T.double() - want).abs().max() < 3e-3, (T, want)
    assert abs(b.r_int / diffuse_fresnel_reflectance(1.5) - 1) < 5e-3, b.r_int


def test_thin_dielectric_sums_the_internal_reflections():
    b = build_bsdf({"type": "thindielectric", "int_ior": 1.5, "ext_ior": 1.0})
    n = 400000
    wo = _wo(0, n).float()
    s = b.sample_local(wo, torch.rand(n), torch.rand(n, 2))
    F = 0.04  # ((1.5 - 1) / (1.5 + 1))²
    R = F + (1 - F) ** 2 * F / (1 - F * F)
    refl = s.wi[:, 2] > 0
    assert abs(float(refl.double().mean()) - R) < 4 * math.sqrt(R * (1 - R) / n)
    assert torch.allclose(s.wi[~refl], -wo[~refl]) and (s.weight == 1).all()


def test_blend_is_the_mixture():
    spec0, spec1 = {"type": "diffuse", "reflectance": 0.6}, {"type": "roughconductor", "alpha": 0.3}
    b = build_bsdf({"type": "blendbsdf", "weight": 0.25, "bsdf_0": spec0, "bsdf_1": spec1})
    b0, b1 = build_bsdf(spec0), build_bsdf(spec1)
    g = torch.Generator().manual_seed(1)
    wo = torch.nn.functional.normalize(torch.rand(1000, 3, generator=g) * torch.tensor([2, 2, 1]) - torch.tensor([1, 1, 0]), dim=-1)
    wi = torch.nn.functional.normalize(torch.rand(1000, 3, generator=g) * torch.tensor([2, 2, 1]) - torch.tensor([1, 1, 0]), dim=-1)
    assert torch.allclose(b.eval_local(wo, wi), 0.75 * b0.eval_local(wo, wi) + 0.25 * b1.eval_local(wo, wi))
    assert torch.allclose(b.pdf_local(wo, wi), 0.75 * b0.pdf_local(wo, wi) + 0.25 * b1.pdf_local(wo, wi))
    assert set(b.params()) == {"weight", "bsdf_0.reflectance", "bsdf_1.alpha", "bsdf_1.eta", "bsdf_1.k",
                               "bsdf_1.specular_reflectance"}


def test_weight_gradients_through_the_lobe_choice():
    """d E[weight] / d parameter from the sample weights' autograd (choices detached) against
    the closed form: blend weight w with a diffuse and a mirror part (a delta lobe), and the
    plastic's diffuse reflectance."""
    from mcrender.types import Interaction  # noqa: F401
    n = 200000
    wo = _wo(40, n).float()
    b = build_bsdf({"type": "blendbsdf", "weight": 0.3, "bsdf_0": {"type": "diffuse", "reflectance": 0.6},
                    "bsdf_1": {"type": "conductor"}})
    b.weight.requires_grad_(True)
    s = b.sample_local(wo, torch.rand(n), torch.rand(n, 2))
    g, = torch.autograd.grad(s.weight[:, 0].mean(), b.weight)
    assert abs(float(g) - (1.0 - 0.6)) < 0.01, g  # d/dw [(1 - w) 0.6 + w 1]
    p = build_bsdf({"type": "plastic", "diffuse_reflectance": 0.5})
    p.diffuse_reflectance.requires_grad_(True)
    s = p.sample_local(wo, torch.rand(n), torch.rand(n, 2))
    g, = torch.autograd.grad(s.weight[:, 0].mean(), p.diffuse_reflectance)
    h = 1e-3
    a = lambda r: float(build_bsdf({"type": "plastic", "diffuse_reflectance": r}).albedo_local(wo[:1])[0, 0])  # noqa: E731
    assert abs(float(g[0]) - (a(0.5 + h) - a(0.5 - h)) / (2 * h)) < 0.01, g


def test_mask_passes_one_minus_opacity_of_the_background():
    """A black plate of opacity 0.3 in front of a uniform sky of radiance 1: the camera sees
    1 - 0.3 through it (the null lobe weighs 1; a 1% error fails the z-test)."""
    import math

    from mcrender.camera import PerspectiveCamera, look_at
    from mcrender.lights import ConstantEnvironment
    from mcrender.render import render
    from mcrender.scene import Scene, Shape
    from mcrender.scene.shapes import rectangle
    cam = PerspectiveCamera(look_at([0, 0, 3], [0, 0, 0], [0, 1, 0]), 10, "x", 8, 8)
    b = build_bsdf({"type": "mask", "opacity": 0.3, "bsdf": {"type": "diffuse", "reflectance": 0.0}})
    sc = Scene([Shape("plate", rectangle(), "m")], {"m": b}, cam, environment=ConstantEnvironment(1.0))
    r = render(sc, {"type": "path", "max_depth": 4}, spp=2048, seed=1)
    m = float(r.image.double().mean())
    se = math.sqrt(float(r.variance_of_mean().double().mean()) / 64)
    assert abs(m - 0.7) < 4 * se and 4 * se < 0.007, (m, se)


def test_lossless_materials_in_a_white_furnace():
    """A ball of a lossless material (thin glass, a mask over a two-sided perfect mirror, a blend
    of that mirror and glass) under a sky of radiance 1 looks exactly 1: every path's weight is
    1 (no Russian roulette)."""
    from mcrender.camera import PerspectiveCamera, look_at
    from mcrender.geometry.sphere import AnalyticSphere
    from mcrender.lights import ConstantEnvironment
    from mcrender.render import render
    from mcrender.scene import Scene, Shape
    cam = PerspectiveCamera(look_at([0, 0, 3], [0, 0, 0], [0, 1, 0]), 30, "x", 8, 8)
    for spec in ({"type": "thindielectric"},
                 {"type": "mask", "opacity": 0.6, "bsdf": {"type": "twosided", "bsdf": {"type": "conductor"}}},
                 {"type": "blendbsdf", "weight": 0.3, "bsdf_0": {"type": "twosided", "bsdf": {"type": "conductor"}},
                  "bsdf_1": {"type": "dielectric"}}):
        ball = AnalyticSphere(torch.zeros(3, dtype=torch.float64), 1.0)
        sc = Scene([Shape("ball", ball, "m")], {"m": build_bsdf(spec)}, cam, environment=ConstantEnvironment(1.0))
        r = render(sc, {"type": "path", "max_depth": 64, "rr": "none"}, spp=16, seed=1)
        assert (r.image - 1).abs().max() < 1e-4, (spec["type"], float((r.image - 1).abs().max()))

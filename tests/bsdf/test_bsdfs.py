"""BSDF specifics beyond the registry contract (test_contract.py): two-sidedness, closed forms,
mirror and dielectric, edge cases, validation, gradients."""
import math

import pytest
import torch

from mcrender.bsdf import (
    Lambertian,
    Phong,
    RoughConductor,
    SmoothConductor,
    SmoothDielectric,
    TwoSided,
)
from mcrender.bsdf.fresnel import fresnel_conductor, fresnel_dielectric
from mcrender.errors import ParameterError
from mcrender.testing import chi2_sphere_test


def GGXConductor(*a, **k):  # the GGX rough conductor (the class defaults to Beckmann, as Mitsuba)
    return RoughConductor(*a, distribution="ggx", **k)


N_TESTS = 3


def wo_at(deg, n=1):
    t = math.radians(deg)
    return torch.tensor([[math.sin(t), 0.0, math.cos(t)]]).expand(n, 3)


@pytest.mark.parametrize("deg", [0.0, 60.0, 89.0])
def test_twosided_below_surface_chi2(deg):
    b = TwoSided(GGXConductor(alpha=0.5))
    wo = wo_at(deg) * torch.tensor([1.0, 1.0, -1.0])

    def sample(n):
        s = b.sample_local(wo.expand(n, 3), torch.rand(n), torch.rand(n, 2))
        return s.wi, s.pdf > 0

    r = chi2_sphere_test(sample, lambda w: b.pdf_local(wo.expand(w.shape[0], 3), w), n=1_000_000,
                         n_tests=N_TESTS)
    assert r.passed, str(r)
    s = b.sample_local(wo.expand(1000, 3), torch.rand(1000), torch.rand(1000, 2))
    assert (s.wi[s.pdf > 0, 2] <= 0).all()  # reflects on the side it is lit from


ALL = [Lambertian(0.7), Phong(0.2, 0.7, 20.0), GGXConductor(0.2), GGXConductor(0.6, eta=[1.5, 1.0, 0.5], k=[2.0, 3.0, 4.0])]


def random_dirs(n, upper=True):
    w = torch.randn(n, 3)
    w = w / w.norm(dim=-1, keepdim=True)
    return torch.where((w[:, 2:] < 0) & upper, -w, w) if upper else w


def test_albedo_closed_forms():
    wo = wo_at(30.0)
    assert torch.allclose(Lambertian([0.1, 0.2, 0.3]).albedo_local(wo), torch.tensor([[0.1, 0.2, 0.3]]))
    m = SmoothConductor(eta=[0.2, 0.9, 1.1], k=[3.9, 2.4, 2.2])
    F = fresnel_conductor(torch.tensor([math.cos(math.radians(30))]), m.eta, m.k)
    assert torch.allclose(m.albedo_local(wo), F)


def test_mirror_and_dielectric():
    n = 200_000
    wo = wo_at(40.0, n)
    m = SmoothConductor()
    s = m.sample_local(wo, torch.rand(n), torch.rand(n, 2))
    assert s.is_delta.all() and torch.allclose(s.wi, wo * torch.tensor([-1.0, -1.0, 1.0]))
    assert torch.allclose(s.weight, torch.ones_like(s.weight))
    assert (m.eval_local(wo, s.wi) == 0).all() and (m.pdf_local(wo, s.wi) == 0).all()
    d = SmoothDielectric(int_ior=1.5, ext_ior=1.0)
    s = d.sample_local(wo, torch.rand(n), torch.rand(n, 2))
    F, _, _ = fresnel_dielectric(wo[:1, 2], 1.5)
    refl = s.wi[:, 2] > 0
    frac = refl.double().mean()
    assert abs(frac - F) < 4 * math.sqrt(F * (1 - F) / n)
    # Snell: sin θt = sin θi / η
    st = s.wi[~refl, :2].norm(dim=-1)
    assert torch.allclose(st, torch.full_like(st, math.sin(math.radians(40)) / 1.5), atol=1e-5)
    assert torch.allclose(s.weight[~refl], torch.full_like(s.weight[~refl], 1 / 1.5 ** 2), atol=1e-5)
    # from inside beyond the critical angle: total internal reflection
    wi_in = wo_at(50.0, 1000) * torch.tensor([1.0, 1.0, -1.0])
    s2 = d.sample_local(wi_in, torch.rand(1000), torch.rand(1000, 2))
    assert (s2.wi[:, 2] < 0).all() and torch.allclose(s2.weight, torch.ones(1000, 3))
    # IOR = 1: passes straight through
    s3 = SmoothDielectric(1.0, 1.0).sample_local(wo[:100], torch.rand(100), torch.rand(100, 2))
    assert torch.allclose(s3.wi, -wo[:100], atol=1e-6) and torch.allclose(s3.weight, torch.ones(100, 3))


def test_edge_cases_are_finite():
    grazing = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 1e-8], [0.6, 0.0, -0.8], [0.0, 0.0, 1.0]])
    bs = ALL + [GGXConductor(1e-4), SmoothConductor(), SmoothDielectric(), SmoothDielectric(1.0, 1.0),
                TwoSided(GGXConductor(1e-4)), Phong(0.0, 1.0, 0.0)]
    n = grazing.shape[0]
    for b in bs:
        for wo in grazing:
            wo = wo.expand(n, 3)
            s = b.sample_local(wo, torch.rand(n), torch.rand(n, 2))
            for x in (s.wi, s.weight, s.pdf, b.eval_local(wo, grazing), b.pdf_local(wo, grazing), b.albedo_local(wo)):
                assert torch.isfinite(x).all(), b.name
    # one-sided BSDFs are black below the surface
    below = torch.tensor([[0.0, 0.0, -1.0]])
    up = torch.tensor([[0.0, 0.0, 1.0]])
    for b in ALL:
        assert (b.eval_local(below, up) == 0).all() and (b.eval_local(up, below) == 0).all()


def test_near_mirror_ggx_concentrates():
    b = GGXConductor(1e-4)
    wo = wo_at(30.0, 1000)
    s = b.sample_local(wo, torch.rand(1000), torch.rand(1000, 2))
    r = wo * torch.tensor([-1.0, -1.0, 1.0])
    # GGX has heavy tails, P(θm > 0.5°) ≈ α² / tan²(0.5°) ≈ 1e-4
    assert ((s.wi * r).sum(-1) > math.cos(math.radians(1.0))).float().mean() > 0.995
    assert torch.allclose(s.weight, torch.ones_like(s.weight), atol=1e-3)


def test_parameter_validation():
    with pytest.raises(ParameterError, match="alpha"):
        GGXConductor(alpha=-0.1)
    with pytest.raises(ParameterError, match="alpha"):
        GGXConductor(alpha=0.0)
    with pytest.raises(ParameterError, match="reflectance"):
        Lambertian(1.5)
    with pytest.raises(ParameterError, match="int_ior"):
        SmoothDielectric(int_ior=-1.0)
    with pytest.raises(ParameterError, match="energy"):
        Phong(0.7, 0.7, 10.0)
    with pytest.raises(ParameterError, match="finite"):
        Lambertian(float("nan"))


def _fd_check(make_b, value, fn, eps=1e-3, rtol=2e-2, atol=1e-4):
    p = torch.tensor(value, dtype=torch.float64, requires_grad=True)
    g, = torch.autograd.grad(fn(make_b(p)), p)
    num = torch.zeros_like(p)
    flat = num.view(-1)
    for i in range(p.numel()):
        d = torch.zeros_like(p).view(-1)
        d[i] = eps
        d = d.view(p.shape)
        flat[i] = (fn(make_b(p.detach() + d)) - fn(make_b(p.detach() - d))) / (2 * eps)
    assert torch.allclose(g, num, rtol=rtol, atol=atol), (g, num)


def test_gradients_match_finite_differences():
    torch.set_default_dtype(torch.float64)
    try:
        n = 64
        g = torch.Generator().manual_seed(3)
        wo = random_dirs(n).double()
        wi = random_dirs(n).double()
        u1, u2 = torch.rand(n, generator=g).double(), torch.rand(n, 2, generator=g).double()
        w = torch.rand(n, 3, generator=g).double()
        _fd_check(lambda p: Lambertian(p), [0.3, 0.5, 0.7], lambda b: (b.eval_local(wo, wi) * w).sum())
        _fd_check(lambda p: GGXConductor(p), 0.3, lambda b: (b.eval_local(wo, wi) * w).sum())
        _fd_check(lambda p: GGXConductor(0.4, eta=p, k=[3.0, 2.0, 1.0]), [0.5, 1.0, 1.5],
                  lambda b: (b.eval_local(wo, wi) * w).sum())
        _fd_check(lambda p: Phong(0.2, 0.5, p), 12.0, lambda b: (b.eval_local(wo, wi) * w).sum())
        # sample weights: at the sampled (detached) direction, d weight / dα = (d eval / dα) / pdf
        s0 = GGXConductor(0.3).sample_local(wo, u1, u2)
        ok = s0.pdf > 0
        pdf0 = s0.pdf.clamp_min(1e-30)[:, None]
        at_wi = lambda b: ((b.eval_local(wo, s0.wi) / pdf0 * w)[ok]).sum()  # noqa: E731
        _fd_check(lambda p: GGXConductor(p), 0.3, at_wi)
        a = torch.tensor(0.3, requires_grad=True)
        g_w, = torch.autograd.grad(((GGXConductor(a).sample_local(wo, u1, u2).weight * w)[ok]).sum(), a)
        g_e, = torch.autograd.grad(at_wi(GGXConductor(a)), a)
        assert torch.allclose(g_w, g_e, rtol=1e-6)
        # dielectric: (1 - F)/stopgrad(1 - F) carries dF/dη even though the choice is discrete
        def ior_fn(b):
            return (b.sample_local(wo, u1, u2).weight * w).sum()
        p = torch.tensor(1.5, requires_grad=True)
        b = SmoothDielectric(int_ior=p, ext_ior=1.0)
        gr, = torch.autograd.grad(ior_fn(b), p)
        assert torch.isfinite(gr) and gr != 0
        torch.autograd.gradcheck(lambda a: GGXConductor(a).eval_local(wo, wi), (torch.tensor(0.35, requires_grad=True),))
        torch.autograd.gradcheck(lambda r: Lambertian(r).eval_local(wo, wi), (torch.tensor([0.3, 0.4, 0.5], requires_grad=True),))
    finally:
        torch.set_default_dtype(torch.float32)


def test_sample_weight_gradient_is_unbiased():
    """E[∂weight/∂α] with detached directions equals ∂ρ(α)/∂α (ρ by stratified quadrature)."""
    from mcrender.bsdf.albedo_table import tabulate_albedo
    n, k = 20_000, 20
    mu = 0.64  # a node of the 26-entry quadrature table below
    wo = torch.tensor([[math.sqrt(1 - mu * mu), 0.0, mu]]).expand(n, 3)
    a = torch.tensor(0.3, requires_grad=True)
    g = torch.stack([torch.autograd.grad(
        GGXConductor(a).sample_local(wo, torch.rand(n), torch.rand(n, 2)).weight[:, 0].mean(), a)[0]
        for _ in range(k)])
    g_mean, g_se = float(g.mean()), float(g.std()) / math.sqrt(k)

    def rho(alpha):
        b = GGXConductor(alpha)
        t = tabulate_albedo(lambda x, u1, u2: b.sample_local(x, u1, u2).weight, n_mu=26, res=256)
        return float(t[16, 0])

    h = 0.01
    fd = (rho(0.3 + h) - rho(0.3 - h)) / (2 * h)
    assert abs(g_mean - fd) < 4 * g_se + 2e-3, (g_mean, fd, g_se)

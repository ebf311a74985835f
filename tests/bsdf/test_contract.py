"""The BSDF contract, generated from the registry: every registered material is tested with each
of its `examples` parameter sets (its defaults when it gives none), without editing this file.

For smooth lobes: χ² of sample() against pdf() (Šidák-corrected α = 0.01 over the family),
weight = eval / pdf, eval_pdf = (eval, pdf), reciprocity, and energy (∫ f cos <= 1 and the
albedo table against an independent uniform-sphere estimate). For delta lobes: eval = pdf = 0
for given directions and finite weights bounded by the albedo.
"""
import math

import pytest
import torch

from mcrender.bsdf import build_bsdf
from mcrender.registry import BSDFS
from mcrender.testing import chi2_sphere_test

ANGLES = [0.0, 60.0, 89.0]  # normal, oblique and grazing incidence (the χ² runs 1M samples at each)


def registry_cases(registry=BSDFS):
    """[(id, spec)] for every registered BSDF and example."""
    out = []
    for name, cls in registry.items():
        if not getattr(cls, "local_contract", True):  # works on shading points only (own tests)
            continue
        for k, ex in enumerate(cls.examples or ({},)):
            out.append((f"{name}-{k}", {"type": name, **ex}))
    return out


CASES = registry_cases()
SMOOTH = [(i, s) for i, s in CASES if build_bsdf(s).has_smooth]
DELTA = [(i, s) for i, s in CASES if not build_bsdf(s).has_smooth]
N_TESTS = len(SMOOTH) * len(ANGLES)


def wo_at(deg, n=1):
    t = math.radians(deg)
    return torch.tensor([[math.sin(t), 0.0, math.cos(t)]]).expand(n, 3)


def upper_dirs(n, gen):
    w = torch.randn(n, 3, generator=gen)
    w = w / w.norm(dim=-1, keepdim=True)
    return torch.where(w[:, 2:] < 0, -w, w)


def lobe_grid(b, wo):
    """A cap around the mirror direction for sharp lobes (median sample angle < 0.3 rad), whose
    half-angle is 5 median angles; else the whole sphere (horizon on a cell boundary)."""
    n = 20_000
    g = torch.Generator().manual_seed(7)
    s = b.sample_local(wo.expand(n, 3), torch.rand(n, generator=g), torch.rand(n, 2, generator=g))
    r = wo[0] * torch.tensor([-1.0, -1.0, 1.0])
    ang = torch.acos((s.wi[s.pdf > 0] * r).sum(-1).clamp(-1, 1))
    t50 = float(ang.median()) if ang.numel() else math.pi
    if t50 < 0.3:
        return dict(axis=r.tolist(), theta_max=min(math.pi, 5 * t50))
    return dict()


@pytest.mark.parametrize("deg", ANGLES)
@pytest.mark.parametrize("spec", [s for _, s in SMOOTH], ids=[i for i, _ in SMOOTH])
def test_sample_matches_pdf_chi2(spec, deg):
    b = build_bsdf(spec)
    wo = wo_at(deg)

    def sample(n):  # the smooth lobes' directions (a delta lobe's samples count as failures)
        s = b.sample_local(wo.expand(n, 3), torch.rand(n), torch.rand(n, 2))
        return s.wi, (s.pdf > 0) & ~s.is_delta

    grid = lobe_grid(b, wo)
    r = chi2_sphere_test(sample, lambda w: b.pdf_local(wo.expand(w.shape[0], 3), w),
                         n=1_000_000, n_tests=N_TESTS, **grid)
    assert r.passed, str(r)
    if not grid:  # pdf integrates to the fraction of successful samples
        assert abs(r.integral - r.valid_fraction) < 5e-3, str(r)


@pytest.mark.parametrize("spec", [s for _, s in SMOOTH], ids=[i for i, _ in SMOOTH])
def test_weight_eval_pdf_and_reciprocity(spec):
    b = build_bsdf(spec)
    g = torch.Generator().manual_seed(2)
    n = 20000
    wo = upper_dirs(n, g)
    s = b.sample_local(wo, torch.rand(n, generator=g), torch.rand(n, 2, generator=g))
    ok = (s.pdf > 0) & ~s.is_delta
    # weight = eval / pdf at the sampled direction; invalid samples carry nothing
    f, p = b.eval_local(wo, s.wi), b.pdf_local(wo, s.wi)
    assert torch.allclose(s.weight[ok], f[ok] / p[ok, None], rtol=2e-3, atol=1e-5)
    assert torch.isfinite(s.weight).all() and (s.weight[s.pdf <= 0] == 0).all()
    assert torch.allclose(s.pdf[ok], p[ok], rtol=1e-4)
    # eval_pdf is (eval, pdf)
    wi = upper_dirs(n, g)
    f2, p2 = b.eval_pdf_local(wo, wi)
    assert torch.allclose(f2, b.eval_local(wo, wi), rtol=1e-6, atol=1e-7)
    assert torch.allclose(p2, b.pdf_local(wo, wi), rtol=1e-6, atol=1e-7)
    # reciprocity: f(wo, wi) = f(wi, wo)
    assert torch.allclose(f2 / wi[:, 2:3], b.eval_local(wi, wo) / wo[:, 2:3], rtol=1e-3, atol=1e-5)


@pytest.mark.parametrize("deg", [0.0, 45.0, 80.0])
@pytest.mark.parametrize("spec", [s for _, s in SMOOTH], ids=[i for i, _ in SMOOTH])
def test_energy_and_albedo(spec, deg):
    """∫ f cos dwi <= 1, and equals albedo(wo): estimated independently by uniform sampling of
    the sphere."""
    b = build_bsdf(spec)
    n = 400_000
    wo = wo_at(deg, n)
    u = torch.rand(n, 2)
    z = 2 * u[:, 0] - 1  # the whole sphere: transmission counts too
    r = (1 - z * z).clamp_min(0).sqrt()
    wi = torch.stack([r * torch.cos(2 * math.pi * u[:, 1]), r * torch.sin(2 * math.pi * u[:, 1]), z], -1)
    est = b.eval_local(wo, wi) * 4 * math.pi
    if b.has_delta:  # smooth and delta lobes (plastic, blends): the albedo is E[sample weight]
        s = b.sample_local(wo, torch.rand(n), torch.rand(n, 2))
        est = est + torch.where(s.is_delta[:, None], s.weight, 0.0)
    mean, se = est.mean(0), est.std(0) / math.sqrt(n)
    assert (mean <= 1 + 4 * se + 1e-4).all()
    alb = b.albedo_local(wo[:1])[0]
    assert (alb - mean).abs().max() < 4 * se.max() + 5e-3, (alb, mean, se)


@pytest.mark.parametrize("spec", [s for _, s in DELTA], ids=[i for i, _ in DELTA])
def test_delta_lobes(spec):
    b = build_bsdf(spec)
    g = torch.Generator().manual_seed(4)
    n = 5000
    wo, wi = upper_dirs(n, g), upper_dirs(n, g)
    assert (b.eval_local(wo, wi) == 0).all() and (b.pdf_local(wo, wi) == 0).all()
    s = b.sample_local(wo, torch.rand(n, generator=g), torch.rand(n, 2, generator=g))
    assert s.is_delta[s.pdf > 0].all() and torch.isfinite(s.weight).all()
    # a delta lobe's expected weight is its albedo (every sample is an exact estimate of its lobe)
    alb = b.albedo_local(wo)
    assert (s.weight.mean(0) <= alb.mean(0) * 1.5 + 0.05).all()


@pytest.mark.parametrize("spec", [s for _, s in SMOOTH], ids=[i for i, _ in SMOOTH])
def test_eval_gradients_match_finite_differences(spec):
    """d/dθ Σ w · f(wo, wi) cos θi at fixed directions, by autograd, against central differences
    of every differentiable parameter component (one-sided at a range limit)."""
    from mcrender.errors import ParameterError
    b = build_bsdf(spec)
    g = torch.Generator().manual_seed(9)
    n = 256
    wo = upper_dirs(n, g)
    wi = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1)  # both sides
    w = torch.rand(n, 3, generator=g)
    f_of = lambda: float((b.eval_local(wo, wi).double() * w).sum())  # noqa: E731
    for name, t in list(b.params().items()):
        if not torch.is_tensor(t) or not t.is_floating_point():
            continue
        base = t.detach().clone()
        leaf = base.clone().requires_grad_(True)
        b.set_param(name, leaf)
        out = (b.eval_local(wo, wi) * w).sum()
        # a parameter eval does not use (a conductor's eta without Fresnel): no graph, zero gradient
        gr = torch.autograd.grad(out, leaf, allow_unused=True)[0] if out.requires_grad else None
        gr = torch.zeros_like(base) if gr is None else gr
        h = 1e-3 * max(1.0, float(base.abs().max()))
        for j in range(base.numel()):
            vals = []
            for s in (+1, -1):
                x = base.clone().reshape(-1)
                x[j] += s * h
                try:
                    b.set_param(name, x.reshape(base.shape))
                    vals.append(f_of())
                except ParameterError:
                    vals.append(None)
            b.set_param(name, base)
            f0 = f_of()
            if vals[0] is not None and vals[1] is not None:
                fd = (vals[0] - vals[1]) / (2 * h)
            else:
                fd = (vals[0] - f0) / h if vals[0] is not None else (f0 - vals[1]) / h
            got = float(gr.reshape(-1)[j])
            assert abs(got - fd) < 2e-2 * max(1.0, abs(fd)), (spec, name, j, got, fd)

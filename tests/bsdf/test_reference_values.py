"""BSDF values at fixed angles against a separate scalar float64 implementation written here from
the formulas (Lambert, modified Phong, GGX with Smith masking and the complex Fresnel equations),
and directional albedos against numerical quadrature. These catch a 1% error in eval or pdf that
the self-consistency checks of test_contract.py (weight = eval / pdf, χ²) cannot see when eval
and pdf are wrong together."""
import cmath
import math

import pytest
import torch

from mcrender.bsdf import Lambertian, Phong, RoughConductor, TwoSided


def GGXConductor(*a, **k):  # the GGX rough conductor (the class defaults to Beckmann, as Mitsuba)
    return RoughConductor(*a, distribution="ggx", **k)


# (θo, φo, θi, φi) in degrees: near-normal, oblique, grazing, near-mirror
ANGLE_PAIRS = [(10, 0, 20, 180), (40, 0, 35, 180), (60, 30, 20, 250), (75, 0, 70, 170), (30, 0, 30, 180),
               (85, 90, 40, 0), (5, 0, 80, 45)]


def direction(theta, phi):
    t, p = math.radians(theta), math.radians(phi)
    return (math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t))


def dot(a, b):
    return sum(x * y for x, y in zip(a, b))


def unit(v):
    n = math.sqrt(dot(v, v))
    return tuple(x / n for x in v)


# -- reference formulas (scalar, float64) ---------------------------------------------------------
def ref_diffuse(R, wo, wi):
    if wo[2] <= 0 or wi[2] <= 0:
        return [0.0] * 3, 0.0
    return [r / math.pi * wi[2] for r in R], wi[2] / math.pi


def ref_phong(kd, ks, n, wo, wi):
    if wo[2] <= 0 or wi[2] <= 0:
        return [0.0] * 3, 0.0
    r = (-wo[0], -wo[1], wo[2])
    ca = max(0.0, min(1.0, dot(wi, r)))
    f = [d / math.pi + s * (n + 2) / (2 * math.pi) * ca ** n for d, s in zip(kd, ks)]
    ps = (sum(ks) / 3) / (sum(kd) / 3 + sum(ks) / 3)
    pdf = (1 - ps) * wi[2] / math.pi + ps * (n + 1) / (2 * math.pi) * ca ** n
    return [x * wi[2] for x in f], pdf


def ggx_D(h, a):
    if h[2] <= 0:
        return 0.0
    k = (h[0] ** 2 + h[1] ** 2) / (a * a) + h[2] ** 2
    return 1.0 / (math.pi * a * a * k * k)


def smith_G1(v, h, a):
    if dot(v, h) * v[2] <= 0:
        return 0.0
    tan2 = (v[0] ** 2 + v[1] ** 2) / (v[2] ** 2)
    return 2.0 / (1.0 + math.sqrt(1.0 + a * a * tan2))


def fresnel_complex(cos_i, eta, k):
    """Unpolarized reflectance of a conductor with complex IOR eta + i k."""
    n = complex(eta, k)
    s2 = 1 - cos_i * cos_i
    root = cmath.sqrt(n * n - s2)
    rs = abs((cos_i - root) / (cos_i + root)) ** 2
    rp = abs((n * n * cos_i - root) / (n * n * cos_i + root)) ** 2
    return 0.5 * (rs + rp)


def ref_ggx(a, wo, wi, eta=None, k=None, spec=(1.0, 1.0, 1.0)):
    if wo[2] <= 0 or wi[2] <= 0:
        return [0.0] * 3, 0.0
    h = unit(tuple(x + y for x, y in zip(wo, wi)))
    D = ggx_D(h, a)
    G = smith_G1(wo, h, a) * smith_G1(wi, h, a)
    F = [s * (1.0 if eta is None else fresnel_complex(dot(wi, h), eta[c], k[c])) for c, s in enumerate(spec)]
    f_cos = [Fc * D * G / (4 * wo[2]) for Fc in F]
    pdf = smith_G1(wo, h, a) * max(0.0, dot(wo, h)) * D / wo[2] / (4 * dot(wo, h))
    return f_cos, pdf


ETA, K = (0.2, 0.92, 1.1), (3.9, 2.45, 2.14)
CASES = {
    "diffuse": (lambda: Lambertian([0.2, 0.5, 0.8]), lambda wo, wi: ref_diffuse([0.2, 0.5, 0.8], wo, wi)),
    "phong-10": (lambda: Phong(0.3, 0.6, 10.0), lambda wo, wi: ref_phong([0.3] * 3, [0.6] * 3, 10.0, wo, wi)),
    "phong-300": (lambda: Phong(0.2, 0.5, 300.0), lambda wo, wi: ref_phong([0.2] * 3, [0.5] * 3, 300.0, wo, wi)),
    "ggx-0.05": (lambda: GGXConductor(0.05), lambda wo, wi: ref_ggx(0.05, wo, wi)),
    "ggx-0.3": (lambda: GGXConductor(0.3), lambda wo, wi: ref_ggx(0.3, wo, wi)),
    "ggx-0.8-fresnel": (lambda: GGXConductor(0.8, eta=list(ETA), k=list(K)),
                        lambda wo, wi: ref_ggx(0.8, wo, wi, ETA, K)),
    "twosided-ggx": (lambda: TwoSided(GGXConductor(0.3)),
                     lambda wo, wi: ref_ggx(0.3, (wo[0], wo[1], abs(wo[2])), (wi[0], wi[1], wi[2] * (1 if wo[2] >= 0 else -1)))),
}


def check_values(name, rtol=2e-4):
    """eval and pdf of the CASES entry agree with the reference at every angle pair."""
    make, ref = CASES[name]
    b = make()
    checked = 0
    for to, po, ti, pi in ANGLE_PAIRS:
        wo, wi = direction(to, po), direction(ti, pi)
        for flip in ((1, 1, 1), (1, 1, -1)) if name.startswith("twosided") else ((1, 1, 1),):
            wo_f = tuple(x * s for x, s in zip(wo, flip))
            wi_f = tuple(x * s for x, s in zip(wi, flip))
            f_ref, p_ref = ref(wo_f, wi_f)
            t_wo = torch.tensor([wo_f], dtype=torch.float32)
            t_wi = torch.tensor([wi_f], dtype=torch.float32)
            f = b.eval_local(t_wo, t_wi)[0].double()
            p = float(b.pdf_local(t_wo, t_wi)[0])
            tol = [rtol * abs(x) + 1e-7 for x in f_ref]
            assert all(abs(float(f[c]) - f_ref[c]) <= tol[c] for c in range(3)), (name, (to, po, ti, pi), f, f_ref)
            assert abs(p - p_ref) <= rtol * abs(p_ref) + 1e-7, (name, (to, po, ti, pi), p, p_ref)
            checked += p_ref > 1e-4 and max(f_ref) > 1e-5
    assert checked >= 4, f"{name}: too few angle pairs with a non-trivial value"


@pytest.mark.parametrize("name", list(CASES))
def test_values_match_the_reference_formulas(name):
    check_values(name)


def gauss_albedo(b, mu, n=256):
    """ρ(μo) = ∫ f cos dωi by Gauss–Legendre in (cos θi, φ) over the hemisphere (float64 sums)."""
    import numpy as np
    x, w = np.polynomial.legendre.leggauss(n)
    ct = torch.tensor(0.5 * (x + 1))            # cos θi in (0, 1)
    wt = torch.tensor(0.5 * w)
    phi = torch.tensor(math.pi * (x + 1))       # φ in (0, 2π)
    wp = torch.tensor(math.pi * w)
    C, P = torch.meshgrid(ct, phi, indexing="ij")
    st = (1 - C * C).clamp_min(0).sqrt()
    wi = torch.stack([st * torch.cos(P), st * torch.sin(P), C], -1).reshape(-1, 3).float()
    wo = torch.tensor([[math.sqrt(1 - mu * mu), 0.0, mu]]).expand(wi.shape[0], 3)
    f = b.eval_local(wo, wi).double().reshape(n, n, 3)
    return (f * (wt[:, None] * wp[None, :])[..., None]).sum((0, 1))


@pytest.mark.parametrize("name", ["ggx-0.3", "ggx-0.8-fresnel", "phong-10"])
@pytest.mark.parametrize("mu", [0.3, 0.7, 0.95])
def test_albedo_table_matches_quadrature(name, mu):
    """The tabulated albedo (it steers roulette) against quadrature of eval (checked above)."""
    b = CASES[name][0]()
    q = gauss_albedo(b, mu)
    a = b.albedo_local(torch.tensor([[math.sqrt(1 - mu * mu), 0.0, mu]]))[0].double()
    assert torch.allclose(a, q, rtol=1e-2, atol=2e-3), (name, mu, a, q)


def ref_fresnel_dielectric(cos_i, eta):
    """Unpolarized Fresnel reflectance for a ray arriving from outside (cos_i > 0) or inside."""
    if cos_i < 0:
        eta, cos_i = 1 / eta, -cos_i
    sin_t2 = (1 - cos_i * cos_i) / (eta * eta)
    if sin_t2 >= 1:
        return 1.0
    cos_t = math.sqrt(1 - sin_t2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs * rs + rp * rp)


def check_dielectric(eta=1.5):
    """SmoothDielectric chooses reflection with probability F (the reference Fresnel) and weighs
    refraction by η_ti² — checked with lobe choices just below and above F."""
    from mcrender.bsdf import SmoothDielectric
    b = SmoothDielectric(eta, 1.0)
    for deg in (0.0, 30.0, 60.0, 80.0, -20.0, -35.0):
        ct = math.cos(math.radians(abs(deg))) * (1 if deg >= 0 else -1)
        wo = torch.tensor([[math.sin(math.radians(abs(deg))), 0.0, ct]])
        F = ref_fresnel_dielectric(ct, eta)
        u_lo = torch.tensor([F * (1 - 3e-3)])
        u_hi = torch.tensor([min(F * (1 + 3e-3), 1 - 1e-7)])
        s_lo = b.sample_local(wo, u_lo, torch.zeros(1, 2))
        s_hi = b.sample_local(wo, u_hi, torch.zeros(1, 2))
        assert s_lo.wi[0, 2] * ct > 0, (deg, "a choice below F must reflect", F)
        if F < 1:
            assert s_hi.wi[0, 2] * ct < 0, (deg, "a choice above F must refract", F)
            eta_ti = 1 / eta if ct > 0 else eta
            assert torch.allclose(s_hi.weight, torch.full((1, 3), eta_ti ** 2), rtol=1e-5), (deg, s_hi.weight)


def test_dielectric_matches_the_reference_fresnel():
    check_dielectric()

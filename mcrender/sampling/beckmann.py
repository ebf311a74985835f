"""The Beckmann microfacet distribution, local frame (z = normal): Mitsuba's default.

D(m) = exp(-(m_x²/αx² + m_y²/αy²) / m_z²) / (π αx αy m_z⁴); Smith masking with the exact
Beckmann Λ, G1(v) = 1 / (1 + Λ(a)), Λ(a) = (erf(a) - 1) / 2 + exp(-a²) / (2 a √π),
a = v_z / sqrt(αx² v_x² + αy² v_y²) (= 1 / (α tan θv) when isotropic); `alpha` is a number,
an (N,) tensor or an anisotropic pair (αx, αy)
(Mitsuba 3 uses a rational approximation of G1, within 0.35%, which does not match the density
its visible-normal sampler draws from; here the sampler, the pdf and eval use the same G1).
Visible normals are sampled by inverting the CDF of the visible slopes (Heitz and d'Eon 2014,
"Importance sampling microfacet-based BSDFs using the distribution of visible normals", with
Jakob's fitted first guess, then safeguarded Halley steps on the CDF of the slope: see
`_visible_slopes`), p(m | v) = G1(v) max(0, v·m) D(m) / v_z. Computed in float64.
"""
from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor

from ..vecmath import dot

INV_SQRT_PI = 1.0 / math.sqrt(math.pi)


def _tan2(m: Tensor) -> Tensor:
    return (m[:, 0] ** 2 + m[:, 1] ** 2) / (m[:, 2] ** 2).clamp_min(1e-300)


def _axy(alpha, device):
    a = tuple(alpha) if isinstance(alpha, (tuple, list)) else (alpha, alpha)
    return tuple(torch.as_tensor(x, device=device).double() for x in a)


def beckmann_d(m: Tensor, alpha) -> Tensor:
    """Normal distribution D(m), (N,). m: (N, 3) unit; alpha: scalar, (N,) or (αx, αy)."""
    md = m.double()
    ax, ay = _axy(alpha, m.device)
    cos2 = md[:, 2] ** 2
    e = (md[:, 0] ** 2 / (ax * ax) + md[:, 1] ** 2 / (ay * ay)) / cos2.clamp_min(1e-300)
    d = torch.exp(-e) / (math.pi * ax * ay * cos2 * cos2).clamp_min(1e-300)
    return torch.where(md[:, 2] > 0, d, torch.zeros_like(d)).to(m.dtype)


def beckmann_lambda(v: Tensor, alpha) -> Tensor:
    """Smith's Λ(v) for Beckmann, (N,), float64."""
    vd = v.double()
    ax, ay = _axy(alpha, v.device)
    axy_len = (ax * ax * vd[:, 0] ** 2 + ay * ay * vd[:, 1] ** 2).sqrt()
    a = vd[:, 2].abs() / axy_len.clamp_min(1e-300)        # 1 / (α tan θ)
    lam = (torch.erf(a) - 1) / 2 + torch.exp(-a * a) / (2 * a * math.sqrt(math.pi)).clamp_min(1e-300)
    return torch.where(a < 25, lam, torch.zeros_like(lam)).clamp_min(0)  # (a >= 25: Λ < 1e-270)


def beckmann_g1(v: Tensor, m: Tensor, alpha) -> Tensor:
    """Smith's monodirectional masking G1(v, m), (N,)."""
    g = (1.0 / (1.0 + beckmann_lambda(v, alpha))).to(v.dtype)
    ok = (dot(v, m) * v[:, 2]) > 0
    return torch.where(ok & (v[:, 2] != 0), g, torch.zeros_like(g))


def beckmann_sample_normal(u: Tensor, alpha) -> Tensor:
    """Plain normal sampling, p(m) = D(m) cos θm: tan² θ = -α² ln(1 - u0), φ = 2π u1
    (anisotropic: the visible normals seen from the normal, whose density is D(m) cos θm)."""
    if isinstance(alpha, (tuple, list)):
        z = torch.zeros(u.shape[0], 3, dtype=u.dtype, device=u.device)
        z[:, 2] = 1
        return beckmann_sample_visible(z, u, alpha)
    ud = u.double()
    al = torch.as_tensor(alpha, device=u.device).double()
    t2 = -al * al * torch.log1p(-ud[:, 0])
    cos_t = 1.0 / (1 + t2).sqrt()
    sin_t = (t2 / (1 + t2)).sqrt()
    phi = 2 * math.pi * ud[:, 1]
    return torch.stack([sin_t * torch.cos(phi), sin_t * torch.sin(phi), cos_t], -1).to(u.dtype)


def beckmann_pdf_normal(m: Tensor, alpha) -> Tensor:
    return beckmann_d(m, alpha) * m[:, 2].clamp_min(0)


def _erfinv_guess(y: Tensor) -> Tensor:
    """Winitzki's approximation of erfinv(y), |y| < 1 (relative error below 2e-3): a log and two
    square roots, a first guess for Halley's steps (the exact erfinv costs as much as three of
    them in a fused stage's float64 code)."""
    w = torch.log((1 - y) * (1 + y))
    b = 4.330746750799873 + 0.5 * w  # 2 / (π a) + w / 2, a = 0.147
    return torch.copysign(torch.sqrt(torch.sqrt(b * b - w / 0.147) - b), y)


def _visible_slopes(theta: Tensor, u: Tensor, tan_t: Optional[Tensor] = None):
    """Slopes (x, y) of the unit-roughness Beckmann surface seen from elevation θ (from the
    normal; tan_t its tangent, else tan θ), x along the view: the inverse of the visible-slope
    CDF, float64 (N,).

    CDF(x) = norm (1 + erf(x) + tanθ e^{-x²} / √π) on x ≤ cot θ; its derivatives
    CDF' = norm (2 / √π) e^{-x²} (1 - x tanθ) and CDF'' = norm (2 / √π) e^{-x²} (-2x (1 - x tanθ) - tanθ)
    cost no transcendental beyond the e^{-x²} the value has. The first guess is Jakob's fit in the
    erf domain (b = erf(x)), mapped to x by Winitzki's approximation; then three safeguarded
    Halley steps on CDF(x) - u1 (bisection when a step leaves the bracket [-6, min(cot θ, 6)],
    which holds the root for u1 in [1e-6, 1 - 1e-7]: CDF(-6) < 3e-16, 1 - CDF(6) < 1e-16).
    Measured against 12 of the Newton steps in the erf domain that this replaced (each an erfinv):
    relative error of the slope at most 1.9e-10 over θ in [1e-4, π/2 - 1e-4] and u1 in
    [1e-6, 1 - 1e-7] (2^20 random pairs and the domain's ends; 2 steps: 5.9e-5), far below the
    float32 normal it becomes. At normal incidence (tan θ = 0, CDF = (1 + erf x) / 2) the guess
    is Winitzki's erfinv(2 u1 - 1) and the steps refine it: no case of its own."""
    u1 = u[:, 0].clamp(1e-6, 1 - 1e-7)
    if tan_t is None:
        tan_t = torch.tan(theta)
    cot_t = 1.0 / tan_t.clamp_min(1e-300)
    hi_b = torch.erf(cot_t)
    norm = 1.0 / (1 + hi_b + INV_SQRT_PI * tan_t * torch.exp(-cot_t * cot_t))
    fit = 1 + theta * (-0.876 + theta * (0.4265 - 0.0594 * theta))
    # the fitted guess b = hi - (1 + hi) (1 - u1)^fit, by exp and log1p: a loop of the stage's
    # package stays vector code (std::pow, like tan, sin and cos of float64, is a scalar call
    # per lane there)
    b = hi_b - (1 + hi_b) * torch.exp(fit * torch.log1p(-u1))
    x = _erfinv_guess(b.clamp(-1 + 1e-15, 1 - 1e-15))
    lo = torch.full_like(u1, -6.0)
    hi = cot_t.clamp_max(6.0)
    c = norm * (2 * INV_SQRT_PI)
    for _ in range(3):
        x = torch.where((x >= lo) & (x <= hi), x, 0.5 * (lo + hi))
        e = torch.exp(-x * x)
        f = norm * (1 + torch.erf(x) + INV_SQRT_PI * tan_t * e) - u1   # CDF(x) - u1
        g = 1 - x * tan_t
        d1 = c * e * g                                                  # CDF'(x) ≥ 0
        d2 = c * e * (-2 * x * g - tan_t)                               # CDF''(x)
        lo = torch.where(f > 0, lo, x)
        hi = torch.where(f > 0, x, hi)
        den = 2 * d1 * d1 - f * d2
        x = x - 2 * f * d1 / torch.where(den.abs() > 1e-300, den, torch.full_like(den, 1e-300))
    sx = torch.where((x >= lo) & (x <= hi), x, 0.5 * (lo + hi))
    sy = torch.erfinv((2 * u[:, 1].clamp(1e-7, 1 - 1e-7) - 1))
    return sx, sy


def beckmann_sample_visible(v: Tensor, u: Tensor, alpha) -> Tensor:
    """Visible-normal sampling for v (N, 3) with v_z > 0 (stretch, sample, unstretch)."""
    dt = v.dtype
    vd, ud = v.double(), u.double()
    ax, ay = _axy(alpha, v.device)
    vs = torch.stack([ax * vd[:, 0], ay * vd[:, 1], vd[:, 2]], -1)
    vs = vs / vs.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    xy = (vs[:, 0] ** 2 + vs[:, 1] ** 2).sqrt()
    theta = torch.atan2(xy, vs[:, 2])
    # tan θ as the ratio itself (not tan of the angle), at most tan of π/2 as a double
    tan_t = (xy / vs[:, 2].clamp_min(1e-300)).clamp_max(1.633123935319537e16)
    cos_p = torch.where(xy > 0, vs[:, 0] / xy.clamp_min(1e-300), torch.ones_like(xy))
    sin_p = torch.where(xy > 0, vs[:, 1] / xy.clamp_min(1e-300), torch.zeros_like(xy))
    sx, sy = _visible_slopes(theta, ud, tan_t)
    # rotate into the view's azimuth, then unstretch
    tx = (cos_p * sx - sin_p * sy) * ax
    ty = (sin_p * sx + cos_p * sy) * ay
    m = torch.stack([-tx, -ty, torch.ones_like(tx)], -1)
    return (m / m.norm(dim=-1, keepdim=True)).to(dt)


def beckmann_pdf_visible(v: Tensor, m: Tensor, alpha) -> Tensor:
    """p(m | v) = G1(v, m) max(0, v·m) D(m) / v_z."""
    vm = dot(v, m).clamp_min(0)
    return beckmann_g1(v, m, alpha) * vm * beckmann_d(m, alpha) / v[:, 2].clamp_min(1e-30)

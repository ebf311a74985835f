"""The GGX (Trowbridge–Reitz) microfacet distribution, local frame (z = normal).

D(m) = 1 / (π αx αy (m_x²/αx² + m_y²/αy² + m_z²)²), Smith masking
G1(v) = 2 / (1 + sqrt(1 + (αx² v_x² + αy² v_y²) / v_z²)). `alpha` is a number or (N,) tensor
(isotropic), or a pair (αx, αy) along the shading frame's tangent and bitangent (anisotropic). Visible normals are sampled as in Heitz (2018),
"Sampling the GGX Distribution of Visible Normals", p(m | v) = G1(v) max(0, v·m) D(m) / v_z.
Written so that α down to 1e-4 stays finite in float32.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..vecmath import dot


def axy(alpha):
    """(αx, αy) of an isotropic alpha or an anisotropic pair."""
    return tuple(alpha) if isinstance(alpha, (tuple, list)) else (alpha, alpha)


def ggx_d(m: Tensor, alpha: Tensor) -> Tensor:
    """Normal distribution D(m), (N,). m: (N, 3) unit; alpha: scalar, (N,) or (αx, αy)."""
    ax, ay = axy(alpha)
    k = m[:, 0] ** 2 / (ax * ax) + m[:, 1] ** 2 / (ay * ay) + m[:, 2] ** 2
    d = 1.0 / (math.pi * ax * ay * k * k).clamp_min(1e-30)
    return torch.where(m[:, 2] > 0, d, torch.zeros_like(d))


def ggx_g1(v: Tensor, m: Tensor, alpha: Tensor) -> Tensor:
    """Smith's monodirectional masking G1(v, m), (N,)."""
    z2 = v[:, 2] ** 2
    ax, ay = axy(alpha)
    # 1 + α² tan²θ = (z² + αx² x² + αy² y²) / z²
    root = ((z2 + ax * ax * v[:, 0] ** 2 + ay * ay * v[:, 1] ** 2) / z2.clamp_min(1e-30)).sqrt()
    g = 2.0 / (1.0 + root)
    # v and m must lie on the same side of the macro and the micro surface
    ok = (dot(v, m) * v[:, 2]) > 0
    return torch.where(ok & (z2 > 0), g, torch.zeros_like(g))


def ggx_sample_normal(u: Tensor, alpha: Tensor) -> Tensor:
    """Plain normal sampling, p(m) = D(m) cos θm (anisotropic: the visible normals seen from
    the normal itself, whose density is D(m) cos θm)."""
    if isinstance(alpha, (tuple, list)):
        z = torch.zeros(u.shape[0], 3, dtype=u.dtype, device=u.device)
        z[:, 2] = 1
        return ggx_sample_visible(z, u, alpha)
    phi = 2 * math.pi * u[:, 1]
    # tan² θ = α² u / (1 - u)
    t2 = alpha * alpha * u[:, 0] / (1 - u[:, 0]).clamp_min(1e-12)
    cos_t = 1.0 / (1 + t2).sqrt()
    sin_t = (t2 / (1 + t2)).sqrt()
    return torch.stack([sin_t * torch.cos(phi), sin_t * torch.sin(phi), cos_t], -1)


def ggx_pdf_normal(m: Tensor, alpha: Tensor) -> Tensor:
    return ggx_d(m, alpha) * m[:, 2].clamp_min(0)


def ggx_sample_visible(v: Tensor, u: Tensor, alpha: Tensor) -> Tensor:
    """Visible-normal sampling (Heitz 2018) for v (N, 3) with v_z > 0.

    Computed in float64 with 1 - p1² - p2² rearranged to avoid cancellation: at α = 1e-4
    the float32 rim of the disk would otherwise tilt normals by degrees.
    """
    dt = v.dtype
    v, u = v.double(), u.double()
    ax, ay = (torch.as_tensor(a, device=v.device).double() for a in axy(alpha))
    vh = torch.stack([ax * v[:, 0], ay * v[:, 1], v[:, 2]], -1)
    vh = vh / vh.norm(dim=-1, keepdim=True).clamp_min(1e-300)
    lensq = vh[:, 0] ** 2 + vh[:, 1] ** 2
    inv_len = torch.where(lensq > 0, lensq.clamp_min(1e-300).rsqrt(), torch.zeros_like(lensq))
    t1 = torch.stack([-vh[:, 1] * inv_len, vh[:, 0] * inv_len, torch.zeros_like(lensq)], -1)
    t1 = torch.where((lensq > 0)[:, None], t1, torch.tensor([1.0, 0.0, 0.0], dtype=v.dtype, device=v.device))
    t2 = torch.cross(vh, t1, dim=-1)
    r = u[:, 0].sqrt()
    phi = 2 * math.pi * u[:, 1]
    p1 = r * torch.cos(phi)
    rs = r * torch.sin(phi)
    one_minus_s = 0.5 * (1 - vh[:, 2])
    c = (1 - p1 * p1).clamp_min(0).sqrt()
    p2 = one_minus_s * c + (1 - one_minus_s) * rs
    # 1 - p1² - p2² = (1 - r²) + (rs - p2)(rs + p2), with rs - p2 = (1 - s)(rs - c)
    p3 = ((1 - u[:, 0]) + one_minus_s * (rs - c) * (rs + p2)).clamp_min(0).sqrt()
    nh = p1[:, None] * t1 + p2[:, None] * t2 + p3[:, None] * vh
    m = torch.stack([ax * nh[:, 0], ay * nh[:, 1], nh[:, 2].clamp_min(1e-300)], -1)
    return (m / m.norm(dim=-1, keepdim=True)).to(dt)


def ggx_pdf_visible(v: Tensor, m: Tensor, alpha: Tensor) -> Tensor:
    """p(m | v) = G1(v) max(0, v·m) D(m) / v_z."""
    vz = v[:, 2]
    p = ggx_g1(v, m, alpha) * dot(v, m).clamp_min(0) * ggx_d(m, alpha) / vz.clamp_min(1e-30)
    return torch.where(vz > 0, p, torch.zeros_like(p))

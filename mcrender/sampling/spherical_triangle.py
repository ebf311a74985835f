"""Uniform sampling of the solid angle of a triangle (Arvo 1995, "Stratified sampling of
spherical triangles"). Computed in float64: the formulas cancel badly for small solid angles.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor


def _unit(x):
    return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-300)


def solid_angle(p: Tensor, v0: Tensor, v1: Tensor, v2: Tensor) -> Tensor:
    """Solid angle of triangles seen from p, (N,), Van Oosterom–Strackee formula."""
    a, b, c = (_unit((v - p).double()) for v in (v0, v1, v2))
    num = (a * torch.cross(b, c, dim=-1)).sum(-1).abs()
    den = 1 + (a * b).sum(-1) + (b * c).sum(-1) + (c * a).sum(-1)
    return (2 * torch.atan2(num, den)).to(p.dtype)


def sample_spherical_triangle(p: Tensor, v0: Tensor, v1: Tensor, v2: Tensor, u: Tensor):
    """Direction (N, 3) from p, uniform in the solid angle of the triangle; also returns Ω (N,)."""
    dt = p.dtype
    A, B, C = (_unit((v - p).double()) for v in (v0, v1, v2))
    u = u.double()
    n_ab = _unit(torch.cross(A, B, dim=-1))
    n_bc = _unit(torch.cross(B, C, dim=-1))
    n_ca = _unit(torch.cross(C, A, dim=-1))
    # interior angles: between the planes through each vertex
    alpha = torch.acos((-(n_ab * n_ca).sum(-1)).clamp(-1, 1))
    beta = torch.acos((-(n_bc * n_ab).sum(-1)).clamp(-1, 1))
    gamma = torch.acos((-(n_ca * n_bc).sum(-1)).clamp(-1, 1))
    area = (alpha + beta + gamma - math.pi).clamp_min(0)
    # Arvo: choose the sub-triangle area, then the third vertex C' on arc AC
    area_s = u[:, 0] * area
    s = torch.sin(area_s - alpha)
    t = torch.cos(area_s - alpha)
    cos_a, sin_a = torch.cos(alpha), torch.sin(alpha)
    cos_c = (A * B).sum(-1)
    uu = t - cos_a
    vv = s + sin_a * cos_c
    den = (vv * s + uu * t) * sin_a
    q = ((vv * t - uu * s) * cos_a - vv) / torch.where(den.abs() < 1e-300, torch.full_like(den, 1e-300), den)
    q = q.clamp(-1, 1)
    c_perp = _unit(C - (C * A).sum(-1, keepdim=True) * A)
    C2 = q[:, None] * A + (1 - q * q).clamp_min(0).sqrt()[:, None] * c_perp
    # then a point on arc B C' with z = cos of the arc from B
    z = 1 - u[:, 1] * (1 - (C2 * B).sum(-1))
    b_perp = _unit(C2 - (C2 * B).sum(-1, keepdim=True) * B)
    w = z[:, None] * B + (1 - z * z).clamp_min(0).sqrt()[:, None] * b_perp
    return _unit(w).to(dt), area.to(dt)

"""Uniform sampling of the solid angle of a triangle (Arvo 1995, "Stratified sampling of
spherical triangles"), in the working precision (float32) with cancellation-free formulas.

Where the textbook formulas cancel for triangles that subtend a small solid angle, the
quantities are rebuilt from differences that float32 holds exactly enough:
 - the solid angle (Van Oosterom–Strackee) from the edges e1 = v1 - v0, e2 = v2 - v0 and the
   vertex offsets d_i = v_i - p, without normalising first: tan(Ω/2) =
   |d0 · (e1 × e2)| / (|d0||d1||d2| + (d0·d1)|d2| + (d1·d2)|d0| + (d2·d0)|d1|);
 - the great-circle normals of the sides through A from d0 × e1 and e2 × d2 (not from
   crosses of nearly parallel unit vectors);
 - angles between unit vectors from their chord (2 asin(|a - b| / 2)), not acos of a dot, and
   1 ∓ cos c of a side as |A ∓ B|² / 2;
 - 1 - cos b' of the arc A C' as 2 h² sin α (1 + cos c) / den (h = sin(A'/2)): the
   difference of Arvo's numerator and denominator, simplified by angle-sum identities;
 - 1 - cos θ of the final arc as |c' - b|² / 2 and sin θ as √((1 - z)(1 + z)).
Below `mcrender.lights.area.MIN_SOLID_ANGLE` the light sampler uses area sampling instead (the
same test, on the same values, in sample and pdf).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..vecmath import dot


def _dot(a: Tensor, b: Tensor) -> Tensor:
    return dot(a, b)


def _unit(x: Tensor) -> Tensor:
    return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-30)


def _angle(a: Tensor, b: Tensor) -> Tensor:
    """Angle between unit vectors, accurate for nearly equal and nearly opposite ones."""
    d = _dot(a, b)
    small = 2 * torch.asin(((b - a).norm(dim=-1) / 2).clamp(max=1))
    large = math.pi - 2 * torch.asin(((a + b).norm(dim=-1) / 2).clamp(max=1))
    return torch.where(d < 0, large, small)


def _solid_angle_parts(p, v0, v1, v2):
    d0, d1, d2 = v0 - p, v1 - p, v2 - p
    e1, e2 = v1 - v0, v2 - v0
    l0, l1, l2 = d0.norm(dim=-1), d1.norm(dim=-1), d2.norm(dim=-1)
    num = _dot(d0, torch.cross(e1, e2, dim=-1)).abs()
    den = l0 * l1 * l2 + _dot(d0, d1) * l2 + _dot(d1, d2) * l0 + _dot(d2, d0) * l1
    return 2 * torch.atan2(num, den), (d0, d1, d2, e1, e2)


def solid_angle(p: Tensor, v0: Tensor, v1: Tensor, v2: Tensor) -> Tensor:
    """Solid angle of triangles seen from p, (N,) (Van Oosterom–Strackee, from edges)."""
    return _solid_angle_parts(p, v0, v1, v2)[0]


def sample_spherical_triangle(p: Tensor, v0: Tensor, v1: Tensor, v2: Tensor, u: Tensor):
    """Direction (N, 3) from p, uniform in the solid angle of the triangle; also returns Ω (N,)."""
    area, (d0, d1, d2, e1, e2) = _solid_angle_parts(p, v0, v1, v2)
    A, B, C = _unit(d0), _unit(d1), _unit(d2)
    # great-circle normals of the sides through A (orientation: A×B, C×A), from edges
    n_ab = _unit(torch.cross(d0, e1, dim=-1))
    n_ca = _unit(torch.cross(e2, d2, dim=-1))
    alpha = _angle(n_ab, -n_ca)  # interior angle at A
    # Arvo: the sub-triangle of area A' = u0 Ω fixes C' on arc AC, at cos b' = q, with
    # s = sin(A' - α), t = cos(A' - α), uu = t - cos α, vv = s + sin α cos c (c = arc AB), h =
    # sin(A'/2); by sum-to-product identities uu = -2 h sin(A'/2 - α) and
    # vv = 2 h cos(A'/2 - α) - sin α (1 - cos c), which enter only through the closed forms below
    a_sub = u[:, 0] * area
    sin_a = torch.sin(alpha)
    h = torch.sin(a_sub / 2)
    # 1 ± cos c of side c = AB: |A + B|² / 2, and sin² c / (1 + cos c) from the edge cross
    # d0 × e1 while c < 90° (|A - B|² / 2 carries an absolute error ~u, relative u / c)
    one_plus_cos_c = (A + B).norm(dim=-1) ** 2 / 2
    sin_c = torch.cross(d0, e1, dim=-1).norm(dim=-1) / (d0.norm(dim=-1) * d1.norm(dim=-1))
    one_minus_cos_c = torch.where(one_plus_cos_c > 1, sin_c * sin_c / one_plus_cos_c.clamp_min(1e-30),
                                  (A - B).norm(dim=-1) ** 2 / 2)
    # Arvo's denominator (vv s + uu t) sin α, whose two terms cancel for small triangles, in
    # closed form: sin α (2 h² + sin α sin(α - A') (1 - cos c))
    den = sin_a * (2 * h * h + sin_a * torch.sin(alpha - a_sub) * one_minus_cos_c)
    den = torch.where(den.abs() > 0, den, torch.full_like(den, 1e-30))
    # q = ((vv t - uu s) cos α - vv) / den; its distance from 1, which sin b' needs, is
    # den - num = vv (1 - cos A') + uu sin A' = 2 h² sin α (1 + cos c), free of cancellation;
    # C' stays on the arc A C: 1 - q <= 1 - cos b = |C - A|² / 2
    one_minus_q = torch.minimum(2 * h * h * sin_a * one_plus_cos_c / den, (C - A).norm(dim=-1) ** 2 / 2).clamp_min(0)
    cos_b = 1 - one_minus_q
    sin_b = (one_minus_q * (2 - one_minus_q)).sqrt()
    c_perp = _unit(C - _dot(C, A)[:, None] * A)
    C2 = cos_b[:, None] * A + sin_b[:, None] * c_perp
    # then a point on arc B C' uniform in z = cos of the arc from B; 1 - z = u1 |C' - B|² / 2
    one_minus_z = u[:, 1] * (C2 - B).norm(dim=-1) ** 2 / 2
    z = 1 - one_minus_z
    sin_t = (one_minus_z * (1 + z)).clamp_min(0).sqrt()
    b_perp = _unit(C2 - _dot(C2, B)[:, None] * B)
    w = z[:, None] * B + sin_t[:, None] * b_perp
    return _unit(w), area

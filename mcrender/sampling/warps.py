"""Warps from the unit square to directions and points, with their densities.

Directions are in a local frame with z the normal / axis. All functions are batched over the
leading dimension: u (N, 2) in [0, 1)², directions (N, 3).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..vecmath import dot

INV_PI = 1.0 / math.pi
INV_2PI = 0.5 / math.pi
INV_4PI = 0.25 / math.pi

__all__ = [
    "sample_uniform_hemisphere", "pdf_uniform_hemisphere",
    "sample_cosine_hemisphere", "pdf_cosine_hemisphere",
    "sample_uniform_sphere", "pdf_uniform_sphere",
    "sample_uniform_cone", "pdf_uniform_cone",
    "sample_uniform_triangle", "sample_concentric_disk",
    "sample_power_cosine", "pdf_power_cosine",
]


def _safe_sqrt(x: Tensor) -> Tensor:
    return x.clamp_min(0).sqrt()


def sample_uniform_hemisphere(u: Tensor) -> Tensor:
    """Uniform direction on the upper hemisphere, p(w) = 1/(2π) (the estimator of eq. 2).

    Example:
        >>> w = sample_uniform_hemisphere(torch.rand(4, 2))  # (4, 3), w[:, 2] >= 0
    """
    z = u[:, 0]
    r = _safe_sqrt(1 - z * z)
    phi = 2 * math.pi * u[:, 1]
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1)


def pdf_uniform_hemisphere(w: Tensor) -> Tensor:
    return torch.where(w[:, 2] > 0, INV_2PI, 0.0).to(w.dtype)


def sample_concentric_disk(u: Tensor) -> Tensor:
    """Shirley–Chiu concentric map of the square onto the unit disk, (N, 2)."""
    a = 2 * u - 1
    x, y = a[:, 0], a[:, 1]
    first = x.abs() > y.abs()
    r = torch.where(first, x, y)
    safe_x = torch.where(x == 0, torch.ones_like(x), x)
    safe_y = torch.where(y == 0, torch.ones_like(y), y)
    phi = torch.where(first, (math.pi / 4) * (y / safe_x), math.pi / 2 - (math.pi / 4) * (x / safe_y))
    phi = torch.where((x == 0) & (y == 0), torch.zeros_like(phi), phi)
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi)], -1)


def sample_cosine_hemisphere(u: Tensor) -> Tensor:
    """Cosine-weighted hemisphere (Malley's method), p(w) = cos θ / π."""
    d = sample_concentric_disk(u)
    z = _safe_sqrt(1 - dot(d, d))
    return torch.cat([d, z[:, None]], -1)


def pdf_cosine_hemisphere(w: Tensor) -> Tensor:
    return w[:, 2].clamp_min(0) * INV_PI


def sample_uniform_sphere(u: Tensor) -> Tensor:
    """Uniform direction on the sphere, p(w) = 1/(4π)."""
    z = 1 - 2 * u[:, 0]
    r = _safe_sqrt(1 - z * z)
    phi = 2 * math.pi * u[:, 1]
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1)


def pdf_uniform_sphere(w: Tensor) -> Tensor:
    return torch.full(w.shape[:1], INV_4PI, dtype=w.dtype, device=w.device)


def sample_uniform_cone(u: Tensor, cos_max: Tensor | float) -> Tensor:
    """Uniform direction in the cone cos θ >= cos_max around +z, p = 1/(2π(1 - cos_max))."""
    z = 1 - u[:, 0] * (1 - cos_max)
    r = _safe_sqrt(1 - z * z)
    phi = 2 * math.pi * u[:, 1]
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1)


def pdf_uniform_cone(w: Tensor, cos_max: Tensor | float) -> Tensor:
    cos_max = torch.as_tensor(cos_max, dtype=w.dtype, device=w.device)
    p = 1.0 / (2 * math.pi * (1 - cos_max)).clamp_min(1e-30)
    return torch.where(w[:, 2] >= cos_max, p, torch.zeros_like(p))


def sample_uniform_triangle(u: Tensor) -> Tensor:
    """Uniform barycentrics (b1, b2) on a triangle (square-root parametrization), (N, 2).

    The point is (1 - b1 - b2) v0 + b1 v1 + b2 v2; its density is 1 / area.
    """
    s = u[:, 0].sqrt()
    return torch.stack([1 - s, u[:, 1] * s], -1)


def sample_power_cosine(u: Tensor, exponent) -> Tensor:
    """Power-cosine (Phong) lobe around +z, p(w) = (n + 1)/(2π) cos^n θ.

    Cancellation-free for large n: 1 - cos θ = -expm1(log(u) / (n + 1)) and
    sin² θ = (1 - cos θ)(1 + cos θ), so a lobe of width 1e-3 rad keeps float32's precision."""
    one_minus_z = -torch.expm1(torch.log(u[:, 0].clamp_min(1e-38)) / (exponent + 1.0))
    z = 1 - one_minus_z
    r = _safe_sqrt(one_minus_z * (1 + z))
    phi = 2 * math.pi * u[:, 1]
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1)


def pdf_power_cosine(w: Tensor, exponent) -> Tensor:
    c = w[:, 2].clamp_min(0)
    return (exponent + 1.0) * INV_2PI * c ** exponent

"""Fresnel reflectance: dielectric (real η) and conductor (complex η = eta + i k)."""
from __future__ import annotations

import torch
from torch import Tensor


def fresnel_dielectric(cos_i: Tensor, eta: Tensor | float):
    """Unpolarized Fresnel reflectance at a dielectric interface.

    cos_i: (N,) cosine with the normal (negative: arriving from inside); eta = η_int/η_ext.
    Returns (F, cos_t, eta_ti) where cos_t has the sign of the transmitted side and
    eta_ti = η_i/η_t is the ratio that scales tangential components of the refracted ray.
    """
    eta = torch.as_tensor(eta, dtype=cos_i.dtype, device=cos_i.device)
    outside = cos_i >= 0
    eta_it = torch.where(outside, eta, 1 / eta)
    eta_ti = 1 / eta_it
    cos_t2 = 1 - eta_ti * eta_ti * (1 - cos_i * cos_i)
    ci = cos_i.abs()
    ct = cos_t2.clamp_min(0).sqrt()
    a_s = (eta_it * ct - ci) / (eta_it * ct + ci).clamp_min(1e-30)
    a_p = (eta_it * ci - ct) / (eta_it * ci + ct).clamp_min(1e-30)
    F = 0.5 * (a_s * a_s + a_p * a_p)
    matched = (eta == 1).expand_as(F)
    F = torch.where(matched, torch.zeros_like(F), F)
    F = torch.where((ci == 0) & ~matched, torch.ones_like(F), F)
    F = torch.where(cos_t2 <= 0, torch.ones_like(F), F)  # total internal reflection
    cos_t = torch.where(outside, -ct, ct)
    return F.clamp(0, 1), cos_t, eta_ti


def fresnel_conductor(cos_i: Tensor, eta: Tensor, k: Tensor) -> Tensor:
    """Unpolarized Fresnel reflectance of a conductor, (N, 3) for eta, k (3,)."""
    c = cos_i.clamp(0, 1)[:, None]
    c2 = c * c
    s2 = 1 - c2
    e2, k2 = eta * eta, k * k
    t0 = e2 - k2 - s2
    a2pb2 = (t0 * t0 + 4 * e2 * k2).clamp_min(0).sqrt()
    a = (0.5 * (a2pb2 + t0)).clamp_min(0).sqrt()
    t1 = a2pb2 + c2
    t2 = 2 * c * a
    rs = (t1 - t2) / (t1 + t2).clamp_min(1e-30)
    t3 = a2pb2 * c2 + s2 * s2
    t4 = t2 * s2
    rp = rs * (t3 - t4) / (t3 + t4).clamp_min(1e-30)
    return (0.5 * (rp + rs)).clamp(0, 1)

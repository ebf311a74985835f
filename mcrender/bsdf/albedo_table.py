"""Directional-albedo tables for BSDFs without a closed form.

ρ(μo) = ∫ f cos dwi is tabulated on `n_mu` values of μo = cos θo by integrating the BSDF's own
importance-sampling estimator on a stratified grid of `res`² samples (exact lobes make this
nearly noise-free), then linearly interpolated. Tables are detached: albedo only steers
Russian roulette and lobe selection, never a value that is differentiated.
"""
from __future__ import annotations

import torch
from torch import Tensor


def tabulate_albedo(sample_weight, n_mu: int = 32, res: int = 64, device="cpu") -> Tensor:
    """sample_weight(wo (M, 3), u1 (M,), u2 (M, 2)) -> weight (M, 3). Returns (n_mu, 3)."""
    mu = torch.linspace(0.0, 1.0, n_mu, device=device).clamp_min(1e-3)
    g = (torch.arange(res, device=device) + 0.5) / res
    u2 = torch.cartesian_prod(g, g)  # (res², 2)
    u1 = torch.rand(res * res, generator=torch.Generator().manual_seed(7)).to(device)
    s = res * res
    wo = torch.stack([(1 - mu * mu).clamp_min(0).sqrt(), torch.zeros_like(mu), mu], -1)
    wo = wo.repeat_interleave(s, 0)
    with torch.no_grad():
        w = sample_weight(wo, u1.repeat(n_mu), u2.repeat(n_mu, 1))
    return w.view(n_mu, s, 3).mean(1)


def lookup(table: Tensor, cos_o: Tensor) -> Tensor:
    """Linear interpolation of a (n_mu, 3) table at cos θo (N,) -> (N, 3); 0 below the surface."""
    n = table.shape[0]
    x = cos_o.clamp(0, 1) * (n - 1)
    i0 = x.floor().long().clamp(0, n - 2)
    f = (x - i0.to(x.dtype))[:, None]
    v = table[i0] * (1 - f) + table[i0 + 1] * f
    return torch.where((cos_o > 0)[:, None], v, torch.zeros_like(v))

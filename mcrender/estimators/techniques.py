"""Sampling techniques shared by estimators and integrators.

`sample_direction` draws wi by uniform hemisphere (eq. 2), cosine hemisphere, or the BSDF
(eq. 7); materials that are pure Dirac deltas are always sampled by their BSDF (no density can
find them). `direction_pdf` is the density the chosen technique assigns to a given direction,
as MIS needs. Sampled directions are detached; f·cos is re-evaluated with autograd and divided
by the detached pdf (unbiased gradients even when the pdf depends on a parameter).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..bsdf.base import BSDFSample
from ..sampling.frame import Frame
from ..sampling.warps import INV_2PI, sample_cosine_hemisphere, sample_uniform_hemisphere
from ..types import Interaction


def side_normal(si: Interaction, wo: Tensor) -> Tensor:
    """Shading normal flipped to the side of wo (the hemisphere that uniform/cosine sample)."""
    ns = si.ns.detach()
    return torch.where(((ns * wo).sum(-1, keepdim=True) >= 0), ns, -ns)


def sample_direction(scene, si: Interaction, wo: Tensor, mat: Tensor, kind: str, sampler) -> BSDFSample:
    n = len(si)
    u1, u2 = sampler.next_1d(n), sampler.next_2d(n)
    if kind == "bsdf":
        return scene.bsdf_table.sample(mat, si, wo, u1, u2)
    local = sample_uniform_hemisphere(u2) if kind == "uniform" else sample_cosine_hemisphere(u2)
    wi = Frame.from_normal(side_normal(si, wo)).to_world(local).detach()
    pdf = (torch.full_like(wi[:, 0], INV_2PI) if kind == "uniform" else local[:, 2].clamp_min(0) / math.pi)
    f = scene.bsdf_table.eval(mat, si, wo, wi)
    ok = pdf > 0
    weight = torch.where(ok[:, None], f / torch.where(ok, pdf, torch.ones_like(pdf))[:, None], 0.0)
    no = torch.zeros(n, dtype=torch.bool, device=wi.device)
    if not scene.bsdf_table.has_delta:
        return BSDFSample(wi, weight, torch.where(ok, pdf, torch.zeros_like(pdf)), no, torch.ones_like(pdf))
    # delta-only materials keep their own (BSDF) sample
    delta_only = scene.bsdf_table.delta_only.to(mat.device)[mat]
    bs = scene.bsdf_table.sample(mat, si, wo, u1, u2)
    return BSDFSample(torch.where(delta_only[:, None], bs.wi, wi),
                      torch.where(delta_only[:, None], bs.weight, weight),
                      torch.where(delta_only, bs.pdf, pdf),
                      torch.where(delta_only, bs.is_delta, torch.zeros_like(bs.is_delta)),
                      torch.where(delta_only, bs.eta, torch.ones_like(bs.eta)))


def direction_pdf(scene, si: Interaction, wo: Tensor, wi: Tensor, mat: Tensor, kind: str) -> Tensor:
    """Density of `sample_direction(kind)` at wi (detached), (N,)."""
    with torch.no_grad():
        if kind == "bsdf":
            return scene.bsdf_table.pdf(mat, si, wo, wi)
        c = (side_normal(si, wo) * wi).sum(-1)
        p = torch.full_like(c, INV_2PI) if kind == "uniform" else c.clamp_min(0) / math.pi
        p = torch.where(c > 0, p, torch.zeros_like(p))
        delta_only = scene.bsdf_table.delta_only.to(mat.device)[mat]
        return torch.where(delta_only, torch.zeros_like(p), p)

"""Direction sampling techniques shared by estimators and integrators.

`sample_direction` draws wi by uniform hemisphere (eq. 2), cosine hemisphere, or the BSDF
(eq. 7); materials that are pure Dirac deltas are always sampled by their BSDF (no density can
find them). `direction_pdf` is the density the chosen technique assigns to a given direction,
as MIS needs. Sampled directions are detached; f·cos is re-evaluated with autograd and divided
by the detached pdf (unbiased gradients even when the pdf depends on a parameter).

Uniform and cosine sampling use the hemisphere on the side of wo (the shading frame's z flipped
where wo lies below it): both densities are rotationally symmetric, so the frame's tangents do
not matter.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..bsdf.base import BSDFSample
from ..fused import fused
from ..sampling.warps import (
    INV_2PI,
    sample_cosine_hemisphere,
    sample_uniform_hemisphere,
)
from ..shading import ShadingPoint


def _side(sp: ShadingPoint) -> Tensor:
    """+1 where wo is above the shading frame, -1 below, (N,)."""
    return torch.where(sp.wo_local[:, 2].detach() >= 0, 1.0, -1.0).to(sp.wo.dtype)


def fuses_bsdf_stages(scene, sampling: bool = False) -> bool:
    """Whether stages made mostly of BSDF queries run fused for this scene's materials (see
    BSDFTable.fuses_well, and sampling_fuses_well for stages that sample the BSDFs; a research
    scene's own table without them: yes)."""
    return getattr(scene.bsdf_table, "sampling_fuses_well" if sampling else "fuses_well", True)


def sample_direction(scene, sp: ShadingPoint, kind: str, sampler,
                     purposes=("lobe", "direction")) -> BSDFSample:
    """Sample wi at each shading point by `kind` ('uniform', 'cosine' or 'bsdf').

    purposes: the sampler dimensions of the lobe choice and the direction (the distribution
    integrator's branches draw from their own, see mcrender.samplers.base)."""
    n = sp.rows
    u1, u2 = sampler.next_1d(n, purposes[0], sp.slot), sampler.next_2d(n, purposes[1], sp.slot)
    return _sample_direction_stage(scene, sp, kind, u1, u2)


@fused(when=lambda scene, *a, **k: fuses_bsdf_stages(scene, sampling=True))  # (else grouped, eager)
def _sample_direction_stage(scene, sp: ShadingPoint, kind: str, u1: Tensor, u2: Tensor) -> BSDFSample:
    """`sample_direction_from` as a fused stage (see mcrender.fused)."""
    return sample_direction_from(scene, sp, kind, u1, u2)


def sample_direction_from(scene, sp: ShadingPoint, kind: str, u1: Tensor, u2: Tensor) -> BSDFSample:
    """`sample_direction` from given uniforms: u1 (N,) the lobe choice, u2 (N, 2) the direction."""
    n = sp.rows
    table = scene.bsdf_table
    if kind == "bsdf":
        return table.sample(sp, u1, u2)
    local = sample_uniform_hemisphere(u2) if kind == "uniform" else sample_cosine_hemisphere(u2)
    local = local * torch.stack([torch.ones_like(local[:, 0]), torch.ones_like(local[:, 0]), _side(sp)], -1)
    wi = sp.frame_detached.to_world(local).detach()
    cos = local[:, 2].abs()
    pdf = torch.full_like(cos, INV_2PI) if kind == "uniform" else cos / math.pi
    f = table.eval(sp, wi)
    ok = pdf > 0
    weight = torch.where(ok[:, None], f / torch.where(ok, pdf, torch.ones_like(pdf))[:, None], 0.0)
    no = torch.zeros(n, dtype=torch.bool, device=wi.device)
    if not table.has_delta:
        return BSDFSample(wi, weight, torch.where(ok, pdf, torch.zeros_like(pdf)), no, torch.ones_like(pdf))
    # delta-only materials keep their own (BSDF) sample
    delta_only = table.delta_only.to(sp.mat.device)[sp.mat]
    bs = table.sample(sp, u1, u2)
    return BSDFSample(torch.where(delta_only[:, None], bs.wi, wi),
                      torch.where(delta_only[:, None], bs.weight, weight),
                      torch.where(delta_only, bs.pdf, pdf),
                      torch.where(delta_only, bs.is_delta, torch.zeros_like(bs.is_delta)),
                      torch.where(delta_only, bs.eta, torch.ones_like(bs.eta)))


def direction_pdf(scene, sp: ShadingPoint, wi: Tensor, kind: str) -> Tensor:
    """Density of `sample_direction(kind)` at wi (detached), (N,)."""
    with torch.no_grad():
        if kind == "bsdf":
            return scene.bsdf_table.pdf(sp, wi)
        c = _side(sp) * sp.to_local(wi)[:, 2]
        p = torch.full_like(c, INV_2PI) if kind == "uniform" else c.clamp_min(0) / math.pi
        p = torch.where(c > 0, p, torch.zeros_like(p))
        if not scene.bsdf_table.has_delta:
            return p
        delta_only = scene.bsdf_table.delta_only.to(sp.mat.device)[sp.mat]
        return torch.where(delta_only, torch.zeros_like(p), p)


def eval_with_direction_pdf(scene, sp: ShadingPoint, wi: Tensor, kind: str):
    """(f cos (N, 3), density of `kind` at wi (N,)): one material dispatch for BSDF sampling."""
    if kind == "bsdf":
        f, p = scene.bsdf_table.eval_pdf(sp, wi)
        return f, p.detach()
    return scene.bsdf_table.eval(sp, wi), direction_pdf(scene, sp, wi, kind)

"""Dispatch of BSDF queries over a batch that mixes materials.

Only the materials present in the batch are evaluated; a batch of one material skips masking.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from ..types import Interaction
from .base import BSDF, BSDFSample
from .lambertian import Lambertian


class _PerPointLambertian(Lambertian):
    """Several diffuse materials evaluated as one, with a reflectance per point (N, 3)."""

    def __init__(self, reflectance: Tensor):
        self.reflectance = reflectance


class BSDFTable:
    def __init__(self, bsdfs: Sequence[BSDF]):
        self.bsdfs = list(bsdfs)
        self.has_delta = any(b.has_delta for b in self.bsdfs)
        self.has_smooth = any(b.has_smooth for b in self.bsdfs)
        self.delta_only = torch.tensor([b.has_delta and not b.has_smooth for b in self.bsdfs] or [False])
        # diffuse materials are merged: one evaluation with gathered reflectances, no masking
        self.all_diffuse = all(type(b) is Lambertian for b in self.bsdfs)

    def _groups(self, mat: Tensor):
        if len(self.bsdfs) == 1:
            yield self.bsdfs[0], None
            return
        if self.all_diffuse:
            R = torch.stack([b.reflectance for b in self.bsdfs])
            yield _PerPointLambertian(R[mat]), None
            return
        present = (torch.bincount(mat, minlength=len(self.bsdfs)) > 0).nonzero()[:, 0].tolist()
        if len(present) == 1:
            yield self.bsdfs[present[0]], None
            return
        for k in present:
            yield self.bsdfs[k], (mat == k).nonzero()[:, 0]

    def eval(self, mat: Tensor, si: Interaction, wo: Tensor, wi: Tensor) -> Tensor:
        if mat.numel() == 0:
            return wo.new_zeros(0, 3)
        out = None
        for b, idx in self._groups(mat):
            if idx is None:
                return b.eval(si, wo, wi)
            v = b.eval(si.index(idx), wo[idx], wi[idx])
            out = (wo.new_zeros(wo.shape[0], 3) if out is None else out).index_put((idx,), v)
        return out

    def pdf(self, mat, si, wo, wi) -> Tensor:
        if mat.numel() == 0:
            return wo.new_zeros(0)
        out = wo.new_zeros(wo.shape[0])
        for b, idx in self._groups(mat):
            if idx is None:
                return b.pdf(si, wo, wi)
            out = out.index_put((idx,), b.pdf(si.index(idx), wo[idx], wi[idx]))
        return out

    def albedo(self, mat, si, wo) -> Tensor:
        out = wo.new_zeros(wo.shape[0], 3)
        if mat.numel() == 0:
            return out
        for b, idx in self._groups(mat):
            if idx is None:
                return b.albedo(si, wo)
            out = out.index_put((idx,), b.albedo(si.index(idx), wo[idx]))
        return out

    def sample(self, mat, si, wo, u1, u2) -> BSDFSample:
        n = wo.shape[0]
        if n == 0:
            return BSDFSample(wo, wo.new_zeros(0, 3), wo.new_zeros(0), torch.zeros(0, dtype=torch.bool, device=wo.device),
                              wo.new_zeros(0))
        wi, weight = wo.new_zeros(n, 3), wo.new_zeros(n, 3)
        pdf, eta = wo.new_zeros(n), wo.new_ones(n)
        delta = torch.zeros(n, dtype=torch.bool, device=wo.device)
        for b, idx in self._groups(mat):
            if idx is None:
                return b.sample(si, wo, u1, u2)
            s = b.sample(si.index(idx), wo[idx], u1[idx], u2[idx])
            wi = wi.index_put((idx,), s.wi)
            weight = weight.index_put((idx,), s.weight)
            pdf = pdf.index_put((idx,), s.pdf)
            eta = eta.index_put((idx,), s.eta)
            delta = delta.index_put((idx,), s.is_delta)
        return BSDFSample(wi, weight, pdf, delta, eta)

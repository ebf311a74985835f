"""Dispatch of BSDF queries over a batch of shading points that mixes materials.

Only the materials present in the batch are evaluated (`ShadingPoint.groups`, computed once per
vertex); a batch of one material skips masking; several diffuse materials are merged into one
evaluation with a gathered reflectance. Compiled (mcrender.fused), a scene of up to MASKED_MAX
materials evaluates each on every lane and selects per lane: no data-dependent grouping.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from ..shading import ShadingPoint
from ..types import take
from .base import BSDF, BSDFSample
from .lambertian import Lambertian

# compiled stages evaluate up to this many materials on every lane (beyond it, the grouped eager
# dispatch: its graph breaks cost less than evaluating every material everywhere)
MASKED_MAX = 8
# ... and stages made mostly of BSDF queries run fused up to this many (see fuses_well)
MASKED_CHEAP = 4


class _PerPointLambertian(Lambertian):
    """Several diffuse materials evaluated as one, with a reflectance per point (N, 3)."""

    def __init__(self, reflectance: Tensor):
        self.reflectance = reflectance


def _scatter(parts, n: int):
    """Assemble per-group results [(idx, value tuple)] into full-length tensors."""
    out = None
    for idx, vals in parts:
        if out is None:
            out = [v.new_zeros((n,) + v.shape[1:]) for v in vals]
        out = [o.index_put((idx,), v) for o, v in zip(out, vals)]
    return out


class BSDFTable:
    """The scene's materials by index; every query takes a ShadingPoint (its `mat` field)."""

    def __init__(self, bsdfs: Sequence[BSDF]):
        self.bsdfs = list(bsdfs)
        self.has_delta = any(b.has_delta for b in self.bsdfs)
        self.has_smooth = any(b.has_smooth for b in self.bsdfs)
        self.delta_only = torch.tensor([b.has_delta and not b.has_smooth for b in self.bsdfs] or [False])
        # diffuse materials are merged: one evaluation with gathered reflectances, no masking
        self.all_diffuse = all(type(b) is Lambertian and not b.textures for b in self.bsdfs)
        # anisotropic BSDFs orient their lobes along ∂p/∂u: only then do interactions carry it
        self.needs_tangents = any(b.needs_tangents for b in self.bsdfs)

    @property
    def masked_evaluations(self) -> int:
        """How many evaluations a compiled (masked) query runs on every lane: one where the
        materials are merged (a single one, or all plain diffuse), else one per material."""
        return 1 if len(self.bsdfs) <= 1 or self.all_diffuse else len(self.bsdfs)

    @property
    def fuses_well(self) -> bool:
        """Whether stages whose cost is mostly BSDF queries (light sample setup, direction
        sampling, the path's continuation) should run fused: with at most MASKED_CHEAP masked
        evaluations. Beyond that the grouped eager dispatch costs less (measured on the Veach
        scene, 6 materials with 4 rough metals: its light setup fused took 642 ns per point, its
        visible-slope sampling 3.9 µs, against ~400 ns grouped and eager)."""
        return self.masked_evaluations <= MASKED_CHEAP

    @property
    def kinds(self) -> list:
        """Registry names of the BSDF kinds present (what the pipeline evaluates)."""
        return sorted({b.name for b in self.bsdfs})

    def _apply(self, sp: ShadingPoint, query, *args):
        """query(bsdf, sp_subset, *args_subset) -> tuple of tensors, over the groups present."""
        if self.all_diffuse and len(self.bsdfs) > 1:
            R = torch.stack([b.reflectance for b in self.bsdfs])
            return query(_PerPointLambertian(take(R, sp.mat)), sp, *args)
        if torch.compiler.is_compiling() and 1 < len(self.bsdfs) <= MASKED_MAX:
            # compiled (mcrender.fused): grouping is data-dependent (a host sync, a graph break);
            # each of the scene's materials runs on every lane inside the fused kernel instead,
            # and each lane keeps its own material's values (the others' are discarded by where,
            # NaNs included)
            out = None
            for k, b in enumerate(self.bsdfs):
                vals = query(b, sp, *args)
                if out is None:
                    out = list(vals)
                    continue
                m = sp.mat == k
                out = [torch.where(m.view((-1,) + (1,) * (v.dim() - 1)), v, o) for o, v in zip(out, vals)]
            return tuple(out)
        groups = sp.groups(len(self.bsdfs))
        if groups[0][1] is None:
            return query(self.bsdfs[groups[0][0]], sp, *args)
        parts = [(idx, query(self.bsdfs[k], sp.index(idx), *(a[idx] for a in args))) for k, idx in groups]
        return tuple(_scatter(parts, sp.rows))

    def eval(self, sp: ShadingPoint, wi: Tensor) -> Tensor:
        if sp.rows == 0:
            return wi.new_zeros(0, 3)
        return self._apply(sp, lambda b, s, w: (b.eval(s, w),), wi)[0]

    def pdf(self, sp: ShadingPoint, wi: Tensor) -> Tensor:
        if sp.rows == 0:
            return wi.new_zeros(0)
        return self._apply(sp, lambda b, s, w: (b.pdf(s, w),), wi)[0]

    def eval_pdf(self, sp: ShadingPoint, wi: Tensor):
        if sp.rows == 0:
            return wi.new_zeros(0, 3), wi.new_zeros(0)
        return self._apply(sp, lambda b, s, w: b.eval_pdf(s, w), wi)

    def albedo(self, sp: ShadingPoint) -> Tensor:
        if sp.rows == 0:
            return sp.wo.new_zeros(0, 3)
        return self._apply(sp, lambda b, s: (b.albedo(s),))[0]

    def sample(self, sp: ShadingPoint, u1: Tensor, u2: Tensor) -> BSDFSample:
        if sp.rows == 0:
            return BSDFSample.empty(sp.wo)

        def q(b, s, a, c):
            r = b.sample(s, a, c)
            return r.wi, r.weight, r.pdf, r.is_delta, r.eta
        return BSDFSample(*self._apply(sp, q, u1, u2))

"""The shading point: everything a BSDF, a light sampler or an estimator asks about a vertex,
built once per vertex.

    sp = ShadingPoint.make(si, wo, mat)     # si: Interaction (N), wo: (N, 3), mat: (N,)
    f, p = scene.bsdf_table.eval_pdf(sp, wi)

It holds the surface interaction, the outgoing direction wo (towards the previous vertex), the
material index, the shading frame (z = shading normal, differentiable) and wo in that frame.
Every BSDF query at the vertex reuses the frame instead of rebuilding it; sampling decisions use
its detached copy. Which materials are present (the dispatch groups) is computed at most once.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional

import torch
from torch import Tensor

from .samplers.base import Slot
from .sampling.frame import Frame
from .types import Interaction, take
from .vecmath import rows_where


def shading_frame(si: Interaction) -> Frame:
    """The shading frame of interactions: z = ns; x along ∂p/∂u when si carries it
    (anisotropic BSDFs, Mitsuba's convention), else any tangent (isotropic BSDFs do not see it)."""
    return Frame.from_normal(si.ns) if si.dpdu is None else Frame.from_normal_tangent(si.ns, si.dpdu)


@dataclass(frozen=True)
class ShadingPoint:
    """si: the interaction (N); wo: (N, 3) unit direction to the viewer (world);
    mat: (N,) material index; frame: shading frame of si.ns; wo_local: (N, 3) wo in it."""

    si: Interaction
    wo: Tensor
    mat: Tensor
    frame: Frame
    wo_local: Tensor
    slot: Optional[Slot] = None  # camera sample, copy and depth of each row (for samplers)

    @staticmethod
    def make(si: Interaction, wo: Tensor, mat: Tensor, slot: Optional[Slot] = None) -> "ShadingPoint":
        """The shading frame: z = ns; x along ∂p/∂u when the interaction carries it (anisotropic
        BSDFs, Mitsuba's convention), else any tangent (isotropic BSDFs do not see it)."""
        fr = shading_frame(si)
        return ShadingPoint(si, wo, mat, fr, fr.to_local(wo), slot)

    def __len__(self) -> int:
        return self.wo.shape[0]

    @property
    def rows(self):
        """The batch size: len(), but symbolic under torch.export (len() must return an int,
        which would fix the size; see mcrender.aot)."""
        return self.wo.shape[0]

    # -- views ---------------------------------------------------------------------------------
    @property
    def ns(self) -> Tensor:
        return self.si.ns

    @property
    def frame_detached(self) -> Frame:
        """The frame without its autograd graph: sampled directions are decisions (views, no
        copies; not a cached_property, whose lock a fused stage cannot trace)."""
        f = self.frame
        return Frame(f.s.detach(), f.t.detach(), f.n.detach())

    def to_local(self, w: Tensor) -> Tensor:
        return self.frame.to_local(w)

    def index(self, idx) -> "ShadingPoint":
        return ShadingPoint(self.si.index(idx), take(self.wo, idx), take(self.mat, idx),
                            self.frame.index(idx), take(self.wo_local, idx),
                            None if self.slot is None else self.slot.index(idx))

    def repeat(self, k: int) -> "ShadingPoint":
        """Each point k times in a row (for k samples per point): (N) -> (N k)."""
        if k == 1:
            return self
        sp = self.index(torch.arange(len(self), device=self.wo.device).repeat_interleave(k))
        return sp if self.slot is None else replace(sp, slot=self.slot.repeat(k))

    # -- material dispatch -------------------------------------------------------------------
    def groups(self, unit_of: Tensor, n_units: int):
        """[(unit, point indices or None for all)] of the evaluation units present, where
        unit_of: (M,) long, on mat's device, maps material indices to n_units units (BSDFTable).

        Computed once per shading point and partition (one host sync) and shared by eval, pdf
        and sample."""
        cache = self.__dict__.setdefault("_groups", {})
        key = id(unit_of)
        if key not in cache:
            if n_units == 1:
                g = [(0, None)]
            else:
                unit = unit_of[self.mat]
                present = (torch.bincount(unit, minlength=n_units) > 0).nonzero()[:, 0].tolist()
                g = [(present[0], None)] if len(present) == 1 else \
                    [(k, rows_where(unit == k)) for k in present]
            cache[key] = (unit_of, g)  # (unit_of kept alive: its id stays its own)
        return cache[key][1]

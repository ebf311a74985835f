"""Dispatch of BSDF queries over a batch of shading points that mixes materials.

Materials of one kind that differ only in their parameters (the four rough metals of a Veach
scene, the diffuse walls of a Cornell box) are one evaluation unit, evaluated once with their
parameters gathered per point. Only the units present in the batch are evaluated
(`ShadingPoint.groups`, computed once per vertex); a batch of one unit skips masking. Compiled
(mcrender.fused), a scene of up to MASKED_MAX units evaluates each on every lane and selects per
lane: no data-dependent grouping. Sampling where a material's sampler iterates stays grouped
(each unit a fused stage of its own points), except that a unit that does not iterate and
holds a quarter of the points or more samples every point (`BSDFTable._base_unit`).
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor

from .. import fused
from ..shading import ShadingPoint
from ..types import take
from ..vecmath import put
from .base import BSDF, BSDFSample

# compiled stages evaluate up to this many materials on every lane (beyond it, the grouped eager
# dispatch: its graph breaks cost less than evaluating every material everywhere)
MASKED_MAX = 8
# ... and stages made mostly of BSDF queries run fused up to this many (see fuses_well)
MASKED_CHEAP = 4
# grouped sampling: a unit with at least this share of the points samples all of them
# (BSDFTable._base_unit)
BASE_SHARE = 0.25


def _scatter(parts, n: int):
    """Assemble per-group results [(idx, value tuple)] into full-length tensors (rows of no
    group stay 0). Each group's rows are copied in place into one buffer per value (vecmath.put:
    a native row copy on the CPU, else index_copy_, differentiable): an out-of-place index_put
    copied the whole buffer for every group (Veach scene, 16 spp: 60 calls, 20 ms)."""
    out = None
    for idx, vals in parts:
        if out is None:
            out = [v.new_zeros((n,) + v.shape[1:]) for v in vals]
        for o, v in zip(out, vals):
            put(o, idx, v.to(o.dtype))
    return out


def _own_buffers(out, inputs) -> bool:
    """Whether the tensors out are contiguous and share no storage with each other or with any
    tensor of inputs (tensors, or dataclasses and tuples of them, e.g. a ShadingPoint): a fused
    stage's results may alias (a result that is an input, or one tensor twice); then they are
    copied before rows are put into them."""
    from ..aot import flatten
    leaves: list = []
    flatten(tuple(inputs), leaves)
    ptrs = [t.untyped_storage().data_ptr() for t in out]
    seen = {t.untyped_storage().data_ptr() for t in leaves}
    return all(t.is_contiguous() for t in out) and len(set(ptrs)) == len(ptrs) and not seen.intersection(ptrs)


def unit_keys(bsdfs: Sequence[BSDF], merge) -> list:
    """Each material's merge key, None where it is not merged: a kind merges only where its
    own class defines merge_key (a subclass, e.g. a research plugin with settings of its own,
    does not inherit it), without textures and where merge(bsdf); the key adds the class and
    the parameters' shapes, dtypes and devices."""
    out = []
    for b in bsdfs:
        key = b.merge_key() if "merge_key" in type(b).__dict__ and merge(b) and not b.textures else None
        if key is not None:
            key = (type(b), key, tuple((n, tuple(v.shape), v.dtype, v.device) for n, v in b.params().items()))
        out.append(key)
    return out


class _Units:
    """The materials partitioned into evaluation units: materials of one kind that differ only
    in their tensor parameters (equal `BSDF.merge_key`, equal parameter shapes, no textures) are
    one unit, evaluated once with per-point parameters (`BSDF.merge`); any other is a unit of
    its own.

    members: material indices per unit (in order of first appearance); unit_of: (M,) long,
    each material's unit."""

    def __init__(self, bsdfs: Sequence[BSDF], merge):
        keys: dict = {}
        for k, key in enumerate(unit_keys(bsdfs, merge)):
            keys.setdefault(("alone", k) if key is None else key, []).append(k)
        self.bsdfs = list(bsdfs)
        self.members = list(keys.values())
        unit_of, pos = [0] * len(bsdfs), [0] * len(bsdfs)
        for u, ks in enumerate(self.members):
            for j, k in enumerate(ks):
                unit_of[k], pos[k] = u, j
        self.unit_of = torch.tensor(unit_of or [0])
        # per unit, (M,): each member's place in it, 0 for the other materials (whose lanes a
        # masked query evaluates too, and discards: their index must stay in bounds)
        self.place = [torch.tensor([p if unit_of[k] == u else 0 for k, p in enumerate(pos)] or [0])
                      for u in range(len(self.members))]
        self._on: dict = {}  # device -> (unit_of, place) there (made once: no copy per query)

    def on(self, device):
        """(unit_of, place) on the device."""
        if device not in self._on:
            self._on[device] = (self.unit_of.to(device), [p.to(device) for p in self.place])
        return self._on[device]

    def __len__(self) -> int:
        return len(self.members)

    def bsdf(self, u: int, mat: Tensor) -> BSDF:
        """The BSDF evaluating unit u at points of material indices mat (N,)."""
        ks = self.members[u]
        if len(ks) == 1:
            return self.bsdfs[ks[0]]
        return self.bsdfs[ks[0]].merge([self.bsdfs[k] for k in ks], take(self.on(mat.device)[1][u], mat))


class BSDFTable:
    """The scene's materials by index; every query takes a ShadingPoint (its `mat` field)."""

    _fingerprint_skip = ("_units",)  # derived from bsdfs, keyed by ids (see mcrender.aot)

    def __init__(self, bsdfs: Sequence[BSDF]):
        self.bsdfs = list(bsdfs)
        self.has_delta = any(b.has_delta for b in self.bsdfs)
        self.has_smooth = any(b.has_smooth for b in self.bsdfs)
        self.delta_only = torch.tensor([b.has_delta and not b.has_smooth for b in self.bsdfs] or [False])
        self._units = None
        # anisotropic BSDFs orient their lobes along ∂p/∂u: only then do interactions carry it
        self.needs_tangents = any(b.needs_tangents for b in self.bsdfs)

    def _partitions(self):
        """(units, albedo units): materials of one kind differing only in their parameters
        evaluate as one (see _Units); albedo() merges only kinds whose albedo is a function of
        those parameters. Made again when a material is replaced in `bsdfs`."""
        # (checked at each query: a material replaced, or a setting changed in place)
        keys = (tuple(map(id, self.bsdfs)), tuple(unit_keys(self.bsdfs, lambda b: True)))
        if self._units is None or self._units[0] != keys:
            self._units = (keys, _Units(self.bsdfs, lambda b: True), _Units(self.bsdfs, lambda b: b.albedo_merges))
        return self._units[1:]

    @property
    def units(self) -> "_Units":
        return self._partitions()[0]

    @property
    def albedo_units(self) -> "_Units":
        return self._partitions()[1]

    @property
    def masked_evaluations(self) -> int:
        """How many evaluations a compiled (masked) query runs on every lane: one per unit
        (a single material, or materials of one kind merged with per-point parameters)."""
        return len(self.units)

    @property
    def fuses_well(self) -> bool:
        """Whether stages whose cost is mostly BSDF queries (light sample setup, direction
        sampling, the path's continuation) should run fused: with at most MASKED_CHEAP masked
        evaluations. Beyond that the grouped eager dispatch costs less (measured on the Veach
        scene before its rough metals were merged, 6 evaluations with 4 rough metals: its light
        setup fused took 642 ns per point, its visible-slope sampling 3.9 µs, against ~400 ns
        grouped and eager)."""
        return self.masked_evaluations <= MASKED_CHEAP

    @property
    def sampling_fuses_well(self) -> bool:
        """Whether stages that sample BSDFs (direction sampling, the path's continuation) should
        run fused: fuses_well, and no material whose sampling iterates (BSDF.sample_fuses), which
        a masked query would run on every lane (measured on the Veach scene, its 4 Beckmann
        metals merged: direction sampling fused 1415 ns per row, grouped eager ~360)."""
        return self.fuses_well and all(b.sample_fuses for b in self.bsdfs)

    def describe(self) -> str:
        """The evaluation units and how compiled stages dispatch them (`mcrender info`)."""
        units = ", ".join(self.bsdfs[ks[0]].name + (f" x{len(ks)} merged" if len(ks) > 1 else "")
                          for ks in self.units.members)
        if len(self.units) <= 1:
            how = "one evaluation, no dispatch"
        elif not self.fuses_well:
            how = f"compiled stages: grouped eager (more than {MASKED_CHEAP} units)"
        else:
            how = f"compiled stages: {len(self.units)} masked evaluations per lane"
            if not self.sampling_fuses_well:
                how += "; BSDF sampling grouped, one fused stage per unit (a material's sampling iterates)"
        return f"{len(self.units)} ({units}); {how}"

    @property
    def kinds(self) -> list:
        """Registry names of the BSDF kinds present (what the pipeline evaluates)."""
        return sorted({b.name for b in self.bsdfs})

    def _apply(self, sp: ShadingPoint, query, *args, units: _Units = None, masked_max: float = MASKED_MAX):
        """query(bsdf, sp_subset, *args_subset) -> tuple of tensors, over the units present;
        compiled, masked over up to masked_max units."""
        units = self.units if units is None else units
        if len(units) == 1:
            return query(units.bsdf(0, sp.mat), sp, *args)
        if torch.compiler.is_compiling() and len(units) <= masked_max:
            # compiled (mcrender.fused): grouping is data-dependent (a host sync, a graph break);
            # each unit runs on every lane inside the fused kernel instead, and each lane keeps
            # its own unit's values (the others' are discarded by where, NaNs included)
            unit = take(units.on(sp.mat.device)[0], sp.mat)
            out = None
            for u in range(len(units)):
                vals = query(units.bsdf(u, sp.mat), sp, *args)
                if out is None:
                    out = list(vals)
                    continue
                m = unit == u
                out = [torch.where(m.view((-1,) + (1,) * (v.dim() - 1)), v, o) for o, v in zip(out, vals)]
            return tuple(out)
        groups = sp.groups(units.on(sp.mat.device)[0], len(units))
        if groups[0][1] is None:
            return query(units.bsdf(groups[0][0], sp.mat), sp, *args)
        parts = []
        for u, idx in groups:
            s = sp.index(idx)
            parts.append((idx, query(units.bsdf(u, s.mat), s, *(take(a, idx) for a in args))))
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
        # (albedos are table lookups or closed forms: compiled, always masked, however many
        # albedo units the fused stage's evaluation units split into)
        return self._apply(sp, lambda b, s: (b.albedo(s),), units=self.albedo_units, masked_max=math.inf)[0]

    def sample(self, sp: ShadingPoint, u1: Tensor, u2: Tensor) -> BSDFSample:
        if sp.rows == 0:
            return BSDFSample.empty(sp.wo)
        if len(self.units) > 1 and not self.sampling_fuses_well and fused.running():
            # (compiled renders whose sampling is grouped, not masked in the stages that call it:
            # each unit's points sampled by a fused stage of that unit alone; the grouping itself
            # stays eager)
            groups = sp.groups(self.units.on(sp.mat.device)[0], len(self.units))
            if groups[0][1] is None:  # (one unit present: all points)
                return BSDFSample(*_sample_unit(self, groups[0][0], sp, u1, u2))
            base = self._base_unit(groups)
            if base is None:
                return BSDFSample(*_scatter([(idx, _sample_unit(self, u, sp.index(idx), take(u1, idx),
                                                                take(u2, idx))) for u, idx in groups], sp.rows))
            # the base unit samples every point (as a masked query would: the other materials'
            # lanes stay in bounds and are overwritten), so that its points, the most, are not
            # gathered and put back; the other units' points are, into its results
            out = list(_sample_unit(self, base, sp, u1, u2))
            if not _own_buffers(out, (sp, u1, u2)):
                out = [o.clone(memory_format=torch.contiguous_format) for o in out]
            for u, idx in groups:
                if u != base:
                    vals = _sample_unit(self, u, sp.index(idx), take(u1, idx), take(u2, idx))
                    for o, v in zip(out, vals):
                        put(o, idx, v.to(o.dtype))
            return BSDFSample(*out)

        def q(b, s, a, c):
            r = b.sample(s, a, c)
            return r.wi, r.weight, r.pdf, r.is_delta, r.eta
        return BSDFSample(*self._apply(sp, q, u1, u2))

    def _base_unit(self, groups):
        """The unit that samples every point of a grouped sampling query: the one with the most
        points among those whose sampling does not iterate, where it holds at least BASE_SHARE
        of the points; else None (every group gathered). Why: sampling such a unit where
        another material's point is costs less than gathering its own points and putting their
        samples back (Veach scene: diffuse ~10 ns a point, the row copies ~30 ns a point of the
        group), so it pays where its points are more than a quarter of all."""
        cheap = [(idx.numel(), u) for u, idx in groups
                 if all(self.units.bsdfs[k].sample_fuses for k in self.units.members[u])]
        if not cheap:
            return None
        n_base, base = max(cheap)
        return base if n_base >= BASE_SHARE * sum(idx.numel() for _, idx in groups) else None


@fused.fused
def _sample_unit(table: BSDFTable, u: int, sp: ShadingPoint, u1: Tensor, u2: Tensor):
    """Unit u of the table sampled at points sp (all of that unit), uniforms u1 (N,), u2 (N, 2):
    (wi, weight, pdf, is_delta, eta) (a fused stage)."""
    r = table.units.bsdf(u, sp.mat).sample(sp, u1, u2)
    return r.wi, r.weight, r.pdf, r.is_delta, r.eta

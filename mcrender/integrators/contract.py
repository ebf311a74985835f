"""What estimators and integrators may ask of a scene and of a sampler, written down.

Any object with these members can be rendered: `mcrender.scene.Scene` is one; a test double or
a research scene representation can be another. `Integrator.Li` returns its radiance together
with `LiStats` (never through state on the integrator), so one integrator object may serve
several renders, threads or ranks.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Protocol, Sequence, runtime_checkable

import torch
from torch import Tensor

from ..errors import NumericalError
from ..types import Interaction, Rays
from ..vecmath import count_rows, nonfinite_rows


@runtime_checkable
class SamplerLike(Protocol):
    """Uniform numbers in [0, 1): next_1d(n, purpose, at) -> (n,), next_2d(...) -> (n, 2).

    purpose and at (a `mcrender.samplers.Slot`: camera sample, copy, depth of each row) pick
    the sample dimension (see mcrender.samplers.base); both may be omitted (independent
    numbers)."""

    def next_1d(self, n: int, purpose: Optional[str] = None, at=None) -> Tensor: ...

    def next_2d(self, n: int, purpose: Optional[str] = None, at=None) -> Tensor: ...


@runtime_checkable
class SceneLike(Protocol):
    """The scene queries of the estimators and integrators.

    trace(rays) -> Interaction (differentiable, valid = hit); occluded(rays) -> (N,) bool;
    optionally intersect(rays, distances=True) -> Hits and interaction(rays, hits) ->
    Interaction, trace's two halves (the integrators then fuse the second into their stages;
    distances=False: the caller needs the primitive alone, Hits may carry t, u, v as None);
    material(si) -> (N,) material index; bsdf_table: BSDFTable (eval / pdf / eval_pdf / sample /
    albedo over ShadingPoints); lights: LightSet (sample_li, pdf_li, emitted, environment, empty).
    """

    bsdf_table: object
    lights: object

    def trace(self, rays: Rays) -> Interaction: ...

    def occluded(self, rays: Rays) -> Tensor: ...

    def material(self, si: Interaction) -> Tensor: ...


def cause_key(cause: str, depth: int) -> str:
    """How a discarded-value counter is named: '<cause>@<depth>' (depth of the vertex)."""
    return f"{cause}@{depth}"


def maybe_any(mask: Tensor) -> bool:
    """Whether mask may hold a True: read on the CPU (no device to wait for: a whole-batch
    scatter of zeros costs more than the test), always True on an accelerator (reading it
    would be a host-device sync inside the bounce loop). (On the CPU torch's count_nonzero of
    2^18 bools takes ~33 us, its any() ~110 us, vecmath.count_rows' native pass ~20 us.)"""
    return mask.device.type != "cpu" or bool(count_rows(mask))


@dataclass
class LiStats:
    """Statistics of one Li call.

    rays_per_depth: rays traced at each depth (camera rays at depth 0);
    discarded: '<cause>@<depth>' -> number of non-finite values found and dropped there
    (`finish()` turns the on-device counts into ints: one host sync per call);
    flagged: (N,) how many non-finite values each camera sample met (its radiance is NaN then,
    and the render loop drops it); strict: raise NumericalError at the first non-finite value;
    pixel / material_names: what strict messages name; unslotted: draws a stratified or Sobol
    sampler served from its independent stream (no purpose or slot given).
    """

    rays_per_depth: List[int] = field(default_factory=list)
    discarded: Dict[str, int] = field(default_factory=dict)
    strict: bool = False
    pixel: Optional[Tensor] = None
    material_names: Sequence[str] = ()
    flagged: Optional[Tensor] = None
    unslotted: int = 0  # sampler draws outside its pattern (set by the render loop)
    _pending: list = field(default_factory=list)

    def begin(self, n: int, device) -> "LiStats":
        if self.flagged is None or self.flagged.shape[0] != n:
            self.flagged = torch.zeros(n, dtype=torch.int32, device=device)
        return self

    def count(self, cause: str, depth: int, n) -> None:
        """Add n (an int or a 0-d tensor, counted without a sync) values dropped for `cause`."""
        self._pending.append((cause_key(cause, depth), n))

    def check(self, cause: str, depth: int, x: Tensor, owner: Tensor, mat: Optional[Tensor] = None,
              technique: str = "") -> Tensor:
        """Count the rows of x (M, ...) that are not finite, flag their camera samples `owner`
        (M,), and return the mask (M,). In strict mode the first one raises, naming the pixel,
        the depth, the technique and the material."""
        bad = nonfinite_rows(x)
        return self.record(cause, depth, bad, owner, mat, technique, x)

    def record(self, cause: str, depth: int, bad: Tensor, owner: Tensor, mat: Optional[Tensor] = None,
               technique: str = "", x: Optional[Tensor] = None) -> Tensor:
        """`check` with the mask of bad rows (M,) already computed (by a fused stage); x, the
        values, only names the first bad one in strict mode."""
        n = count_rows(bad)  # (an int where the native count runs, else a 0-d tensor: no sync)
        self.count(cause, depth, n)
        if self.flagged is not None and owner.numel() and (bad.device.type != "cpu" or bool(n)):
            self.flagged.index_add_(0, owner, bad.to(torch.int32))
        if self.strict and bool(bad.any()):
            i = int(bad.nonzero()[0, 0])
            s = int(owner[i])
            where = f"camera sample {s}"
            if self.pixel is not None:
                where = f"pixel {int(self.pixel[s])}"
            m = ""
            if mat is not None:
                k = int(mat[i])
                m = f", material '{self.material_names[k]}'" if k < len(self.material_names) else f", material {k}"
            t = f", technique {technique}" if technique else ""
            v = f" (value {x[i].tolist()})" if x is not None else ""
            raise NumericalError(f"non-finite {cause} at depth {depth}: {where}{t}{m}{v}")
        return bad

    def finish(self) -> "LiStats":
        for key, n in self._pending:
            n = int(n)
            if n:
                self.discarded[key] = self.discarded.get(key, 0) + n
        self._pending.clear()
        return self

"""Small frozen containers passed between pipeline stages (structure of arrays)."""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Optional

import torch
from torch import Tensor

from .vecmath import take  # noqa: F401  (re-exported)


@dataclass(frozen=True)
class Rays:
    """A batch of rays.

    o: (N, 3) origins, d: (N, 3) unit directions, tmin/tmax: (N,) valid interval.
    """

    o: Tensor
    d: Tensor
    tmin: Tensor
    tmax: Tensor

    @staticmethod
    def make(o: Tensor, d: Tensor, tmin=0.0, tmax=float("inf")) -> "Rays":
        n = o.shape[0]
        if not torch.is_tensor(tmin):
            tmin = torch.full((n,), float(tmin), dtype=o.dtype, device=o.device)
        if not torch.is_tensor(tmax):
            tmax = torch.full((n,), float(tmax), dtype=o.dtype, device=o.device)
        return Rays(o, d, tmin, tmax)

    def __len__(self) -> int:
        return self.o.shape[0]

    @property
    def rows(self):
        """The batch size: len(), but symbolic under torch.export (len() must return an int,
        which would fix the size; see mcrender.aot)."""
        return self.o.shape[0]

    def index(self, idx) -> "Rays":
        return Rays(take(self.o, idx), take(self.d, idx), take(self.tmin, idx), take(self.tmax, idx))

    def detach(self) -> "Rays":
        return Rays(self.o.detach(), self.d.detach(), self.tmin.detach(), self.tmax.detach())


@dataclass(frozen=True)
class Hits:
    """Closest-hit result (non-differentiable).

    t: (N,) distance (inf on a miss), prim: (N,) int64 triangle index (-1 on a miss),
    u, v: (N,) barycentrics of vertices 1 and 2 (p = (1-u-v) v0 + u v1 + v v2).
    t, u, v are None in the hits of a query for the primitive alone (`Scene.intersect` with
    distances=False: the interaction recomputes them from the triangle, differentiably).
    """

    t: Optional[Tensor]
    prim: Tensor
    u: Optional[Tensor]
    v: Optional[Tensor]

    @property
    def valid(self) -> Tensor:
        return self.prim >= 0

    def index(self, idx) -> "Hits":
        return Hits(*(None if x is None else take(x, idx) for x in (self.t, self.prim, self.u, self.v)))

    @staticmethod
    def cat(parts: "list[Hits]") -> "Hits":
        """Hits of consecutive ray batches, in order."""
        def cat(f):
            xs = [getattr(h, f) for h in parts]
            return None if any(x is None for x in xs) else torch.cat(xs)
        return Hits(*(cat(f) for f in ("t", "prim", "u", "v")))

    @staticmethod
    def empty(n: int, device, dtype=torch.float32) -> "Hits":
        inf = torch.full((n,), float("inf"), device=device, dtype=dtype)
        z = torch.zeros(n, device=device, dtype=dtype)
        return Hits(inf, torch.full((n,), -1, device=device, dtype=torch.long), z, z.clone())


@dataclass(frozen=True)
class Interaction:
    """A surface point, recomputed differentiably from vertex tensors.

    p: (N, 3) position, ng: (N, 3) unit geometric normal (winding order),
    ns: (N, 3) unit shading normal, uv: (N, 2) texture coordinates,
    t: (N,) ray distance, prim: (N,) triangle, shape: (N,) shape id, valid: (N,) bool,
    eps: (N,) the rounding-error bound of p along ng (how far spawned rays are offset).
    """

    p: Tensor
    ng: Tensor
    ns: Tensor
    uv: Tensor
    t: Tensor
    prim: Tensor
    shape: Tensor
    valid: Tensor
    eps: Tensor
    dpdu: Optional[Tensor] = None  # (N, 3) ∂p/∂u, where the scene's BSDFs need a tangent (anisotropy)

    def __len__(self) -> int:
        return self.p.shape[0]

    @property
    def rows(self):
        """The batch size: len(), but symbolic under torch.export (len() must return an int,
        which would fix the size; see mcrender.aot)."""
        return self.p.shape[0]

    def index(self, idx) -> "Interaction":
        return Interaction(*(None if getattr(self, f) is None else take(getattr(self, f), idx) for f in _FIELDS))

    def replace(self, **kw) -> "Interaction":
        return replace(self, **kw)

    @staticmethod
    def miss(n: int, device, dtype=torch.float32) -> "Interaction":
        """n misses (valid = False) with finite placeholder values."""
        z3 = torch.zeros(n, 3, device=device, dtype=dtype)
        z3[:, 2] = 1
        z = torch.zeros(n, device=device, dtype=dtype)
        return Interaction(z3.clone(), z3, z3.clone(), torch.zeros(n, 2, device=device, dtype=dtype), z,
                           torch.full((n,), -1, dtype=torch.long, device=device),
                           torch.full((n,), -1, dtype=torch.long, device=device),
                           torch.zeros(n, dtype=torch.bool, device=device), z.clone())


_FIELDS = ("p", "ng", "ns", "uv", "t", "prim", "shape", "valid", "eps", "dpdu")

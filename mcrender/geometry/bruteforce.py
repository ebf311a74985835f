"""Brute-force intersection: every ray against every triangle, in bounded-memory chunks."""
from __future__ import annotations

import torch
from torch import Tensor

from ..types import Hits, Rays
from .triangle import ray_shear, watertight


class BruteForce:
    """All-pairs watertight test; the right choice for a few dozen triangles."""

    name = "bruteforce"

    def __init__(self, v0: Tensor, v1: Tensor, v2: Tensor, max_pairs: int = 1 << 22):
        self.v0, self.v1, self.v2 = v0.detach(), v1.detach(), v2.detach()
        self.max_pairs = max_pairs

    def intersect(self, rays: Rays) -> Hits:
        N, F = len(rays), self.v0.shape[0]
        out = Hits.empty(N, rays.o.device, rays.o.dtype)
        chunk = max(1, self.max_pairs // max(F, 1))
        ts, ps, us, vs = [], [], [], []
        for s in range(0, N, chunk):
            r = rays.index(slice(s, s + chunk))
            o, d = r.o.detach(), r.d.detach()
            perm, Sx, Sy, Sz = ray_shear(d)
            hit, t, u, v = watertight(o[:, None], perm[:, None], Sx[:, None], Sy[:, None], Sz[:, None],
                                      self.v0[None], self.v1[None], self.v2[None],
                                      r.tmin[:, None].detach(), r.tmax[:, None].detach())
            tb, k = t.min(-1)
            found = torch.isfinite(tb)
            ts.append(tb)
            ps.append(torch.where(found, k, torch.full_like(k, -1)))
            us.append(u.gather(-1, k[:, None])[:, 0])
            vs.append(v.gather(-1, k[:, None])[:, 0])
        if not ts:
            return out
        return Hits(torch.cat(ts), torch.cat(ps), torch.cat(us), torch.cat(vs))

    def occluded(self, rays: Rays) -> Tensor:
        return self.intersect(rays).valid

"""Orthonormal shading frames (z = normal)."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..vecmath import dot, take


def coordinate_system(n: Tensor):
    """Two tangents s, t with (s, t, n) right-handed orthonormal; branchless (Duff et al. 2017).

    n: (N, 3) unit normals. Returns s, t: (N, 3).
    """
    sign = torch.where(n[:, 2] >= 0, 1.0, -1.0).to(n.dtype)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    s = torch.stack([1 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], -1)
    t = torch.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], -1)
    return s, t


@dataclass(frozen=True)
class Frame:
    """Local frame: s, t, n (N, 3) each."""

    s: Tensor
    t: Tensor
    n: Tensor

    @staticmethod
    def from_normal(n: Tensor) -> "Frame":
        s, t = coordinate_system(n)
        return Frame(s, t, n)

    @staticmethod
    def from_normal_tangent(n: Tensor, dpdu: Tensor) -> "Frame":
        """z = n, x = dpdu made orthogonal to n (Gram–Schmidt); any tangent where dpdu is
        (nearly) parallel to n or missing."""
        s = dpdu.to(n.dtype) - n * dot(n, dpdu.to(n.dtype), keepdim=True)
        ln = s.norm(dim=-1, keepdim=True)
        s0, _ = coordinate_system(n)
        ok = (ln > 1e-12 * dpdu.norm(dim=-1, keepdim=True).clamp_min(1e-30)) & torch.isfinite(ln)
        s = torch.where(ok, s / ln.clamp_min(1e-30), s0)
        return Frame(s, torch.cross(n, s, dim=-1), n)

    def index(self, idx) -> "Frame":
        return Frame(take(self.s, idx), take(self.t, idx), take(self.n, idx))

    def to_local(self, w: Tensor) -> Tensor:
        return torch.stack([dot(w, self.s), dot(w, self.t), dot(w, self.n)], -1)

    def to_world(self, w: Tensor) -> Tensor:
        return w[:, 0:1] * self.s + w[:, 1:2] * self.t + w[:, 2:3] * self.n

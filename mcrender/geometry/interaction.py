"""Differentiable surface interaction from (prim, u, v), and robust spawning of new rays."""
from __future__ import annotations

import torch
from torch import Tensor

from ..types import Hits, Interaction, Rays
from .mesh import TriangleSoup
from .triangle import moller_trumbore

# Offsets are relative to the magnitude of the coordinates involved: float32 carries ~7
# digits, so a few hundred ulps (1e-5 relative) clears the rounding error of p at any scale.
ORIGIN_EPS = 1e-5
SHADOW_EPS = 1e-4  # shadow rays stop this fraction short of their target


def _normalize(x: Tensor) -> Tensor:
    return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-30)


def surface_interaction(soup: TriangleSoup, rays: Rays, hits: Hits) -> Interaction:
    """Recompute the hit point differentiably (gradients flow to vertices and the ray).

    The hit triangle is fixed by `hits.prim` (a detached decision); (t, u, v) are re-evaluated
    with Möller–Trumbore so that p moves along the ray when vertices move.
    Misses get valid = False and finite placeholder values.
    """
    valid = hits.valid
    prim = hits.prim.clamp_min(0)
    v0, v1, v2 = soup.v0[prim], soup.v1[prim], soup.v2[prim]
    t, u, v = moller_trumbore(rays.o, rays.d, v0, v1, v2)
    t = torch.where(valid, t, torch.zeros_like(t))
    u = torch.where(valid, u, torch.zeros_like(u))
    v = torch.where(valid, v, torch.zeros_like(v))
    w = 1 - u - v
    p = w[:, None] * v0 + u[:, None] * v1 + v[:, None] * v2
    ng_raw = torch.cross(v1 - v0, v2 - v0, dim=-1)
    ng = _normalize(ng_raw)
    ns = ng
    if soup.normals is not None:
        n = soup.normals[prim]
        ni = w[:, None] * n[:, 0] + u[:, None] * n[:, 1] + v[:, None] * n[:, 2]
        ok = soup.has_normals[prim] & (ni.norm(dim=-1) > 1e-12)
        ns = torch.where(ok[:, None], _normalize(ni), ng)
    if soup.uvs is not None:
        tuv = soup.uvs[prim]
        uv = w[:, None] * tuv[:, 0] + u[:, None] * tuv[:, 1] + v[:, None] * tuv[:, 2]
    else:
        uv = torch.stack([u, v], -1)
    scale = torch.stack([x.detach().abs().amax(-1) for x in (p, v0, v1, v2)], -1).amax(-1)
    return Interaction(p=p, ng=ng, ns=ns, uv=uv, t=t, prim=hits.prim,
                       shape=torch.where(valid, soup.shape_id[prim], torch.full_like(prim, -1)),
                       valid=valid, eps=ORIGIN_EPS * (scale + 1e-30))


def offset_point(p: Tensor, ng: Tensor, eps: Tensor, w: Tensor) -> Tensor:
    """Move p off its surface along ng, to the side that direction w points to."""
    side = torch.where((ng * w).sum(-1, keepdim=True) >= 0, 1.0, -1.0)
    return p + (side * eps[:, None]) * ng.detach()


def spawn_ray(si: Interaction, d: Tensor) -> Rays:
    """Ray leaving si along unit direction d (N, 3) that cannot re-hit its own triangle."""
    return Rays.make(offset_point(si.p, si.ng, si.eps, d), d)


def spawn_ray_to(si: Interaction, y: Tensor, ny: Tensor | None = None) -> Rays:
    """Shadow ray from si towards point y (N, 3), stopping just short of y.

    ny: optional normal at y, used to offset y off its own surface as well.
    """
    d = y - si.p
    o = offset_point(si.p, si.ng, si.eps, d)
    if ny is not None:
        eps_y = ORIGIN_EPS * (y.detach().abs().amax(-1) + 1e-30)
        y = offset_point(y, ny, eps_y, -d)
    d = y - o
    dist = d.norm(dim=-1)
    d = d / dist.clamp_min(1e-30)[:, None]
    return Rays.make(o, d, tmax=dist * (1 - SHADOW_EPS))

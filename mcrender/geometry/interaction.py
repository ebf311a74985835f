"""Differentiable surface interaction from (prim, u, v), and robust spawning of new rays."""
from __future__ import annotations

import torch
from torch import Tensor

from ..types import Hits, Interaction, Rays, take
from ..vecmath import dot
from .mesh import TriangleSoup
from .triangle import moller_trumbore

# Ray origins are offset by a conservative bound of the rounding error of the reconstructed point
# (pbrt-v4's approach): p = b0 v0 + b1 v1 + b2 v2 in float32 is off by at most
# γ(7) (|b0 v0| + |b1 v1| + |b2 v2|) per component; the offset along the geometric normal is that
# bound projected on |n|, with a safety factor for the float32 barycentrics of Möller–Trumbore
# (pbrt's watertight test computes them more exactly). Offsets thus follow the float error of
# the point itself, not the magnitude of the largest coordinate: a scene far from the origin
# gets offsets of a few of its own ulps.
U32 = 2.0 ** -24
# Shadow rays stop short of their target by a bound of the intersector's error in t at the far
# end: a hit on a plane at distance t seen at incidence cos θ is computed with an error up to a
# few u t / |cos θ| (the denominator n·d carries an absolute error ~u), so a ray ending in front
# of a light seen at grazing incidence would otherwise report the light itself. SHADOW_K u t /
# |cos θ| is that bound with a safety factor; at normal incidence it is 1e-6 t, so occluders
# nearer to a light than that are the only ones a shadow ray can miss.
SHADOW_K = 16.0
GAMMA7 = 7 * U32 / (1 - 7 * U32)
SAFETY = 4.0


def error_bound(b0: Tensor, b1: Tensor, b2: Tensor, v0: Tensor, v1: Tensor, v2: Tensor, n: Tensor) -> Tensor:
    """Offset distance along the unit normal n (N, 3) that clears the float32 rounding error of
    the point b0 v0 + b1 v1 + b2 v2, (N,), detached."""
    with torch.no_grad():
        abs_sum = (b0[:, None] * v0).abs() + (b1[:, None] * v1).abs() + (b2[:, None] * v2).abs()
        return SAFETY * GAMMA7 * dot(n.abs(), abs_sum) + 1e-38


def _normalize(x: Tensor) -> Tensor:
    return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-30)


def triangle_dpdu(soup: TriangleSoup, prim: Tensor, v0: Tensor, v1: Tensor, v2: Tensor) -> Tensor:
    """∂p/∂u of the triangles' uv parameterisation (N, 3), detached: from the texture
    coordinates, or p1 - p0 where there are none or they are degenerate (uv = barycentrics, as
    Mitsuba)."""
    with torch.no_grad():
        fallback = v1 - v0
        if soup.uvs is None:
            return fallback
        t = soup.uvs[prim]
        d02, d12 = t[:, 0] - t[:, 2], t[:, 1] - t[:, 2]
        det = d02[:, 0] * d12[:, 1] - d02[:, 1] * d12[:, 0]
        dp02, dp12 = v0 - v2, v1 - v2
        dpdu = (d12[:, 1:2] * dp02 - d02[:, 1:2] * dp12) / torch.where(det == 0, torch.ones_like(det), det)[:, None]
        ok = (det.abs() > 1e-20) & torch.isfinite(dpdu).all(-1)
        return torch.where(ok[:, None], dpdu, fallback)


def surface_interaction(soup: TriangleSoup, rays: Rays, hits: Hits, tangents: bool = False) -> Interaction:
    """Recompute the hit point differentiably (gradients flow to vertices and the ray).

    The hit triangle is fixed by `hits.prim` (a detached decision); (t, u, v) are re-evaluated
    with Möller–Trumbore so that p moves along the ray when vertices move.
    Misses get valid = False and finite placeholder values. tangents: also ∂p/∂u (for
    anisotropic BSDFs: their shading frame follows the surface's u direction).
    """
    valid = hits.valid
    prim = hits.prim.clamp_min(0)
    v0, v1, v2 = take(soup.v0, prim), take(soup.v1, prim), take(soup.v2, prim)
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
        n = take(soup.normals, prim)
        ni = w[:, None] * n[:, 0] + u[:, None] * n[:, 1] + v[:, None] * n[:, 2]
        ok = take(soup.has_normals, prim) & (ni.norm(dim=-1) > 1e-12)
        ns = torch.where(ok[:, None], _normalize(ni), ng)
    if soup.uvs is not None:
        tuv = take(soup.uvs, prim)
        uv = w[:, None] * tuv[:, 0] + u[:, None] * tuv[:, 1] + v[:, None] * tuv[:, 2]
    else:
        uv = torch.stack([u, v], -1)
    return Interaction(p=p, ng=ng, ns=ns, uv=uv, t=t, prim=hits.prim,
                       shape=torch.where(valid, take(soup.shape_id, prim), torch.full_like(prim, -1)),
                       valid=valid, eps=error_bound(w, u, v, v0, v1, v2, ng),
                       dpdu=triangle_dpdu(soup, prim, v0.detach(), v1.detach(), v2.detach()) if tangents else None)


def offset_point(p: Tensor, ng: Tensor, eps: Tensor, w: Tensor) -> Tensor:
    """Move p off its surface along ng by eps (its error bound), to the side that direction w
    points to, then one float further away in each component (so rounding the sum cannot pull
    the point back into the bound)."""
    step = (torch.where(dot(ng, w, keepdim=True) >= 0, 1.0, -1.0) * eps[:, None]) * ng.detach()
    po = p + step
    with torch.no_grad():
        away = torch.nextafter(po, po + torch.sign(step) * float("inf")) - po
    return po + torch.where(step != 0, away, torch.zeros_like(away))


def spawn_ray(si: Interaction, d: Tensor) -> Rays:
    """Ray leaving si along unit direction d (N, 3) that cannot re-hit its own triangle."""
    return Rays.make(offset_point(si.p, si.ng, si.eps, d), d)


def spawn_ray_to(si: Interaction, y: Tensor, ny: Tensor | None = None, eps_y: Tensor | None = None) -> Rays:
    """Shadow ray from si towards point y (N, 3), ending at y moved off its own surface.

    ny, eps_y: the normal at y and y's error bound; y is offset by the bound towards si, and the
    ray ends there, less the intersector's error bound at the far end (SHADOW_K u t / |cos θ_y|,
    θ_y the incidence at y; SHADOW_K u t without a normal).
    """
    d = y - si.p
    o = offset_point(si.p, si.ng, si.eps, d)
    if ny is not None:
        if eps_y is None:
            eps_y = SAFETY * GAMMA7 * dot(ny.abs(), y.detach().abs()) + 1e-38
        y = offset_point(y, ny, eps_y, -d)
    d = y - o
    dist = d.norm(dim=-1)
    d = d / dist.clamp_min(1e-30)[:, None]
    with torch.no_grad():
        margin = SHADOW_K * U32 * dist.detach()
        if ny is not None:  # (a zero normal: a point target, no surface to clear)
            cos_y = dot(ny.detach(), d.detach()).abs()
            surface = ny.detach().abs().amax(-1) > 0
            margin = torch.where(surface, margin / cos_y.clamp_min(1e-30), margin)
    # an edge-on target (cos θ_y -> 0) contributes nothing: its empty interval is harmless
    return Rays.make(o, d, tmax=(dist - margin).clamp_min(0))

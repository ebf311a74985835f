"""Analytic spheres (Mitsuba's `sphere`): the shape, ray intersection and surface interaction.

Spheres are primitives beside the triangles: the scene numbers them after the F triangles of
its soup (prim = F + k), so hit records, emitter tables and shading treat both alike.

Intersection in float64 with the robust forms of pbrt-v4 (and Hearn & Baker): the squared
distance of the centre from the ray, |oc - (oc·d) d|², replaces b² - c (no cancellation for rays
far away), and the near root is taken as c / q (no cancellation for origins near the surface).
The hit point is re-projected onto the sphere, c + r (p - c) / |p - c|, as pbrt does; its error
bound (for offsetting new rays) is a few float32 ulps of |p| + r.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional

import torch
from torch import Tensor

from .. import fused
from ..errors import ParameterError
from ..vecmath import dot, take
from . import sphere_native

U32 = 2.0 ** -24
EPS_K = 64.0  # ulps of |p| + r: the float32 rounding of the re-projected point, with margin


@dataclass
class AnalyticSphere:
    """A sphere shape's geometry: centre (3,) (float64 until the scene places it), radius,
    flip (normals point inwards), frame (3, 3) rotation of its uv parameterisation."""

    center: Tensor
    radius: float
    flip: bool = False
    frame: Optional[Tensor] = None
    name: str = "sphere"
    num_faces: int = 0  # no triangles

    def transformed(self, m: Tensor) -> "AnalyticSphere":
        """to_world applied: a similarity only (rotation, uniform scale, translation)."""
        m = m.double()
        A = m[:3, :3]
        s = torch.linalg.svdvals(A)
        if float(s.max() - s.min()) > 1e-6 * float(s.max()):
            raise ParameterError(f"sphere '{self.name}': to_world scales unevenly (singular values "
                                 f"{[round(float(x), 6) for x in s]}); a sphere takes only uniform scaling")
        scale = float(s[0])
        c = m[:3, :3] @ self.center.double() + m[:3, 3]
        R = A / scale
        frame = R if self.frame is None else R @ self.frame.double()
        # the normal keeps pointing outwards under a mirroring transform (like Mitsuba's sphere)
        return replace(self, center=c, radius=self.radius * scale, frame=frame)

    def flipped(self) -> "AnalyticSphere":
        return replace(self, flip=not self.flip)

    def to(self, device=None, dtype=None) -> "AnalyticSphere":
        c = self.center.to(device=device, dtype=dtype or self.center.dtype)
        f = None if self.frame is None else self.frame.to(device=device)
        return replace(self, center=c, frame=f)

    @property
    def area(self) -> float:
        return 4 * math.pi * self.radius ** 2


class SphereSet:
    """The scene's analytic spheres: centres (S, 3) float32 (render frame), radii (S,), flip (S,),
    shape ids (S,), uv frames (S, 3, 3); prims numbered from `offset` (the triangle count)."""

    CHUNK = 64  # spheres tested at once (an (N, CHUNK) batch)
    DENSE = 0.25  # above this share of (ray, sphere) pairs that can meet, solve every pair
    FUSED = 16  # up to this many spheres, compiled renders solve every pair in one fused stage

    def __init__(self, spheres, shape_ids, offset: int, device):
        self.n = len(spheres)
        self.offset = offset
        self.center = torch.stack([s.center.float() for s in spheres]).to(device)
        self.radius = torch.tensor([s.radius for s in spheres], dtype=torch.float64, device=device)
        self.flip = torch.tensor([s.flip for s in spheres], dtype=torch.bool, device=device)
        self.shape = torch.as_tensor(shape_ids, dtype=torch.long, device=device)
        eye = torch.eye(3, dtype=torch.float64)
        self.frame = torch.stack([eye if s.frame is None else s.frame.double() for s in spheres]).float().to(device)

    # -- queries ---------------------------------------------------------------------------
    @staticmethod
    def _roots_of(oc: Tensor, dd: Tensor, r: Tensor):
        """Both roots of rays (origin - centre oc, unit direction dd, float64, (..., 3)) against
        spheres of radius r (...), with NaN where the ray misses."""
        b = -dot(oc, dd)                                  # distance along d to the closest point
        perp = (oc + b[..., None] * dd).norm(dim=-1)
        disc = (r - perp) * (r + perp)                    # r² - |perp|², without cancellation
        cc = dot(oc, oc) - r * r
        sq = disc.clamp_min(0).sqrt()
        q = b + torch.where(b >= 0, sq, -sq)
        t0 = cc / torch.where(q == 0, torch.full_like(q, 1e-300), q)
        t1 = q
        lo, hi = torch.minimum(t0, t1), torch.maximum(t0, t1)
        hit = disc >= 0
        return torch.where(hit, lo, torch.nan), torch.where(hit, hi, torch.nan)

    def _roots(self, o: Tensor, d: Tensor, k0: int, k1: int):
        """Both roots (N, s) of the rays against spheres k0..k1, float64 (NaN: no hit)."""
        c = self.center[k0:k1].double()
        return self._roots_of(o.double()[:, None, :] - c[None], d.double()[:, None, :], self.radius[k0:k1])

    @staticmethod
    def _first(lo: Tensor, hi: Tensor, tmin: Tensor, lim: Tensor) -> Tensor:
        """The nearer root inside (tmin, lim), inf where neither is."""
        t = torch.where(lo > tmin, lo, torch.where(hi > tmin, hi, torch.nan))
        return torch.nan_to_num(torch.where(t < lim, t, torch.nan), nan=math.inf)

    def intersect(self, rays, tmax: Tensor):
        """Closest sphere hit with t in (tmin, min(tmax, rays.tmax)): (t (N,) float32 (inf on a
        miss), k (N,) sphere index or -1).

        A float32 test first picks the (ray, sphere) pairs that can meet (`_near`); where they
        are few, the float64 roots are solved for those pairs alone and the nearest per ray is
        kept, else for every ray against every sphere."""
        if self._native(rays, tmax):  # (the CPU outside traced stages: one native loop)
            return sphere_native.query(self.center, self.radius, rays.o, rays.d, rays.tmin,
                                       torch.minimum(rays.tmax, tmax), any_hit=False)
        # (compiled, or inside a stage's trace: one kernel, no pre-test, no data-dependent gathers)
        if self.n <= self.FUSED and (fused.running() or torch.compiler.is_compiling()):
            t, k = _nearest(self, rays.o, rays.d, rays.tmin, torch.minimum(rays.tmax, tmax))
            return t.float(), k
        N = len(rays)
        best = torch.full((N,), math.inf, dtype=torch.float64, device=rays.o.device)
        kbest = torch.full((N,), -1, dtype=torch.long, device=rays.o.device)
        lim = torch.minimum(rays.tmax.double(), tmax.double())
        tmin = rays.tmin.double()
        for k0 in range(0, self.n, self.CHUNK):
            k1 = min(self.n, k0 + self.CHUNK)
            near = self._near(rays.o, rays.d, k0, k1)          # (N, s)
            pairs = near.nonzero()
            if pairs.shape[0] == 0:
                continue
            if pairs.shape[0] > self.DENSE * near.numel():  # (many pairs: all of them, without gathers)
                lo, hi = self._roots(rays.o, rays.d, k0, k1)
                tm, j = self._first(lo, hi, tmin[:, None], lim[:, None]).min(1)
                better = tm < best
                best, kbest = torch.where(better, tm, best), torch.where(better, j + k0, kbest)
                continue
            row, k = pairs[:, 0], pairs[:, 1] + k0
            oc = take(rays.o, row).double() - self.center.index_select(0, k).double()
            lo, hi = self._roots_of(oc, take(rays.d, row).double(), self.radius.index_select(0, k))
            t = self._first(lo, hi, take(tmin, row), take(lim, row))          # (M,) per pair
            # the nearest pair per ray (ties: the lowest sphere index), against the best so far
            tm = torch.full_like(best, math.inf).scatter_reduce(0, row, t, "amin")
            win = (t == take(tm, row)) & (t < math.inf)
            km = torch.full_like(kbest, self.n).scatter_reduce(0, row[win], k[win], "amin")
            better = tm < best
            best, kbest = torch.where(better, tm, best), torch.where(better, km, kbest)
        return best.float(), kbest

    def _near(self, o: Tensor, d: Tensor, k0: int, k1: int) -> Tensor:
        """(N, s) pairs of rays and spheres k0..k1 that can meet.

        A float32 bound for unit directions (as `_roots` assumes): the squared distance of the
        centre from the ray, |oc|² - (oc·d)², exceeds (r + 1e-4 (|oc| + r))² (a margin of ~1000
        ulps of oc's rounding) by more than 1e-6 |oc|² (several times the cancellation error of
        the difference and of |d|² ≠ 1 in float32) only on rays that miss; those skip the
        float64 roots. (The slack is ~1e-3 |oc| in distance: from far away more pairs are
        solved than need be, none that can hit is dropped.)"""
        with torch.no_grad():
            c = self.center[k0:k1]
            r = self.radius[k0:k1].float()
            oc = o.detach()[:, None, :] - c[None]                     # (N, s, 3)
            b = dot(oc, d.detach()[:, None, :])
            oo = dot(oc, oc)
            perp2 = oo - b * b
            reach = r + 1e-4 * (oo.sqrt() + r) + 1e-30
            return (perp2 <= reach * reach + 1e-6 * oo) | ~torch.isfinite(perp2)

    def _native(self, rays, tmax: Tensor) -> bool:
        """Whether the query runs in the native loop (float32 rays on the CPU, not traced)."""
        return (rays.o.dtype == rays.d.dtype == rays.tmin.dtype == rays.tmax.dtype == tmax.dtype == torch.float32
                and sphere_native.usable(rays.o))

    def merged_native(self, rays, t: Tensor, prim: Tensor, u: Tensor, v: Tensor):
        """The triangle hits (t, prim, u, v) with the nearer spheres in their place (sphere k as
        primitive k + offset, u = v = 0), in the native loop's one pass: (t, prim, u, v), or None
        where that loop does not serve these rays (then `intersect` and torch.where's do)."""
        if t is None or u is None or v is None or not (
                self._native(rays, t) and prim.dtype == torch.int64 and u.dtype == v.dtype == torch.float32):
            return None
        return sphere_native.merge(self.center, self.radius, self.offset, rays.o, rays.d, rays.tmin, rays.tmax,
                                   t, prim, u, v)

    def occluded_or(self, rays, occ: Tensor) -> Tensor:
        """occ | `occluded(rays)`; in the native loop, the rays occ marks are not tested again."""
        if self._native(rays, rays.tmax):
            return sphere_native.occluded_or(self.center, self.radius, rays.o, rays.d, rays.tmin, rays.tmax, occ)
        return occ | self.occluded(rays)

    def occluded(self, rays) -> Tensor:
        """Whether a sphere blocks each ray's interval (tmin, tmax), (N,) bool."""
        if self._native(rays, rays.tmax):
            return sphere_native.query(self.center, self.radius, rays.o, rays.d, rays.tmin, rays.tmax,
                                       any_hit=True)[1] >= 0
        t, k = self.intersect(rays, rays.tmax)
        return k >= 0

    def interaction(self, rays, t: Tensor, k: Tensor):
        """Fields of the Interaction at sphere hits (rows with k < 0 get placeholders)."""
        kk = k.clamp_min(0)
        c, r = self.center[kk], self.radius[kk].float()
        p_ray = rays.o + t.clamp_max(3e38)[:, None].detach() * rays.d
        v = p_ray - c
        n = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        p = c + r[:, None] * n                                   # re-projected onto the sphere
        ng = torch.where(self.flip[kk][:, None], -n, n)
        loc = (n[:, None, :] @ self.frame[kk]).squeeze(1)          # in the sphere's own frame
        phi = torch.remainder(torch.atan2(loc[:, 1], loc[:, 0]), 2 * math.pi)
        theta = torch.acos(loc[:, 2].clamp(-1, 1))
        uv = torch.stack([phi / (2 * math.pi), theta / math.pi], -1)
        eps = EPS_K * U32 * (p.detach().abs().amax(-1) + r)
        # ∂p/∂u: along φ, (-y, x, 0) in the sphere's frame (its direction is what frames use)
        loc_t = torch.stack([-loc[:, 1], loc[:, 0], torch.zeros_like(loc[:, 0])], -1)
        dpdu = (loc_t[:, None, :] @ self.frame[kk].transpose(1, 2)).squeeze(1).detach()
        return p, ng, uv, eps, self.shape[kk], dpdu


@fused.fused
def _nearest(spheres: SphereSet, o: Tensor, d: Tensor, tmin: Tensor, lim: Tensor):
    """The nearest sphere hit of each ray with t in (tmin, lim), every (ray, sphere) pair
    solved in float64 (a fused stage): (t (N,) float64, inf on a miss; k (N,) the sphere or
    -1; ties: the lowest index)."""
    lo, hi = spheres._roots(o, d, 0, spheres.n)
    t, k = spheres._first(lo, hi, tmin.double()[:, None], lim.double()[:, None]).min(1)
    return t, torch.where(t < math.inf, k, torch.full_like(k, -1))


def sample_sphere(x: Tensor, c: Tensor, r: Tensor, flip: Tensor, radiance: Tensor, pmf: Tensor, u: Tensor,
                  mode: str) -> dict:
    """A point on spheres (centre c (N, 3), radius r (N,)) seen from x (N, 3).

    mode 'solid_angle' or 'native': uniform in the cone the sphere subtends from x when x is
    outside (pbrt's and Mitsuba's technique: every sample lands on the visible cap), uniform by
    area from inside; 'area': uniform by area. Le is one-sided (the normal's side; flip: inwards).
    Returns the fields of a LightSample (without is_delta), float32 like x."""
    dt = x.dtype
    xd, cd, rd = x.detach().double(), c.detach().double(), r.double()
    # the azimuth's cosine and sine in x's precision, made a unit pair in float64: the cone's
    # direction and the area sample's normal stay unit to float64 (the point on the sphere to
    # ~1e-16), and a fused stage keeps vector code (float64 sin and cos are scalar calls per
    # lane there, a fifth of the Veach scene's light stage); the azimuth itself is exact to the
    # float32 rounding of 2π u, ~4e-7 rad
    phi = (2 * math.pi * u[:, 1]).to(dt)
    cos_p, sin_p = torch.cos(phi).double(), torch.sin(phi).double()
    unit = (cos_p * cos_p + sin_p * sin_p).rsqrt()
    cos_p, sin_p = cos_p * unit, sin_p * unit
    u = u.double()
    wc = cd - xd
    dc = wc.norm(dim=-1)
    wc = wc / dc.clamp_min(1e-300)[:, None]
    outside = dc > rd * (1 + 1e-7)
    cone = outside & (mode in ("solid_angle", "native"))
    # cone: 1 - cos θmax = (r/d)² / (1 + cos θmax), exact for tiny spheres far away
    s2 = (rd / dc.clamp_min(1e-300)) ** 2
    cos_max = (1 - s2).clamp_min(0).sqrt()
    one_minus = s2 / (1 + cos_max)
    x1 = u[:, 0] * one_minus                                   # 1 - cos θ, uniform in [0, 1 - cos θmax]
    cos_t = 1 - x1
    sin_t = (x1 * (2 - x1)).clamp_min(0).sqrt()
    from ..sampling.frame import Frame
    fr = Frame.from_normal(wc)
    d_cone = fr.to_world(torch.stack([sin_t * cos_p, sin_t * sin_p, cos_t], -1))
    # the near intersection with the sphere: t = (d² - r²) / (d cos θ + sqrt(r² - d² sin² θ))
    disc = (rd * rd - dc * dc * sin_t * sin_t).clamp_min(0)
    t_near = (dc - rd) * (dc + rd) / (dc * cos_t + disc.sqrt()).clamp_min(1e-300)
    y_cone = xd + t_near[:, None] * d_cone
    # area: uniform on the sphere
    z = 1 - 2 * u[:, 0]
    rr = (1 - z * z).clamp_min(0).sqrt()
    nrm = torch.stack([rr * cos_p, rr * sin_p, z], -1)
    y_area = cd + rd[:, None] * nrm
    y = torch.where(cone[:, None], y_cone, y_area)
    n_out = (y - cd) / rd[:, None]
    n = torch.where(flip[:, None], -n_out, n_out)
    dvec = y - xd
    dist = dvec.norm(dim=-1).clamp_min(1e-300)
    wi = dvec / dist[:, None]
    cos_y = -dot(n, wi)
    pdf_cone = pmf.double() / (2 * math.pi * one_minus.clamp_min(1e-300))
    pdf_area = pmf.double() / (4 * math.pi * rd * rd) * dist * dist / cos_y.abs().clamp_min(1e-300)
    pdf = torch.where(cone, pdf_cone, pdf_area)
    # NaN passes these tests on purpose (as for triangles): it reaches the contribution and is counted
    ok = ~(cos_y <= 0) & ~(pdf <= 0)
    weight = torch.where(ok[:, None], radiance.double() / pdf.clamp_min(1e-300)[:, None], 0.0)
    eps = EPS_K * U32 * (y.abs().amax(-1) + rd)
    return dict(wi=wi.to(dt), weight=weight.to(dt), pdf=torch.where(ok, pdf, 0.0).to(dt), dist=dist.to(dt),
                p=y.to(dt), n=n.to(dt), eps=eps.to(dt))


def pdf_sphere(x: Tensor, y: Tensor, n: Tensor, c: Tensor, r: Tensor, pmf: Tensor, mode: str) -> Tensor:
    """Solid-angle density with which `sample_sphere` from x produces the point y (normal n)."""
    xd, cd, rd = x.double(), c.double(), r.double()
    dc = (cd - xd).norm(dim=-1)
    s2 = (rd / dc.clamp_min(1e-300)) ** 2
    one_minus = s2 / (1 + (1 - s2).clamp_min(0).sqrt())
    dvec = y.double() - xd
    d2 = dot(dvec, dvec)
    cos_y = -dot(n.double(), dvec) / d2.sqrt().clamp_min(1e-300)
    cone = (dc > rd * (1 + 1e-7)) & (mode in ("solid_angle", "native"))
    p = torch.where(cone, pmf.double() / (2 * math.pi * one_minus.clamp_min(1e-300)),
                    pmf.double() / (4 * math.pi * rd * rd) * d2 / cos_y.abs().clamp_min(1e-300))
    return torch.where(cos_y > 0, p, 0.0).to(x.dtype)

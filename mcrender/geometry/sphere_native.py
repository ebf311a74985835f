"""Rays against the scene's analytic spheres in one native loop (see mcrender.native): the CPU
path of `SphereSet.intersect` and `SphereSet.occluded` outside traced stages.

Why: the torch path tests every (ray, sphere) pair in float32, gathers the pairs that can meet
and solves their roots in float64 (a dozen passes through memory per query); the fused stage
solves every pair in float64 (29 ns a ray for the three spheres of the Veach scene, measured
here). The loop solves each pair in registers with the same robust formulas, in the same
float64 operations (`SphereSet._roots_of`, `_first`), and the occlusion query stops at the
first sphere that blocks. Rays are split over torch's OpenMP threads; each ray's spheres are
visited in index order, so ties keep the lowest index and the result does not depend on the
thread count. Where Embree's native loop traces the scene's triangles, the same solve (`CORE`,
`SPHERE_RANGES`) runs inside its pass instead (mcrender.scene.scene.SPHERES_IN_PASS).

    MCRENDER_SPHERES_NATIVE=0    the torch path everywhere
"""
from __future__ import annotations

import ctypes
from typing import Optional

import torch
from torch import Tensor

from ..native import load_loop

# the per-ray float64 solve, shared with the Embree loop (mcrender.geometry.embree_native), which
# runs it on each of its tasks' rays after their triangle query (`SPHERE_RANGES`): both libraries
# are built with the same flags for the baseline target (no FMA to contract into), so the two give
# the same bits
CORE = r"""
#include <math.h>
#include <stdint.h>

/* The first root of ray (o, d) against sphere (c, r) in (tmin, lim), or INFINITY: the roots of
   SphereSet._roots_of (perpendicular distance instead of b^2 - c, the near root as c / q), then
   SphereSet._first, operation for operation in float64. */
static double first_root(const double o[3], const double d[3], const double* c, double r, double tmin,
                         double lim) {
  const double oc0 = o[0] - c[0], oc1 = o[1] - c[1], oc2 = o[2] - c[2];
  const double b = -((oc0 * d[0] + oc1 * d[1]) + oc2 * d[2]);
  const double p0 = oc0 + b * d[0], p1 = oc1 + b * d[1], p2 = oc2 + b * d[2];
  const double perp2 = (p0 * p0 + p1 * p1) + p2 * p2;
  if (perp2 > r * r * 1.000001) return INFINITY;  /* surely a miss: perp > r by far more than rounding */
  const double perp = sqrt(perp2);
  const double disc = (r - perp) * (r + perp);
  if (!(disc >= 0)) return INFINITY;          /* a miss (NaN rays too) */
  const double cc = ((oc0 * oc0 + oc1 * oc1) + oc2 * oc2) - r * r;
  const double sq = sqrt(disc);
  const double q = b + (b >= 0 ? sq : -sq);
  const double t0 = cc / (q == 0 ? 1e-300 : q), t1 = q;
  if (t0 != t0 || t1 != t1) return INFINITY;  /* (torch.minimum propagates NaN: no root) */
  const double lo = t0 < t1 ? t0 : t1, hi = t0 < t1 ? t1 : t0;
  const double t = lo > tmin ? lo : (hi > tmin ? hi : NAN);
  return t < lim ? t : INFINITY;
}

/* Ray i of (o, d) against the S spheres in index order, interval (t_lo, t_hi): the nearest root
   (INFINITY: none) and its sphere in *k (-1: none); with any_hit, the first sphere found. */
static double nearest(const float* o, const float* d, int64_t i, double t_lo, double t_hi, int64_t S,
                      const float* c, const double* r, int any_hit, int64_t* k_out) {
  const double oi[3] = {o[3 * i], o[3 * i + 1], o[3 * i + 2]};
  const double di[3] = {d[3 * i], d[3 * i + 1], d[3 * i + 2]};
  double best = INFINITY;
  int64_t kbest = -1;
  for (int64_t k = 0; k < S; ++k) {
    const double ck[3] = {c[3 * k], c[3 * k + 1], c[3 * k + 2]};
    const double t = first_root(oi, di, ck, r[k], t_lo, t_hi);
    if (t < best) {
      best = t; kbest = k;
      if (any_hit) break;
    }
  }
  *k_out = kbest;
  return best;
}
"""

_LOOPS = r"""

/* For n rays (o, d (n, 3) float32, tmin, lim (n,) float32) and S spheres (c (S, 3) float32, r (S,)
   float64): the nearest root t_out (n,) float32 (INFINITY: none) and its sphere k_out (n,), -1 for
   none; with any_hit, k_out is 0 for a blocked ray (the first sphere found) and t_out is unset. */
void mc_spheres(int64_t n, const float* o, const float* d, const float* tmin, const float* lim, int64_t S,
                const float* c, const double* r, float* t_out, int64_t* k_out, int any_hit, int nthreads) {
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t i = 0; i < n; ++i) {
    const double best = nearest(o, d, i, tmin[i], lim[i], S, c, r, any_hit, &k_out[i]);
    if (!any_hit) t_out[i] = (float)best;
  }
}

/* The closest query merged with the triangle hits (ht, hprim, hu, hv) (n,): each ray's interval
   ends at min(its tmax, ht) (NaN in either: NaN, as torch.minimum); where a sphere is nearer,
   its root (as float32), sphere index + offset and u = v = 0, else the triangle hit's own
   fields: the values of `SceneGeometry._nearer_spheres`' torch.where's, in one pass (the
   triangle hits copied, then SPHERE_RANGES' merge in place, blocks of 4096 rays a task). */
void mc_spheres_merge(int64_t n, const float* o, const float* d, const float* tmin, const float* tmax,
                      int64_t S, const float* c, const double* r, const float* ht, const int64_t* hprim,
                      const float* hu, const float* hv, int64_t offset, float* t_out, int64_t* prim_out,
                      float* u_out, float* v_out, int nthreads) {
  const struct Spheres sp = {S, c, r, offset};
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t b = 0; b < n; b += 4096) {
    const int64_t e = b + 4096 < n ? b + 4096 : n;
    for (int64_t i = b; i < e; ++i) { t_out[i] = ht[i]; prim_out[i] = hprim[i]; u_out[i] = hu[i]; v_out[i] = hv[i]; }
    spheres_merge_range(&sp, o, d, tmin, tmax, b, e, t_out, prim_out, u_out, v_out);
  }
}

/* occ_out = occ_in | (a sphere blocks the ray's interval (tmin, tmax)): the spheres are not
   asked where the triangles block already (occ_in copied, then SPHERE_RANGES' occlusion). */
void mc_spheres_occluded(int64_t n, const float* o, const float* d, const float* tmin, const float* tmax,
                         int64_t S, const float* c, const double* r, const uint8_t* occ_in, uint8_t* occ_out,
                         int nthreads) {
  const struct Spheres sp = {S, c, r, 0};
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int64_t b = 0; b < n; b += 4096) {
    const int64_t e = b + 4096 < n ? b + 4096 : n;
    for (int64_t i = b; i < e; ++i) occ_out[i] = occ_in[i] != 0;
    spheres_occluded_range(&sp, o, d, tmin, tmax, b, e, occ_out);
  }
}
"""

# The merge and the occlusion for a range of rays, on the calling thread: what `_LOOPS` run on each
# of their blocks, and the Embree loop after each of its tasks' triangle queries, on rays still in
# the core's cache (one copy of the code: the two give the same bits).
SPHERE_RANGES = r"""
/* The scene's analytic spheres as the Embree loop takes them (NULL or S = 0: none) */
struct Spheres { int64_t S; const float* c; const double* r; int64_t offset; };

/* The spheres merged into the triangle hits (t, prim, u, v) of rays [b, e), in place */
static void spheres_merge_range(const struct Spheres* sp, const float* o, const float* d, const float* tmin,
                                const float* tmax, int64_t b, int64_t e, float* t, int64_t* prim, float* u,
                                float* v) {
  for (int64_t i = b; i < e; ++i) {
    const float a = tmax[i], h = t[i];
    const float lim = (a != a || h != h) ? NAN : (a < h ? a : h);
    int64_t kbest;
    const double best = nearest(o, d, i, tmin[i], lim, sp->S, sp->c, sp->r, 0, &kbest);
    if (kbest >= 0) { t[i] = (float)best; prim[i] = kbest + sp->offset; u[i] = 0.0f; v[i] = 0.0f; }
  }
}

/* occ |= a sphere blocks the ray, for rays [b, e), in place (rays occ marks are not asked) */
static void spheres_occluded_range(const struct Spheres* sp, const float* o, const float* d, const float* tmin,
                                   const float* tmax, int64_t b, int64_t e, uint8_t* occ) {
  for (int64_t i = b; i < e; ++i) {
    if (occ[i]) continue;
    int64_t k;
    nearest(o, d, i, tmin[i], tmax[i], sp->S, sp->c, sp->r, 1, &k);
    occ[i] = k >= 0;
  }
}
"""


_SOURCE = CORE + SPHERE_RANGES + _LOOPS


class Spheres(ctypes.Structure):
    """SPHERE_RANGES' view of the spheres: S, centres (S, 3) float32, radii (S,) float64 and the
    primitive index of sphere 0 (the arrays are the caller's to keep alive)."""
    _fields_ = [("S", ctypes.c_int64), ("c", ctypes.c_void_p), ("r", ctypes.c_void_p), ("offset", ctypes.c_int64)]


_state: dict = {}
VP, I64 = ctypes.c_void_p, ctypes.c_int64


def _declare(lib) -> None:
    lib.mc_spheres.argtypes = [I64, VP, VP, VP, VP, I64, VP, VP, VP, VP, ctypes.c_int, ctypes.c_int]
    lib.mc_spheres.restype = None
    lib.mc_spheres_merge.argtypes = [I64, VP, VP, VP, VP, I64, VP, VP, VP, VP, VP, VP, I64, VP, VP, VP, VP, ctypes.c_int]
    lib.mc_spheres_merge.restype = None
    lib.mc_spheres_occluded.argtypes = [I64, VP, VP, VP, VP, I64, VP, VP, VP, VP, ctypes.c_int]
    lib.mc_spheres_occluded.restype = None


def load():
    """The loop's library, or None where it is off or does not build (`reason()` says why)."""
    return load_loop(_state, _SOURCE, "spheres", "MCRENDER_SPHERES_NATIVE", _declare)


def reason() -> Optional[str]:
    """Why the loop is not used (None when it is)."""
    load()
    return _state["reason"]


def usable(o: Tensor) -> bool:
    """Whether rays with origins o go through the loop: on the CPU, not inside a traced stage
    (the results carry no gradient either way: `SphereSet.interaction` recomputes the point)."""
    if torch.compiler.is_compiling() or torch.compiler.is_exporting():
        return False
    return o.device.type == "cpu" and load() is not None


def _f32(x: Tensor) -> Tensor:
    return x.detach().to(torch.float32).contiguous()


def query(center: Tensor, radius: Tensor, o: Tensor, d: Tensor, tmin: Tensor, lim: Tensor, any_hit: bool):
    """The nearest sphere root of each ray in (tmin, lim): (t (N,) float32, inf on a miss; k (N,)
    int64, -1 on a miss); any_hit: (None, k) with k >= 0 where a sphere blocks the interval.
    center (S, 3) float32, radius (S,) float64; o, d (N, 3); tmin, lim (N,) (see `usable`)."""
    n, S = o.shape[0], center.shape[0]
    o, d, tmin, lim = _f32(o), _f32(d), _f32(tmin), _f32(lim)
    c, r = _f32(center), radius.detach().to(torch.float64).contiguous()
    k = torch.empty(n, dtype=torch.int64)
    t = None if any_hit else torch.empty(n, dtype=torch.float32)
    _state["lib"].mc_spheres(n, o.data_ptr(), d.data_ptr(), tmin.data_ptr(), lim.data_ptr(), S, c.data_ptr(),
                             r.data_ptr(), None if t is None else t.data_ptr(), k.data_ptr(), int(any_hit),
                             max(1, torch.get_num_threads()))
    return t, k


def merge(center: Tensor, radius: Tensor, offset: int, o: Tensor, d: Tensor, tmin: Tensor, tmax: Tensor,
          ht: Tensor, hprim: Tensor, hu: Tensor, hv: Tensor):
    """The triangle hits (ht, hprim, hu, hv) (N,) with the spheres that are nearer put in their
    place (sphere k as primitive k + offset, u = v = 0): new (t, prim, u, v), in one pass (see
    `usable`; ht, hu, hv float32, hprim int64)."""
    n, S = o.shape[0], center.shape[0]
    o, d, tmin, tmax, ht, hu, hv, c = map(_f32, (o, d, tmin, tmax, ht, hu, hv, center))
    hprim, r = hprim.detach().to(torch.int64).contiguous(), radius.detach().to(torch.float64).contiguous()
    t, prim = torch.empty(n, dtype=torch.float32), torch.empty(n, dtype=torch.int64)
    u, v = torch.empty(n, dtype=torch.float32), torch.empty(n, dtype=torch.float32)
    _state["lib"].mc_spheres_merge(n, o.data_ptr(), d.data_ptr(), tmin.data_ptr(), tmax.data_ptr(), S, c.data_ptr(),
                                   r.data_ptr(), ht.data_ptr(), hprim.data_ptr(), hu.data_ptr(), hv.data_ptr(),
                                   int(offset), t.data_ptr(), prim.data_ptr(), u.data_ptr(), v.data_ptr(),
                                   max(1, torch.get_num_threads()))
    return t, prim, u, v


def occluded_or(center: Tensor, radius: Tensor, o: Tensor, d: Tensor, tmin: Tensor, tmax: Tensor,
                occ: Tensor) -> Tensor:
    """occ | (a sphere blocks each ray's interval (tmin, tmax)), (N,) bool, in one pass; rays
    that occ marks blocked are not tested against the spheres (see `usable`)."""
    n, S = o.shape[0], center.shape[0]
    o, d, tmin, tmax = _f32(o), _f32(d), _f32(tmin), _f32(tmax)
    c, r = _f32(center), radius.detach().to(torch.float64).contiguous()
    occ_in = occ.detach().to(torch.bool).contiguous()
    out = torch.empty(n, dtype=torch.bool)
    _state["lib"].mc_spheres_occluded(n, o.data_ptr(), d.data_ptr(), tmin.data_ptr(), tmax.data_ptr(), S,
                                      c.data_ptr(), r.data_ptr(), occ_in.data_ptr(), out.data_ptr(),
                                      max(1, torch.get_num_threads()))
    return out

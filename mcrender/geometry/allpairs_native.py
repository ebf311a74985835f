"""All pairs for small meshes: every ray against every triangle, 16 rays a SIMD sweep, in C.

A BVH pays for itself by skipping triangles; a mesh of a few dozen triangles has little to skip,
and every Embree query still pays its ray set-up, its node visits and a branch per node. Here
each triangle is tested against 16 rays at once (one AVX-512 vector; two of AVX2), with the
Möller-Trumbore test and no branch: the closest hit of each lane is kept by selects. Its cost is
linear in the triangle count, so a scene uses it only up to `ALL_PAIRS_PER_LANE` triangles per
vector lane (`limit`): measured on the Cornell box's recorded bounce rays (36 triangles,
one thread, 2-core AMD EPYC with AVX-512, g++ 12 -O2), 10.5 ns per ray against 81 ns for
Embree's single-ray query, 20 ns with the AVX2 code and 49 ns with SSE2; at 72 triangles 19 ns
(AVX-512) and 39 ns (AVX2) against 80 ns; at 144 triangles 77 ns against 100 ns (before the
rays near an edge went to Embree, below).

The kernel is C source that `embree_native` compiles into its query loop (`mc_trace` calls it
where the scene pointer is a `Tris` and no Embree function is given), so the threading and the
one pass over closest and shadow rays are shared. It is built with `target_clones`
(AVX-512, AVX2, baseline) where the compiler and the platform have them (x86-64 ELF), so one
library runs on any CPU of the kind and picks its vector width when it is loaded; `mc_lanes()`
says which. Elsewhere it is built plainly (the compiler's own vectors).

Hits: t in [max(tmin, 0), tmax] (Embree's interval), u and v the barycentrics of the second and
third vertices (Embree's), the nearest found kept; an empty interval (tmax < tmin for closest
rays, tmax <= tmin for shadow rays, or NaN) is a miss without a query, as in Embree's loop.

Edges: Möller-Trumbore in float32 is not watertight: a ray within rounding of a shared edge may
miss both triangles (of rays aimed at points of an icosphere's shared edges, in float64 then
rounded, 13-16% did; of rays aimed at its vertices, 20%). So a ray that comes within AP_NEAR
(1e-4 in barycentric units) of a triangle it does not hit, nearer than its nearest hit so far,
is answered by Embree's robust (watertight) query of the same triangles instead: 0-1 of 1920
edge rays and 0 of 642 vertex rays then miss, as with Embree alone. The extra test costs: the
Cornell box's bounce rays took 27 ns with it against 16 without (Embree's query: 91), one
slow phase of the machine. The watertight test of Woop, Benthin and Wald inside the loop was
also tried: without pbrt's bound on t's rounding error, rays leaving a 100-unit plane hit it
again; with it, the loop was slower than Embree's query.

The sweep's loop: the inside test is the least of u, v and 1 - u - v against 0 (three compares
instead of six, and the margin's test the same value against -AP_NEAR), and the nearest hit so
far enters the test of the next triangle through one compare and one select only. Bounce rays
of the Cornell box, kernel alone, one thread: 25.4-25.8 against 32.6-33.1 ns for closest hits
(with t, u, v), 15.7-16.3 against 22.0-22.7 ns for shadow rays (alternated, three rounds).

    MCRENDER_ALL_PAIRS=0    never use it (Embree's BVH for every mesh)
"""
from __future__ import annotations

import ctypes

import torch

ALL_PAIRS_PER_LANE = 6  # a mesh of at most 6 triangles per vector lane uses all pairs: 96 with
                        # AVX-512, 48 with AVX2, 24 with SSE2 (from the timings above: at those
                        # counts all pairs is ~2x faster than Embree's query)


class Tris(ctypes.Structure):
    """The kernel's view of a mesh: F triangles as 9 float32 arrays of F (p0 xyz, e1 xyz,
    e2 xyz with e1 = p1 - p0, e2 = p2 - p0)."""
    _fields_ = [("F", ctypes.c_int64), ("soa", ctypes.c_void_p), ("fi", ctypes.c_void_p), ("fo", ctypes.c_void_p),
                ("scene", ctypes.c_void_p)]


def layout(tri: torch.Tensor) -> torch.Tensor:
    """The kernel's arrays of triangles tri (F, 3, 3): (9, F) float32, contiguous.

    >>> layout(torch.eye(3)[None]).shape
    torch.Size([9, 1])
    """
    tri = tri.detach().to("cpu", torch.float32)
    p0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    return torch.cat([p0.T, e1.T, e2.T]).contiguous()


def limit(lanes: int) -> int:
    """The most triangles a mesh may have to use all pairs, for the kernel's vector lanes."""
    return ALL_PAIRS_PER_LANE * lanes


SOURCE = r"""
/* ---- all pairs (mcrender.geometry.allpairs_native) ---- */
#if defined(__x86_64__) && defined(__ELF__) && !defined(MC_NO_CLONES) && \
    ((defined(__clang__) && __clang_major__ >= 19) || (!defined(__clang__) && defined(__GNUC__) && __GNUC__ >= 12))
#define MC_CLONES 1
#define MC_TARGETS __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define MC_CLONES 0
#define MC_TARGETS
#endif
/* fi, fo, scene: Embree's rtcIntersect1 / rtcOccluded1 and its scene of the same triangles, which
   answer the rays that pass within AP_NEAR of an edge (see all_pairs) */
struct Tris { int64_t F; const float* soa; void* fi; void* fo; void* scene; };
#define AP_NEAR 1e-4f  /* barycentric margin of the rays that Embree's robust test answers */
#define AP 16  /* rays per sweep */

/* rays [b, e): closest hits (closest = 1: prim, and t, u, v unless NULL) or occlusion (occ).
   Each triangle is tested against the 16 rays of a sweep in one vector loop. The loop has no
   branch: the tests combine with & (not &&), the nearest triangle's index is updated
   arithmetically, and fminf is not used (each of these kept GCC 12's loop scalar: 10-15x
   slower). */
MC_TARGETS
static int64_t all_pairs(const struct Tris* T, const float* o, const float* d, const float* tmin,
                         const float* tmax, int64_t b, int64_t e, int closest,
                         int64_t* prim, float* t, float* u, float* v, uint8_t* occ) {
  const int F = (int)T->F;
  const float* s = T->soa;
  int64_t queries = 0;
  for (int64_t b0 = b; b0 < e; b0 += AP) {
    const int w = e - b0 < AP ? (int)(e - b0) : AP;
    float ox[AP], oy[AP], oz[AP], dx[AP], dy[AP], dz[AP], tn[AP], tb[AP];
    int best[AP], near[AP];
    int live = 0;
    for (int k = 0; k < AP; ++k) {
      const int64_t i = b0 + (k < w ? k : 0);  /* (lanes past the end repeat ray b0, never hit) */
      const int on = k < w && (closest ? tmax[i] >= tmin[i] : tmax[i] > tmin[i]);
      live += on;
      ox[k] = o[3 * i]; oy[k] = o[3 * i + 1]; oz[k] = o[3 * i + 2];
      dx[k] = d[3 * i]; dy[k] = d[3 * i + 1]; dz[k] = d[3 * i + 2];
      tn[k] = tmin[i] > 0.f ? tmin[i] : 0.f;
      tb[k] = on ? tmax[i] : -INFINITY;  /* (the nearest hit so far bounds the interval) */
      best[k] = -1;
      near[k] = 0;
    }
    queries += live;
    for (int j = 0; live && j < F; ++j) {
      const float px = s[j], py = s[F + j], pz = s[2 * F + j];
      const float ax = s[3 * F + j], ay = s[4 * F + j], az = s[5 * F + j];
      const float bx = s[6 * F + j], by = s[7 * F + j], bz = s[8 * F + j];
#pragma omp simd
      for (int k = 0; k < AP; ++k) {
        /* Moller-Trumbore: h = d x e2, det = e1 . h, q = (o - p0) x e1 */
        const float hx = dy[k] * bz - dz[k] * by, hy = dz[k] * bx - dx[k] * bz, hz = dx[k] * by - dy[k] * bx;
        const float det = ax * hx + ay * hy + az * hz;
        const float inv = 1.f / det;
        const float sx = ox[k] - px, sy = oy[k] - py, sz = oz[k] - pz;
        const float uu = (sx * hx + sy * hy + sz * hz) * inv;
        const float qx = sy * az - sz * ay, qy = sz * ax - sx * az, qz = sx * ay - sy * ax;
        const float vv = (dx[k] * qx + dy[k] * qy + dz[k] * qz) * inv;
        const float tt = (bx * qx + by * qy + bz * qz) * inv;
        /* (within AP_NEAR of the triangle, nearer than the nearest so far, not a hit: where
           Moller-Trumbore's float rounding may open a crack between two triangles) */
        /* the least of the three barycentrics, u, v and 1 - u - v: the triangle's inside where it
           is >= 0 (NaN where u or v is: 1 - u - v is NaN then, and the last select keeps it) */
        const float m0 = uu < vv ? uu : vv, w0 = 1.f - (uu + vv), m = m0 < w0 ? m0 : w0;
        const int front = (det != 0.f) & (tt >= tn[k]);
        const int in = front & (m >= 0.f);
        const int close = front & (m >= -AP_NEAR) & !in;
        /* (the nearest so far enters one compare and one select, the only chain from triangle to
           triangle; GCC had tested it first, then the others masked by it, one after another) */
        const float tc = in ? tt : INFINITY;
        const int nearer = tc <= tb[k];
        best[k] = best[k] ^ ((best[k] ^ j) & -(in & nearer));  /* (= j where hit) */
        near[k] |= close & (tt <= tb[k]);
        tb[k] = nearer ? tc : tb[k];
      }
    }
    for (int k = 0; k < w; ++k) {
      const int64_t i = b0 + k;
      if (near[k] && T->fi) {  /* (a ray near an edge: Embree's robust, watertight answer) */
        if (closest) {
          struct RayHit rh;
          set_ray(&rh.ray, o + 3 * i, d + 3 * i, tmin[i], tmax[i]);
          rh.hit.geom = INVALID; rh.hit.prim = INVALID; rh.hit.inst[0] = INVALID;
          ((isect_fn)T->fi)(T->scene, &rh, 0);
          const int h = rh.hit.geom != INVALID;
          prim[i] = h ? (int64_t)rh.hit.prim : -1;
          if (t) { t[i] = h ? rh.ray.tfar : 1.f / 0.f; u[i] = h ? rh.hit.u : 0.f; v[i] = h ? rh.hit.v : 0.f; }
        } else {
          struct Ray r;
          set_ray(&r, o + 3 * i, d + 3 * i, tmin[i], tmax[i]);
          ((occ_fn)T->fo)(T->scene, &r, 0);
          occ[i] = r.tfar == -1.f / 0.f;
        }
        continue;
      }
      if (!closest) { occ[i] = best[k] >= 0; continue; }
      prim[i] = best[k];
      if (!t) continue;
      if (best[k] < 0) { t[i] = 1.f / 0.f; u[i] = v[i] = 0.f; continue; }
      /* the barycentrics of the hit, by the same test on its triangle (same operations, same bits) */
      const int j = best[k];
      const float px = s[j], py = s[F + j], pz = s[2 * F + j];
      const float ax = s[3 * F + j], ay = s[4 * F + j], az = s[5 * F + j];
      const float bx = s[6 * F + j], by = s[7 * F + j], bz = s[8 * F + j];
      const float hx = dy[k] * bz - dz[k] * by, hy = dz[k] * bx - dx[k] * bz, hz = dx[k] * by - dy[k] * bx;
      const float inv = 1.f / (ax * hx + ay * hy + az * hz);
      const float sx = ox[k] - px, sy = oy[k] - py, sz = oz[k] - pz;
      const float qx = sy * az - sz * ay, qy = sz * ax - sx * az, qz = sx * ay - sy * ax;
      t[i] = tb[k];
      u[i] = (sx * hx + sy * hy + sz * hz) * inv;
      v[i] = (dx[k] * qx + dy[k] * qy + dz[k] * qz) * inv;
    }
  }
  return queries;
}

/* the vector lanes of the all-pairs code this CPU runs (the clone its loader picked; a CPU that
   lacks one of the level's lesser features runs a narrower clone than this says: only the
   size limit is affected) */
int mc_lanes(void) {
#if MC_CLONES
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
      __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512dq")) return 16;
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return 8;
#endif
  return 4;
}
"""

"""All pairs for small meshes: every ray against every triangle, 16 rays a SIMD sweep, in C.

A BVH pays for itself by skipping triangles; a mesh of a few dozen triangles has little to skip,
and every Embree query still pays its ray set-up, its node visits and a branch per node. Here
each triangle is tested against 16 rays at once (one AVX-512 vector; two of AVX2), with the
watertight test of Woop, Benthin and Wald (as Embree's robust mode and mcrender's torch
backends: a ray through a shared edge finds one of its triangles) and no branch: the closest
hit of each lane is kept by selects. Its cost is linear in the triangle count, so a scene uses
it only up to `ALL_PAIRS_PER_LANE` triangles per vector lane (`limit`). Measured on the Cornell
box's recorded rays (36 triangles, one thread, 2-core AMD EPYC with AVX-512, g++ 12 -O2, in one
slow phase of the machine; the triangle only): 38 ns per bounce ray against 84 ns for Embree's
single-ray query, 33 against 46 ns per camera ray; with t, u and v, 55 against 86 ns. (Möller-Trumbore, tried first, took 10.5 ns per bounce ray in a faster phase, a third of
this, but missed both triangles for 13-16% of rays aimed at shared edges and 20% at vertices:
not used.)

The kernel is C source that `embree_native` compiles into its query loop (`mc_trace` calls it
where the scene pointer is a `Tris` and no Embree function is given), so the threading and the
one pass over closest and shadow rays are shared. It is built with `target_clones`
(AVX-512, AVX2, baseline) where the compiler and the platform have them (x86-64 ELF), so one
library runs on any CPU of the kind and picks its vector width when it is loaded; `mc_lanes()`
says which. Elsewhere it is built plainly (the compiler's own vectors).

Hits: t in [max(tmin, 0), tmax] (Embree's interval), u and v the barycentrics of the second and
third vertices (Embree's), the nearest found kept; an empty interval (tmax < tmin for closest
rays, tmax <= tmin for shadow rays, or NaN) is a miss without a query, as in Embree's loop.
A ray through a shared edge may find either triangle (Embree's robust test may find the
other): the tests compare the two on random rays, and count the misses of rays aimed at edges
and vertices (0-1 of 1920 edge rays, as Embree's; 5 of 642 vertex rays, Embree 0).

    MCRENDER_ALL_PAIRS=0    never use it (Embree's BVH for every mesh)
"""
from __future__ import annotations

import ctypes

import torch

ALL_PAIRS_PER_LANE = 4  # a mesh of at most 4 triangles per vector lane uses all pairs: 64 with
                        # AVX-512, 32 with AVX2, 16 with SSE2 (from the timings above)


class Tris(ctypes.Structure):
    """The kernel's view of a mesh: F triangles as 9 float32 arrays of F (p0 xyz, p1 xyz,
    p2 xyz)."""
    _fields_ = [("F", ctypes.c_int64), ("soa", ctypes.c_void_p)]


def layout(tri: torch.Tensor) -> torch.Tensor:
    """The kernel's arrays of triangles tri (F, 3, 3): (9, F) float32, contiguous.

    >>> layout(torch.eye(3)[None]).shape
    torch.Size([9, 1])
    """
    tri = tri.detach().to("cpu", torch.float32)
    return torch.cat([tri[:, 0].T, tri[:, 1].T, tri[:, 2].T]).contiguous()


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
/* (no fused multiply-adds in the edge functions: a shared edge's function must be the exact
   negative of its neighbour's, a b - c d = -(c d - a b), which a contraction breaks) */
#if defined(__clang__)
#define MC_NOCONTRACT
#define MC_NOCONTRACT_BODY _Pragma("clang fp contract(off)")
#elif defined(__GNUC__)
#define MC_NOCONTRACT __attribute__((optimize("fp-contract=off")))
#define MC_NOCONTRACT_BODY
#else
#define MC_NOCONTRACT
#define MC_NOCONTRACT_BODY
#endif
struct Tris { int64_t F; const float* soa; };
#define AP 16  /* rays per sweep */

/* the axis permutation of the watertight test for direction d: class 3 kz + (swapped), kx, ky */
static inline int ap_class(const float* d, int* kx, int* ky, int* kz) {
  const float ax = fabsf(d[0]), ay = fabsf(d[1]), az = fabsf(d[2]);
  const int z = ax > ay ? (ax > az ? 0 : 2) : (ay > az ? 1 : 2);
  int x = (z + 1) % 3, y = (x + 1) % 3;
  const int sw = d[z] < 0.f;  /* (swapped: keep the winding) */
  if (sw) { const int c = x; x = y; y = c; }
  *kx = x; *ky = y; *kz = z;
  return 2 * z + sw;
}

/* rays [b, e): closest hits (closest = 1: prim, and t, u, v unless NULL) or occlusion (occ).
   The watertight test of Woop, Benthin and Wald (2013), as mcrender.geometry.triangle's: each
   ray's axes permuted so that its direction's largest component is z, the triangle sheared
   into the ray's frame, the three 2D edge functions U, V, W, a hit where they share a sign;
   an edge function that rounds to exactly 0 is recomputed in double (a ray through a shared
   edge or vertex finds one of its triangles). The rays are taken in sweeps of 16 of one
   permutation (sorted by it first, `order`), so a triangle's coordinates are permuted once per
   sweep; each triangle is tested against a sweep's rays in a vector loop without a branch: the
   tests combine with & (not &&), the nearest triangle's index is updated arithmetically, and
   fminf is not used (each of these kept GCC 12's loop scalar: 10-15x slower). */
MC_TARGETS MC_NOCONTRACT
static int64_t all_pairs(const struct Tris* T, const float* o, const float* d, const float* tmin,
                         const float* tmax, int64_t b, int64_t e, int closest,
                         int64_t* prim, float* t, float* u, float* v, uint8_t* occ) {
  MC_NOCONTRACT_BODY
  const int F = (int)T->F;
  const float* s = T->soa;
  const int uv = closest && t != 0;  /* (the barycentrics asked for) */
  int64_t queries = 0;
  /* the live rays of [b, e) in order of their permutation class (a counting sort) */
  const int64_t n = e - b;
  if (n <= 0) return 0;
  int64_t* order = (int64_t*)malloc(sizeof(int64_t) * (size_t)n);
  unsigned char* cls = (unsigned char*)malloc((size_t)n);
  if (!order || !cls) { free(order); free(cls); return -1; }
  int64_t start[7] = {0, 0, 0, 0, 0, 0, 0};
  for (int64_t i = b; i < e; ++i) {
    const int on = closest ? tmax[i] >= tmin[i] : tmax[i] > tmin[i];
    int x, y, z;
    const int c = on ? ap_class(d + 3 * i, &x, &y, &z) : 6;  /* (class 6: not queried) */
    cls[i - b] = (unsigned char)c;
    if (c < 6) start[c + 1]++;
    else if (closest) { prim[i] = -1; if (t) { t[i] = 1.f / 0.f; u[i] = v[i] = 0.f; } }
    else occ[i] = 0;
  }
  for (int c = 0; c < 6; ++c) start[c + 1] += start[c];
  {
    int64_t pos[6];
    for (int c = 0; c < 6; ++c) pos[c] = start[c];
    for (int64_t i = b; i < e; ++i) if (cls[i - b] < 6) order[pos[cls[i - b]]++] = i;
  }
  free(cls);
  queries = start[6];
  for (int c = 0; c < 6; ++c) {
    int X, Y, Z;
    { const float dd[3] = {c / 2 == 0 ? 1.f : 0.f, c / 2 == 1 ? 1.f : 0.f, c / 2 == 2 ? 1.f : 0.f};
      float ds[3] = {dd[0], dd[1], dd[2]};
      if (c & 1) ds[c / 2] = -1.f;
      ap_class(ds, &X, &Y, &Z); }
    for (int64_t q0 = start[c]; q0 < start[c + 1]; q0 += AP) {
      const int w = start[c + 1] - q0 < AP ? (int)(start[c + 1] - q0) : AP;
      float ox[AP], oy[AP], oz[AP], sx[AP], sy[AP], sz[AP], tn[AP], tb[AP], Vb[AP], Wb[AP], Db[AP];
      int best[AP];
      for (int k = 0; k < AP; ++k) {
        const int64_t i = order[q0 + (k < w ? k : 0)];  /* (lanes past the end repeat a ray, never hit) */
        const float* oi = o + 3 * i, * di = d + 3 * i;
        ox[k] = oi[X]; oy[k] = oi[Y]; oz[k] = oi[Z];  /* (in the permuted frame) */
        sz[k] = 1.f / di[Z]; sx[k] = di[X] * sz[k]; sy[k] = di[Y] * sz[k];
        tn[k] = tmin[i] > 0.f ? tmin[i] : 0.f;
        tb[k] = k < w ? tmax[i] : -1.f / 0.f;  /* (the nearest hit so far bounds the interval) */
        Vb[k] = Wb[k] = 0.f; Db[k] = 1.f;
        best[k] = -1;
      }
      for (int j = 0; j < F; ++j) {
        /* the triangle in the sweep's permuted frame */
        const float p0x = s[X * F + j], p0y = s[Y * F + j], p0z = s[Z * F + j];
        const float p1x = s[(3 + X) * F + j], p1y = s[(3 + Y) * F + j], p1z = s[(3 + Z) * F + j];
        const float p2x = s[(6 + X) * F + j], p2y = s[(6 + Y) * F + j], p2z = s[(6 + Z) * F + j];
        int any_zero = 0;
        /* (two copies of the loop: without distances, the barycentrics' selects are left out) */
#define AP_SWEEP(UV)                                                                              \
        _Pragma("omp simd reduction(|:any_zero)")                                                \
        for (int k = 0; k < AP; ++k) {                                                            \
          const float az = p0z - oz[k], bz = p1z - oz[k], cz = p2z - oz[k];                        \
          const float Ax = (p0x - ox[k]) - sx[k] * az, Ay = (p0y - oy[k]) - sy[k] * az;            \
          const float Bx = (p1x - ox[k]) - sx[k] * bz, By = (p1y - oy[k]) - sy[k] * bz;            \
          const float Cx = (p2x - ox[k]) - sx[k] * cz, Cy = (p2y - oy[k]) - sy[k] * cz;            \
          const float U = Cx * By - Cy * Bx, V = Ax * Cy - Ay * Cx, W = Bx * Ay - By * Ax;         \
          const int pos = (U > 0.f) | (V > 0.f) | (W > 0.f), neg = (U < 0.f) | (V < 0.f) | (W < 0.f); \
          /* an edge function of exactly 0 where the others do not already decide a miss (and   \
             not all three: a triangle seen edge-on): decided again in double, below */           \
          const int redo = ((U == 0.f) | (V == 0.f) | (W == 0.f)) & !(pos & neg) & (pos | neg);  \
          const float det = U + V + W;                                                            \
          const float Tt = sz[k] * (U * az + V * bz + W * cz);                                    \
          const float sg = det < 0.f ? -1.f : 1.f, ad = det * sg, tt = (Tt * sg) / ad;            \
          const int hit = !(pos & neg) & !redo & (det != 0.f) & (tt >= tn[k]) & (tt <= tb[k]);    \
          tb[k] = hit ? tt : tb[k];                                                               \
          if (UV) { Vb[k] = hit ? V : Vb[k]; Wb[k] = hit ? W : Wb[k]; Db[k] = hit ? det : Db[k]; } \
          best[k] = best[k] ^ ((best[k] ^ j) & -hit);  /* (= j where hit) */                     \
          any_zero |= redo;                                                                       \
        }
        if (uv) { AP_SWEEP(1) } else { AP_SWEEP(0) }
#undef AP_SWEEP
        if (any_zero) {  /* (rare: a ray through an edge or a vertex, in float) */
          for (int k = 0; k < AP; ++k) {
            /* (the same float operations as the loop, uncontracted: the same values) */
            const float az = p0z - oz[k], bz = p1z - oz[k], cz = p2z - oz[k];
            const float Ax = (p0x - ox[k]) - sx[k] * az, Ay = (p0y - oy[k]) - sy[k] * az;
            const float Bx = (p1x - ox[k]) - sx[k] * bz, By = (p1y - oy[k]) - sy[k] * bz;
            const float Cx = (p2x - ox[k]) - sx[k] * cz, Cy = (p2y - oy[k]) - sy[k] * cz;
            const float U0 = Cx * By - Cy * Bx, V0 = Ax * Cy - Ay * Cx, W0 = Bx * Ay - By * Ax;
            const int pos0 = U0 > 0.f || V0 > 0.f || W0 > 0.f, neg0 = U0 < 0.f || V0 < 0.f || W0 < 0.f;
            if (!((U0 == 0.f || V0 == 0.f || W0 == 0.f) && !(pos0 && neg0) && (pos0 || neg0))) continue;
            const double P[3][3] = {{(double)p0x - ox[k], (double)p0y - oy[k], (double)p0z - oz[k]},
                                    {(double)p1x - ox[k], (double)p1y - oy[k], (double)p1z - oz[k]},
                                    {(double)p2x - ox[k], (double)p2y - oy[k], (double)p2z - oz[k]}};
            double X2[3], Y2[3];
            for (int q = 0; q < 3; ++q) {
              X2[q] = P[q][0] - (double)sx[k] * P[q][2];
              Y2[q] = P[q][1] - (double)sy[k] * P[q][2];
            }
            const float U = (float)(X2[2] * Y2[1] - Y2[2] * X2[1]);
            const float V = (float)(X2[0] * Y2[2] - Y2[0] * X2[2]);
            const float W = (float)(X2[1] * Y2[0] - Y2[1] * X2[0]);
            const int pos = (U > 0.f) | (V > 0.f) | (W > 0.f), neg = (U < 0.f) | (V < 0.f) | (W < 0.f);
            const float det = U + V + W;
            const float Tt = sz[k] * (U * az + V * bz + W * cz);
            const float sg = det < 0.f ? -1.f : 1.f, ad = det * sg, tt = (Tt * sg) / ad;
            if (!(pos & neg) && det != 0.f && tt >= tn[k] && tt <= tb[k]) {
              tb[k] = tt; Vb[k] = V; Wb[k] = W; Db[k] = det; best[k] = j;
            }
          }
        }
      }
      for (int k = 0; k < w; ++k) {
        const int64_t i = order[q0 + k];
        if (!closest) { occ[i] = best[k] >= 0; continue; }
        prim[i] = best[k];
        if (!t) continue;
        const int h = best[k] >= 0;
        t[i] = h ? tb[k] : 1.f / 0.f;
        u[i] = h ? Vb[k] / Db[k] : 0.f;  /* (the weights of the second and third vertices) */
        v[i] = h ? Wb[k] / Db[k] : 0.f;
      }
    }
  }
  free(order);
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

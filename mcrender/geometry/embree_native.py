"""Embree ray queries without per-batch numpy glue: a 60-line C loop over Embree 4's single-ray
queries, built once per machine with the system C compiler, called through ctypes on torch's
own buffers, closest-hit and occlusion rays in one threaded pass.

Why: through `embreex`, every query converted its rays to numpy arrays, shifted the origins
(embreex has no per-ray tnear), compacted live shadow rays, and waited on a thread pool while
the calling thread idled; per bounce the closest-hit and the shadow query were two such waits.
Here the loop reads the (N, 3) float32 tensors in place, passes tmin as Embree's tnear, skips
empty intervals itself, and one call traces a bounce's continuation and shadow rays together,
on torch's own OpenMP threads (`mc_trace_par`; where the compiler has no OpenMP, the calling
thread and mcrender's thread pool share the work). Rays go to Embree 8 at a time
(rtcIntersect8 / rtcOccluded8, consecutive rays, the lanes of empty intervals masked off):
Embree's packet traversal shares each node's visit among the lanes. A mesh of a few dozen
triangles skips Embree altogether: the same loop tests every ray against every triangle, 16 rays
a SIMD sweep (`allpairs_native`: up to 6 triangles per vector lane, 2-3x faster than Embree's
query there; the rays it nearly hits near an edge are given to Embree's robust query). A scene's
analytic spheres can ride along (`trace(spheres=...)`): each task's rays meet them right after
their triangles, in sphere_native's float64 solve, while the rays are still in the core's cache.

The library is embreex's own Embree 4 (its wheel bundles it); the scene is built through ctypes
with the same settings embreex uses (robust traversal, default build quality), so hits agree
with the embreex path (the tests compare them). The structures below follow Embree 4's public
`rtcore_ray.h` (RTCRay / RTCHit / RTCRayHit); the hit is padded past the instance ids so a
library built with more instance levels still writes inside it.

    MCRENDER_EMBREE_NATIVE=0    use the embreex path (the native one is used when it builds)
    MCRENDER_EMBREE_PACKETS=0   the native loop traces single rays (rtcIntersect1 / rtcOccluded1)
    MCRENDER_ALL_PAIRS=0        small meshes are queried through Embree too

Returns None from `load()` (with `reason()` saying why) where there is no C compiler, no Embree 4
library next to embreex, or the switch is off; EmbreeBackend then keeps the embreex path.
"""
from __future__ import annotations

import concurrent.futures
import ctypes
import glob
from pathlib import Path
from typing import Optional

import torch

from ..native import UNAVAILABLE, build, failure, switched_off
from . import allpairs_native, sphere_native

_SOURCE = r"""
#include <stdint.h>
#include <math.h>

struct __attribute__((aligned(16))) Ray {
  float ox, oy, oz, tnear, dx, dy, dz, time, tfar; unsigned mask, id, flags; };
struct __attribute__((aligned(16))) Hit {
  float ngx, ngy, ngz, u, v; unsigned prim, geom; unsigned inst[32]; };
struct RayHit { struct Ray ray; struct Hit hit; };
typedef void (*isect_fn)(void*, struct RayHit*, void*);
typedef void (*occ_fn)(void*, struct Ray*, void*);
#define INVALID 0xFFFFFFFFu
/* Packets of 8 (RTCRay8 / RTCHit8 / RTCRayHit8: the same fields, each an array over the lanes;
   the hit padded past the instance ids and instance primitive ids of any level count) */
#define K 8
struct __attribute__((aligned(32))) Ray8 {
  float ox[K], oy[K], oz[K], tnear[K], dx[K], dy[K], dz[K], time[K], tfar[K]; unsigned mask[K], id[K], flags[K]; };
struct __attribute__((aligned(32))) Hit8 {
  float ngx[K], ngy[K], ngz[K], u[K], v[K]; unsigned prim[K], geom[K]; unsigned inst[64][K]; };
struct RayHit8 { struct Ray8 ray; struct Hit8 hit; };
typedef void (*isect8_fn)(const int*, void*, struct RayHit8*, void*);
typedef void (*occ8_fn)(const int*, void*, struct Ray8*, void*);

static inline void set_ray(struct Ray* r, const float* o, const float* d, float tmin, float tmax) {
  r->ox = o[0]; r->oy = o[1]; r->oz = o[2]; r->tnear = tmin > 0.f ? tmin : 0.f;  /* (Embree: tnear >= 0) */
  r->dx = d[0]; r->dy = d[1]; r->dz = d[2]; r->time = 0.f; r->tfar = tmax;
  r->mask = INVALID; r->id = 0; r->flags = 0;
}

/* closest hits of rays [cb, ce) and occlusion of rays [ob, oe): one share of one pass.
   t, u, v may be NULL (the caller recomputes them from the primitive). An empty interval
   (tmax < tmin, or NaN) is a miss / not occluded without a query. Returns the queries made.
   fi8 / fo8 (rtcIntersect8 / rtcOccluded8, or NULL): consecutive rays traced 8 at a time, the
   lanes of empty intervals masked off (a packet of none is not traced). */
static int64_t trace8(isect8_fn fi8, occ8_fn fo8, void* scene,
              const float* co, const float* cd, const float* ctmin, const float* ctmax,
              int64_t cb, int64_t ce, int64_t* prim, float* t, float* u, float* v,
              const float* oo, const float* od, const float* otmin, const float* otmax,
              int64_t ob, int64_t oe, uint8_t* occ) {
  struct RayHit8 rh;
  struct Ray8 r;
  int __attribute__((aligned(32))) valid[K];
  int64_t queries = 0;
  for (int64_t b = cb; b < ce; b += K) {
    const int w = ce - b < K ? (int)(ce - b) : K;
    int any = 0;
    for (int k = 0; k < K; ++k) {
      const int64_t i = b + (k < w ? k : 0);  /* (lanes past the end repeat ray b, masked off) */
      const int on = k < w && ctmax[i] >= ctmin[i];
      valid[k] = on ? -1 : 0;
      any |= on;
      rh.ray.ox[k] = co[3 * i]; rh.ray.oy[k] = co[3 * i + 1]; rh.ray.oz[k] = co[3 * i + 2];
      rh.ray.tnear[k] = ctmin[i] > 0.f ? ctmin[i] : 0.f;
      rh.ray.dx[k] = cd[3 * i]; rh.ray.dy[k] = cd[3 * i + 1]; rh.ray.dz[k] = cd[3 * i + 2];
      rh.ray.time[k] = 0.f; rh.ray.tfar[k] = ctmax[i]; rh.ray.mask[k] = INVALID; rh.ray.id[k] = 0;
      rh.ray.flags[k] = 0; rh.hit.geom[k] = INVALID; rh.hit.prim[k] = INVALID; rh.hit.inst[0][k] = INVALID;
    }
    if (any) fi8(valid, scene, &rh, 0);
    for (int k = 0; k < w; ++k) {
      const int64_t i = b + k;
      const int hit = valid[k] && rh.hit.geom[k] != INVALID;
      queries += valid[k] != 0;
      prim[i] = hit ? (int64_t)rh.hit.prim[k] : -1;
      if (t) { t[i] = hit ? rh.ray.tfar[k] : 1.f / 0.f; u[i] = hit ? rh.hit.u[k] : 0.f; v[i] = hit ? rh.hit.v[k] : 0.f; }
    }
  }
  for (int64_t b = ob; b < oe; b += K) {
    const int w = oe - b < K ? (int)(oe - b) : K;
    int any = 0;
    for (int k = 0; k < K; ++k) {
      const int64_t i = b + (k < w ? k : 0);
      const int on = k < w && otmax[i] > otmin[i];
      valid[k] = on ? -1 : 0;
      any |= on;
      r.ox[k] = oo[3 * i]; r.oy[k] = oo[3 * i + 1]; r.oz[k] = oo[3 * i + 2];
      r.tnear[k] = otmin[i] > 0.f ? otmin[i] : 0.f;
      r.dx[k] = od[3 * i]; r.dy[k] = od[3 * i + 1]; r.dz[k] = od[3 * i + 2];
      r.time[k] = 0.f; r.tfar[k] = otmax[i]; r.mask[k] = INVALID; r.id[k] = 0; r.flags[k] = 0;
    }
    if (any) fo8(valid, scene, &r, 0);
    for (int k = 0; k < w; ++k) {
      queries += valid[k] != 0;
      occ[b + k] = valid[k] && r.tfar[k] == -1.f / 0.f;
    }
  }
  return queries;
}

""" + allpairs_native.SOURCE + sphere_native.CORE + sphere_native.SPHERE_RANGES + r"""
/* One share of a pass (triangles): Embree's queries, or all pairs where no Embree function is
   given and `scene` is a Tris (mcrender.geometry.allpairs_native). */
static int64_t trace_tris(void* fi, void* fo, void* fi8, void* fo8, void* scene,
              const float* co, const float* cd, const float* ctmin, const float* ctmax,
              int64_t cb, int64_t ce, int64_t* prim, float* t, float* u, float* v,
              const float* oo, const float* od, const float* otmin, const float* otmax,
              int64_t ob, int64_t oe, uint8_t* occ) {
  if (!fi)
    return all_pairs((const struct Tris*)scene, co, cd, ctmin, ctmax, cb, ce, 1, prim, t, u, v, 0) +
           all_pairs((const struct Tris*)scene, oo, od, otmin, otmax, ob, oe, 0, 0, 0, 0, 0, occ);
  if (fi8 && fo8)
    return trace8((isect8_fn)fi8, (occ8_fn)fo8, scene, co, cd, ctmin, ctmax, cb, ce, prim, t, u, v,
                  oo, od, otmin, otmax, ob, oe, occ);
  struct RayHit rh;
  int64_t queries = 0;
  for (int64_t i = cb; i < ce; ++i) {
    int hit = 0;
    if (ctmax[i] >= ctmin[i]) {
      ++queries;
      set_ray(&rh.ray, co + 3 * i, cd + 3 * i, ctmin[i], ctmax[i]);
      rh.hit.geom = INVALID; rh.hit.prim = INVALID; rh.hit.inst[0] = INVALID;
      ((isect_fn)fi)(scene, &rh, 0);
      hit = rh.hit.geom != INVALID;
    }
    prim[i] = hit ? (int64_t)rh.hit.prim : -1;
    if (t) { t[i] = hit ? rh.ray.tfar : 1.f / 0.f; u[i] = hit ? rh.hit.u : 0.f; v[i] = hit ? rh.hit.v : 0.f; }
  }
  struct Ray r;
  for (int64_t i = ob; i < oe; ++i) {
    occ[i] = 0;
    if (!(otmax[i] > otmin[i])) continue;
    set_ray(&r, oo + 3 * i, od + 3 * i, otmin[i], otmax[i]);
    ((occ_fn)fo)(scene, &r, 0);
    ++queries;
    occ[i] = r.tfar == -1.f / 0.f;  /* Embree 4 marks an occluded ray with tfar = -inf */
  }
  return queries;
}

/* One share of a pass: the triangles' queries, then, where sp holds spheres, the same rays
   against them while they are still in this core's cache (the closest hits need t, u, v: the
   spheres' interval ends at the triangle hit: NativeScene.trace always asks for them with
   spheres, and the guard below only keeps a NULL from being read). The spheres' queries are not
   counted. */
int64_t mc_trace(void* fi, void* fo, void* fi8, void* fo8, void* scene,
              const float* co, const float* cd, const float* ctmin, const float* ctmax,
              int64_t cb, int64_t ce, int64_t* prim, float* t, float* u, float* v,
              const float* oo, const float* od, const float* otmin, const float* otmax,
              int64_t ob, int64_t oe, uint8_t* occ, const struct Spheres* sp) {
  const int64_t q = trace_tris(fi, fo, fi8, fo8, scene, co, cd, ctmin, ctmax, cb, ce, prim, t, u, v,
                               oo, od, otmin, otmax, ob, oe, occ);
  if (sp && sp->S > 0) {
    if (ce > cb && t && u && v) spheres_merge_range(sp, co, cd, ctmin, ctmax, cb, ce, t, prim, u, v);
    if (oe > ob) spheres_occluded_range(sp, oo, od, otmin, otmax, ob, oe, occ);
  }
  return q;
}

/* The whole pass on nthreads OpenMP threads: torch's own pool (the loop links libgomp.so.1,
   which resolves to the copy torch loaded), whose threads spin-wait after torch's kernels;
   threads of another pool would compete with those spinners for the cores. Tasks of `grain`
   rays, handed out by an atomic counter: closest rays first, then shadow rays. */
int64_t mc_trace_par(void* fi, void* fo, void* fi8, void* fo8, void* scene,
              const float* co, const float* cd, const float* ctmin, const float* ctmax, int64_t n,
              int64_t* prim, float* t, float* u, float* v,
              const float* oo, const float* od, const float* otmin, const float* otmax, int64_t m,
              uint8_t* occ, int nthreads, int64_t grain, const struct Spheres* sp) {
  int64_t next = 0, total = 0;
  const int64_t nc = (n + grain - 1) / grain, no = (m + grain - 1) / grain;
#pragma omp parallel num_threads(nthreads)
  {
    int64_t mine = 0;
    for (;;) {
      int64_t j = __atomic_fetch_add(&next, 1, __ATOMIC_RELAXED);
      if (j >= nc + no) break;
      if (j < nc) {
        int64_t b = j * grain, e = b + grain < n ? b + grain : n;
        mine += mc_trace(fi, fo, fi8, fo8, scene, co, cd, ctmin, ctmax, b, e, prim, t, u, v, oo, od, otmin, otmax, 0, 0, occ,
                         sp);
      } else {
        int64_t b = (j - nc) * grain, e = b + grain < m ? b + grain : m;
        mine += mc_trace(fi, fo, fi8, fo8, scene, co, cd, ctmin, ctmax, 0, 0, prim, t, u, v, oo, od, otmin, otmax, b, e, occ,
                         sp);
      }
    }
    __atomic_fetch_add(&total, mine, __ATOMIC_RELAXED);
  }
  return total;
}

/* 1 where the loop above was built with OpenMP (else its pragma did nothing: one thread) */
int mc_openmp(void) {
#ifdef _OPENMP
  return 1;
#else
  return 0;
#endif
}
"""

_state: dict = {}
VP = ctypes.c_void_p
I64 = ctypes.c_int64


def _embree_library():
    """Path of the Embree 4 library bundled with embreex (None if not found)."""
    import embreex
    base = Path(embreex.__file__).resolve().parent
    pats = [base.parent / "embreex.libs" / "libembree4*.so*", base / ".dylibs" / "libembree4*.dylib",
            base / "libembree4*"]
    for p in pats:
        hits = sorted(glob.glob(str(p)))
        if hits:
            return hits[0]
    return None


def load():
    """(embree ctypes library, loop library), or None where the native path is unavailable."""
    if "libs" in _state:
        return _state["libs"]
    libs, why = None, None
    if switched_off("MCRENDER_EMBREE_NATIVE"):
        why = "off (MCRENDER_EMBREE_NATIVE=0)"
    else:
        try:
            path = _embree_library()
            if path is None:
                why = "no Embree 4 library next to embreex"
            else:
                emb = ctypes.CDLL(path)
                try:
                    loop = ctypes.CDLL(build(_SOURCE, "embree_trace"))
                except OSError:  # (a compiler or platform without target_clones: one plain build)
                    loop = ctypes.CDLL(build("#define MC_NO_CLONES 1\n" + _SOURCE, "embree_trace"))
                _declare(emb, loop)
                libs = (emb, loop)
        except UNAVAILABLE as exc:
            why = failure(exc)
    _state["libs"], _state["reason"] = libs, why
    return libs


def reason():
    """Why the native path is not used (None when it is)."""
    load()
    return _state["reason"]


def _declare(emb, loop):
    emb.rtcNewDevice.restype, emb.rtcNewDevice.argtypes = VP, [ctypes.c_char_p]
    emb.rtcNewScene.restype, emb.rtcNewScene.argtypes = VP, [VP]
    emb.rtcNewGeometry.restype, emb.rtcNewGeometry.argtypes = VP, [VP, ctypes.c_int]
    emb.rtcSetNewGeometryBuffer.restype = VP
    emb.rtcSetNewGeometryBuffer.argtypes = [VP, ctypes.c_int, ctypes.c_uint, ctypes.c_int, ctypes.c_size_t,
                                            ctypes.c_size_t]
    for f in ("rtcCommitGeometry", "rtcReleaseGeometry", "rtcCommitScene", "rtcReleaseScene", "rtcReleaseDevice"):
        getattr(emb, f).argtypes, getattr(emb, f).restype = [VP], None
    emb.rtcAttachGeometry.argtypes, emb.rtcAttachGeometry.restype = [VP, VP], ctypes.c_uint
    emb.rtcSetSceneFlags.argtypes, emb.rtcSetSceneFlags.restype = [VP, ctypes.c_int], None
    emb.rtcGetDeviceError.argtypes, emb.rtcGetDeviceError.restype = [VP], ctypes.c_int
    if hasattr(emb, "rtcGetDeviceProperty"):
        emb.rtcGetDeviceProperty.argtypes, emb.rtcGetDeviceProperty.restype = [VP, ctypes.c_int], ctypes.c_ssize_t
    loop.mc_trace.argtypes = [VP] * 9 + [I64, I64] + [VP] * 8 + [I64, I64, VP, VP]
    loop.mc_trace.restype = I64
    loop.mc_trace_par.argtypes = [VP] * 9 + [I64] + [VP] * 8 + [I64, VP, ctypes.c_int, I64, VP]
    loop.mc_trace_par.restype = I64
    loop.mc_openmp.argtypes, loop.mc_openmp.restype = [], ctypes.c_int
    loop.mc_lanes.argtypes, loop.mc_lanes.restype = [], ctypes.c_int


# (Embree 4 enums, from rtcore_common.h / rtcore_geometry.h / rtcore_scene.h)
_GEOMETRY_TRIANGLE, _BUFFER_INDEX, _BUFFER_VERTEX = 0, 0, 1
_FORMAT_UINT3, _FORMAT_FLOAT3, _SCENE_ROBUST = 0x5003, 0x9003, 1 << 2
_PROPERTY_NATIVE_RAY8_SUPPORTED = 33  # (rtcore_device.h: rtcIntersect8 / rtcOccluded8 work here)


class NativeScene:
    """One Embree scene of triangles tri (F, 3, 3) float32, queried by `trace`."""

    # (handles and counters of this process: not what a fused stage's trace could bake in)
    _fingerprint_skip = ("_emb", "_loop", "_fi", "_fo", "_packet", "_device", "_scene", "queries", "_soa",
                         "_tris", "all_pairs", "lanes", "_target", "_fi_loop")

    def __init__(self, tri: torch.Tensor, packets: Optional[bool] = None, all_pairs: Optional[bool] = None):
        """packets: trace 8 rays at a time (default: unless MCRENDER_EMBREE_PACKETS=0).
        all_pairs: test every ray against every triangle instead of querying Embree (default:
        for meshes of at most allpairs_native.limit(lanes) triangles, unless MCRENDER_ALL_PAIRS=0)."""
        emb, loop = load()
        self._emb, self._loop = emb, loop
        self._device = self._scene = None
        self.queries = 0  # rays queried (rays with an empty interval are not)
        self.lanes = loop.mc_lanes()  # (the vector lanes of the all-pairs code on this CPU)
        F = tri.shape[0]
        if all_pairs is None:
            all_pairs = not switched_off("MCRENDER_ALL_PAIRS") and F <= allpairs_native.limit(self.lanes)
        self.all_pairs = bool(all_pairs)
        self._packet = (None, None)
        if packets is None:
            packets = not switched_off("MCRENDER_EMBREE_PACKETS")
        self._fi = ctypes.cast(emb.rtcIntersect1, VP).value
        self._fo = ctypes.cast(emb.rtcOccluded1, VP).value
        # (8-ray packets: 1.2-1.3x faster than single rays on a bounce's incoherent rays, 1.6x on
        # camera rays, measured in the Cornell box on an AMD EPYC; 16-ray packets were no faster)
        self._device = emb.rtcNewDevice(None)
        if not self._device:
            raise OSError("rtcNewDevice failed")
        # (a library built without ray packets, or a CPU without AVX, still exports rtcIntersect8:
        # it reports an error and leaves the rays as they are, so the device is asked first)
        if packets and hasattr(emb, "rtcIntersect8") and hasattr(emb, "rtcOccluded8") \
                and hasattr(emb, "rtcGetDeviceProperty") \
                and emb.rtcGetDeviceProperty(self._device, _PROPERTY_NATIVE_RAY8_SUPPORTED):
            self._packet = (ctypes.cast(emb.rtcIntersect8, VP).value, ctypes.cast(emb.rtcOccluded8, VP).value)
        tri = tri.detach().to("cpu", torch.float32).contiguous()
        # (the scene is owned from its creation: a failure below releases it and the device)
        self._scene = scene = emb.rtcNewScene(self._device)
        emb.rtcSetSceneFlags(scene, _SCENE_ROBUST)
        g = emb.rtcNewGeometry(self._device, _GEOMETRY_TRIANGLE)
        try:
            vb = emb.rtcSetNewGeometryBuffer(g, _BUFFER_VERTEX, 0, _FORMAT_FLOAT3, 12, 3 * F)
            ib = emb.rtcSetNewGeometryBuffer(g, _BUFFER_INDEX, 0, _FORMAT_UINT3, 12, F)
            if not vb or not ib:
                raise OSError(f"Embree could not allocate buffers (error {emb.rtcGetDeviceError(self._device)})")
            ctypes.memmove(vb, tri.data_ptr(), 36 * F)
            idx = torch.arange(3 * F, dtype=torch.int32, device="cpu")
            ctypes.memmove(ib, idx.data_ptr(), 12 * F)
            emb.rtcCommitGeometry(g)
            emb.rtcAttachGeometry(scene, g)
        finally:
            emb.rtcReleaseGeometry(g)  # (the scene holds its own reference once attached)
        emb.rtcCommitScene(scene)
        err = emb.rtcGetDeviceError(self._device)
        if err:
            raise OSError(f"Embree scene build failed (error {err})")
        self._target = scene  # (what the loop queries)
        if self.all_pairs:  # (the loop reads the triangles' arrays; Embree answers rays near an edge)
            self._soa = allpairs_native.layout(tri)
            self._tris = allpairs_native.Tris(F, self._soa.data_ptr(), self._fi, self._fo, scene)
            self._target = ctypes.addressof(self._tris)
            self._fi_loop = None
        else:
            self._fi_loop = self._fi

    def __del__(self):
        try:
            if self._scene:
                self._emb.rtcReleaseScene(self._scene)
            if self._device:
                self._emb.rtcReleaseDevice(self._device)
        except Exception:  # (interpreter shutdown)
            pass

    def trace(self, closest=None, shadow=None, distances: bool = False, threads: int = 1, spheres=None):
        """Closest hits of `closest` and occlusion of `shadow` (Rays or None), one pass.

        Returns (prim (N,) int64, -1 on a miss; t, u, v (N,) float32 or None unless distances;
        occluded (M,) bool) with None for a query not asked. threads: how many threads share the
        work: torch's OpenMP threads where the loop was built with OpenMP, else the calling
        thread and `threads - 1` of mcrender's pool (ctypes releases the GIL during each share).
        spheres: (centres (S, 3) float32, radii (S,) float64, primitive index of sphere 0) of
        analytic spheres queried in the same pass, each task's rays right after their
        triangles: `sphere_native.merge` and `occluded_or`'s results, bit for bit, without their
        passes over the rays (the closest hits then carry t, u, v).
        """
        # (CPU float32 whatever torch's default dtype and device: the loop writes float32 and int64)
        f32 = lambda x: x.detach().to("cpu", torch.float32).contiguous()  # noqa: E731  (no copy if so)
        empty = lambda n, dt=torch.float32: torch.empty(n, dtype=dt, device="cpu")  # noqa: E731
        n = m = 0
        cargs = [None] * 4
        oargs = [None] * 4
        prim = t = u = v = occ = None
        sp = None
        if spheres is not None and spheres[0].shape[0] > 0:
            c, r = f32(spheres[0]), spheres[1].detach().to("cpu", torch.float64).contiguous()
            sp = sphere_native.Spheres(c.shape[0], c.data_ptr(), r.data_ptr(), int(spheres[2]))
            distances = True
        if closest is not None:
            cargs = [f32(closest.o), f32(closest.d), f32(closest.tmin), f32(closest.tmax)]
            n = cargs[0].shape[0]
            prim = empty(n, torch.int64)
            if distances:
                t, u, v = empty(n), empty(n), empty(n)
        if shadow is not None:
            oargs = [f32(shadow.o), f32(shadow.d), f32(shadow.tmin), f32(shadow.tmax)]
            m = oargs[0].shape[0]
            occ = empty(m, torch.bool)
        P = lambda x: None if x is None else x.data_ptr()  # noqa: E731
        cp, op = [P(x) for x in cargs], [P(x) for x in oargs]
        outs = [P(prim), P(t), P(u), P(v)]

        spp = None if sp is None else ctypes.addressof(sp)  # (c, r and sp live until the pass returns)

        def share(cb, ce, ob, oe):
            return self._loop.mc_trace(self._fi_loop, self._fo, *self._packet, self._target, *cp, cb, ce, *outs,
                                       *op, ob, oe, P(occ), spp)

        k = max(1, min(threads, (n + m) // PARALLEL_MIN_RAYS))
        if k == 1:
            queries = share(0, n, 0, m)
        elif self._loop.mc_openmp():
            queries = self._loop.mc_trace_par(self._fi_loop, self._fo, *self._packet, self._target, *cp, n, *outs,
                                              *op, m, P(occ), k, GRAIN, spp)
        else:  # k shares of the combined work: cut both ranges at the same fractions
            from ..threads import pool
            cn = [n * i // k for i in range(k + 1)]
            cm = [m * i // k for i in range(k + 1)]
            futs = [pool(k - 1).submit(share, cn[i], cn[i + 1], cm[i], cm[i + 1]) for i in range(k - 1)]
            try:
                queries = share(cn[k - 1], cn[k], cm[k - 1], cm[k])
            finally:  # (every share done before the buffers may go, whatever failed)
                concurrent.futures.wait(futs)
            queries += sum(f.result() for f in futs)
        self.queries += queries
        return prim, t, u, v, occ


PARALLEL_MIN_RAYS = 1 << 15  # below this one thread is faster than handing work out
GRAIN = 4096                 # rays per task of the OpenMP pass

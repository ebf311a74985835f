"""Optional Embree backend through `embreex` (CPU only), with the torch backends' contract."""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from torch import Tensor

from ..types import Hits, Rays


def available() -> bool:
    try:
        import embreex  # noqa: F401
        return True
    except Exception:
        return False


PARALLEL_MIN_RAYS = 1 << 15


def _run(scene, o, d, far, **kw):
    """embreex queries one thread at a time: split large batches over torch's thread count
    (Embree scenes take concurrent queries; the extension releases the GIL)."""
    from ..threads import pool
    n, k = o.shape[0], max(1, torch.get_num_threads())
    if k == 1 or n < PARALLEL_MIN_RAYS:
        return scene.run(o, d, dists=far, **kw)
    cuts = np.linspace(0, n, k + 1).astype(int)
    parts = list(pool(k).map(lambda i: scene.run(o[cuts[i]:cuts[i + 1]], d[cuts[i]:cuts[i + 1]],
                                               dists=far[cuts[i]:cuts[i + 1]], **kw), range(k)))
    if isinstance(parts[0], dict):
        return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    return np.concatenate(parts)


class EmbreeBackend:
    """Embree through its native query loop (`embree_native`: torch buffers in place, closest
    and shadow rays in one pass) where that builds, else through embreex's `run`."""

    name = "embree"
    # (an Embree scene never enters a fused stage's trace: its queries run between stages, so
    # which query path holds it does not change a package; toggling MCRENDER_EMBREE_NATIVE
    # keeps them)
    _fingerprint_skip = ("_native", "_scene", "_mesh", "_why")

    def __init__(self, v0: Tensor, v1: Tensor, v2: Tensor, native: bool = True):
        from . import embree_native
        tri = torch.stack([v0, v1, v2], 1).detach().cpu().float()
        self._native, self._why = None, None
        if native and embree_native.load() is not None:
            try:
                self._native = embree_native.NativeScene(tri)
                return
            except OSError as exc:  # (a device or build failure: embreex's path still works)
                self._why = f"failed ({exc})"
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh
        self._scene = rtcs.EmbreeScene()
        self._mesh = TriangleMesh(self._scene, tri.numpy())

    def describe(self) -> str:
        from . import embree_native
        if self._native is not None:
            nat = self._native
            if nat.all_pairs:
                from .allpairs_native import limit
                return (f"embree backend, all pairs instead (native loop: {nat._tris.F} triangles, every ray "
                        f"against each, {nat.lanes} vector lanes; used up to {limit(nat.lanes)}; rays near an "
                        "edge answered by Embree's robust query; closest and shadow rays in one pass)")
            size = "8-ray packets" if nat._packet[0] else "single rays"
            return f"embree (native queries, {size}; closest and shadow rays in one pass)"
        return f"embree (embreex queries; native loop {self._why or embree_native.reason()})"

    def _threads(self) -> int:
        return max(1, torch.get_num_threads())

    def closest_and_occluded(self, closest: Rays, shadow: Rays, distances: bool = False):
        """Closest hits of `closest` (Hits; t, u, v None unless distances) and occlusion of
        `shadow` ((M,) bool), traced in one pass where the native loop runs."""
        if self._native is None:
            h = self.intersect(closest) if distances else Hits(None, self.closest_prim(closest), None, None)
            return h, self.occluded(shadow)
        prim, t, u, v, occ = self._native.trace(closest, shadow, distances, self._threads())
        return self._hits(closest, prim, t, u, v), occ.to(shadow.o.device)

    @property
    def traces_spheres(self) -> bool:
        """Whether `trace_with_spheres` runs (the native loop is in use)."""
        return self._native is not None

    def trace_with_spheres(self, closest: Optional[Rays], shadow: Optional[Rays], spheres):
        """Closest hits of `closest` (Hits with t, u, v) and occlusion of `shadow` ((M,) bool),
        None where not asked, against the triangles and the analytic spheres (centres, radii,
        primitive index of sphere 0) in one pass of the native loop (see NativeScene.trace)."""
        prim, t, u, v, occ = self._native.trace(closest, shadow, True, self._threads(), spheres)
        return (None if closest is None else self._hits(closest, prim, t, u, v),
                None if shadow is None else occ.to(shadow.o.device))

    @staticmethod
    def _hits(rays: Rays, prim, t, u, v) -> Hits:
        dev, dt = rays.o.device, rays.o.dtype
        if t is None:
            return Hits(None, prim.to(dev), None, None)
        return Hits(t.to(dev, dt), prim.to(dev), u.to(dev, dt), v.to(dev, dt))

    @staticmethod
    def _arrays(rays: Rays):
        f32 = lambda x: np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32)  # noqa: E731  (no copy if float32)
        o, d, tmin, tmax = f32(rays.o), f32(rays.d), f32(rays.tmin), f32(rays.tmax)
        # embreex has no per-ray tnear: start rays at tmin and shorten tmax accordingly (spawned
        # rays start at 0: nothing to shift)
        if len(tmin) and float(tmin.max()) <= 0:
            shift = np.zeros_like(tmin)
            far = np.where(np.isfinite(tmax), tmax, np.float32(3e38)).astype(np.float32)
            return o, d, far, shift
        shift = np.where(tmin > 0, tmin, 0).astype(np.float32)
        o2 = np.ascontiguousarray(o + d * shift[:, None])
        far = np.where(np.isfinite(tmax), tmax - shift, np.float32(3e38)).astype(np.float32)
        return o2, d, far, shift

    def intersect(self, rays: Rays) -> Hits:
        dev, dt = rays.o.device, rays.o.dtype
        if len(rays) == 0:
            return Hits.empty(0, dev, dt)
        if self._native is not None:
            prim, t, u, v, _ = self._native.trace(rays, None, True, self._threads())
            return self._hits(rays, prim, t, u, v)
        o2, d, far, shift = self._arrays(rays)
        res = _run(self._scene, o2, d, far, query="INTERSECT", output=1)
        prim = torch.as_tensor(res["primID"].astype(np.int64))
        hit = torch.as_tensor(res["geomID"].astype(np.int64)) >= 0
        t = torch.as_tensor(res["tfar"].astype(np.float32)) + torch.as_tensor(shift)
        prim = torch.where(hit, prim, torch.full_like(prim, -1))
        t = torch.where(hit, t, torch.full_like(t, float("inf")))
        u = torch.as_tensor(res["u"].astype(np.float32))
        v = torch.as_tensor(res["v"].astype(np.float32))
        return Hits(t.to(dev, dt), prim.to(dev), u.to(dev, dt), v.to(dev, dt))

    def closest_prim(self, rays: Rays) -> Tensor:
        """Index of the triangle each ray hits first (N,) int64, -1 on a miss: the closest-hit
        query without distances and barycentrics (embreex then returns one array, not seven:
        about twice the rays per second with two threads)."""
        if len(rays) == 0:
            return torch.zeros(0, dtype=torch.long, device=rays.o.device)
        if self._native is not None:
            return self._native.trace(rays, None, False, self._threads())[0].to(rays.o.device)
        o2, d, far, _ = self._arrays(rays)
        prim = _run(self._scene, o2, d, far, query="INTERSECT", output=0)
        return torch.as_tensor(prim.astype(np.int64)).to(rays.o.device)

    def occluded(self, rays: Rays) -> Tensor:
        if len(rays) == 0:
            return torch.zeros(0, dtype=torch.bool, device=rays.o.device)
        if self._native is not None:
            return self._native.trace(None, rays, False, self._threads())[4].to(rays.o.device)
        o2, d, far, _ = self._arrays(rays)
        # rays with an empty interval (inactive shadow rays: tmax < tmin) are not sent at all
        live = np.flatnonzero(far > 0)
        occ = np.zeros(len(far), dtype=bool)
        if len(live):
            rows = slice(None) if len(live) == len(far) else live  # (all live: views, no copies)
            res = _run(self._scene, np.ascontiguousarray(o2[rows]), np.ascontiguousarray(d[rows]), far[rows],
                       query="OCCLUDED")
            occ[rows] = np.asarray(res) >= 0
        return torch.as_tensor(occ).to(rays.o.device)

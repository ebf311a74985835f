"""All emitters of a scene behind one sampling interface.

`LightSelector` chooses the element (which light); `area`, `point` and `environment` sample a
point on it and give its density. Only the kinds a scene has are dispatched: a scene of area
lights alone samples without any per-kind split.
"""
from __future__ import annotations

from typing import List, Optional

import torch
from torch import Tensor

from ..errors import ParameterError
from ..geometry.mesh import TriangleSoup
from ..geometry.sphere import pdf_sphere, sample_sphere
from ..types import Interaction, take
from ..vecmath import dot, rows_where
from .area import SAMPLING_MODES, AreaEmitter, pdf_triangles, sample_triangles
from .base import LightSample
from .environment import ConstantEnvironment
from .point import PointLight, sample_points
from .selection import KIND_ENV, KIND_POINT, KIND_SPHERE, KIND_TRI, LightSelector

# delta lights that do not stack (a plugin's, a spot): a compiled stage samples each on every lane
# and keeps its lanes' (no data-dependent grouping) up to this many; more are grouped (a data-
# dependent split that export refuses: such a stage runs through torch.compile)
MASKED_DELTA_LIGHTS = 8


class LightSet:
    def __init__(self, soup: TriangleSoup, area: List[AreaEmitter] = (), points: List[PointLight] = (),
                 env: Optional[ConstantEnvironment] = None, selection: str = "uniform",
                 mode: str = "solid_angle", scene_radius: float = 1.0, spheres=None, sphere_emitters=()):
        if mode not in SAMPLING_MODES:
            raise ParameterError(f"light sampling mode must be one of {SAMPLING_MODES}, got {mode!r}")
        self.area, self.points, self.env = list(area), list(points), env
        self.spheres, self.sphere_emitters = spheres, list(sphere_emitters)  # [(sphere k, radiance, name)]
        bad = [p.id for p in self.points if not p.is_delta]
        if bad:
            raise ParameterError(f"emitter(s) {bad}: an emitter not attached to a shape must be a delta light "
                                 "(is_delta = True, with sample_from); attach an area emitter to a shape instead")
        self._stacked = all(p.stackable for p in self.points)
        self.selection, self.mode, self.scene_radius = selection, mode, scene_radius
        self.soup = soup
        self.device = soup.v0.device
        self.rebuild()

    @property
    def empty(self) -> bool:
        return self.selector.n_elements == 0

    @property
    def emitter_pmf(self) -> Tensor:
        """(emitters,) float64 probability of choosing each emitter (area, point, environment)."""
        return self.selector.emitter_pmf

    @property
    def kinds(self) -> list:
        """Registry names of the emitter kinds present."""
        kinds = (["area"] if self.area else []) + (["area (analytic sphere)"] if self.sphere_emitters else []) + \
            sorted({p.name for p in self.points})
        return kinds + ([self.env.name] if self.env is not None else [])

    def rebuild(self):
        """Recompute the selection tables (call after emitter geometry or radiance changed)."""
        self.selector = LightSelector(self.soup, self.area, self.points, self.env, self.selection,
                                      self.scene_radius, self.spheres, self.sphere_emitters)
        self._first_ref = self._firsts()

    # -- emission ---------------------------------------------------------------------
    def radiance_table(self) -> Tensor:
        """(emitters, 3): area emitters, then analytic sphere emitters (tri_emitter's numbering)."""
        return torch.stack([e.radiance for e in self.area] + [r for _, r, _ in self.sphere_emitters]).to(self.device)

    def emitted(self, si: Interaction, wo: Tensor) -> Tensor:
        """Le(si, wo) for surface hits, (N, 3) (0 off emitters and on their back side)."""
        out = wo.new_zeros(wo.shape[0], 3)
        if not (self.area or self.sphere_emitters) or si.p.shape[0] == 0:
            return out
        prim = si.prim.clamp_min(0)
        em = torch.where(si.valid, take(self.selector.tri_emitter, prim), torch.full_like(prim, -1))
        front = dot(si.ng, wo) > 0
        ok = (em >= 0) & front
        L = self._textured(take(self.radiance_table(), em.clamp_min(0)), em, si.uv)
        return torch.where(ok[:, None], L, out)

    def _textured(self, L: Tensor, em: Tensor, uv: Tensor) -> Tensor:
        """L with the rows of textured emitters replaced by their texture at uv."""
        for k, e in enumerate(self.area):
            if e.texture is not None:
                if torch.compiler.is_compiling():  # (no data-dependent sizes: every lane, where)
                    L = torch.where((em == k)[:, None], e.texture.eval_as(uv, "rgb").to(L.dtype), L)
                    continue
                rows = rows_where(em == k)
                if rows.numel():
                    L = L.index_put((rows,), e.texture.eval_as(uv[rows], "rgb").to(L.dtype))
        return L

    def environment(self, d: Tensor) -> Tensor:
        """Radiance of escaped rays, (N, 3)."""
        if self.env is None:
            return d.new_zeros(d.shape[0], 3)
        return self.env.eval(d)

    # -- sampling -----------------------------------------------------------------------
    def _tri(self, t):
        s = self.soup
        return take(s.v0, t), take(s.v1, t), take(s.v2, t)

    def _sample_tris(self, x, t, pmf, u, mode):
        em = take(self.selector.tri_emitter, t)
        radiance = take(self.radiance_table(), em)
        if any(e.texture is not None for e in self.area):
            table, soup = radiance, self.soup

            def radiance(b0, b):  # at the sampled point's uv (barycentrics where the mesh has none)
                if soup.uvs is None:
                    uv = b
                else:
                    tuv = soup.uvs[t]
                    uv = b0[:, None] * tuv[:, 0] + b[:, 0:1] * tuv[:, 1] + b[:, 1:2] * tuv[:, 2]
                return self._textured(table, em, uv)
        return sample_triangles(x, *self._tri(t), radiance, pmf, u, mode)

    def sample_li(self, si: Interaction, u_sel: Tensor, u: Tensor, mode: Optional[str] = None) -> LightSample:
        """Sample a direction towards a light from the points si (detached geometry choices)."""
        mode = mode or self.mode
        n = si.rows
        dev, dt = si.p.device, si.p.dtype
        out = dict(wi=torch.zeros(n, 3, dtype=dt, device=dev), weight=torch.zeros(n, 3, dtype=dt, device=dev),
                   pdf=torch.zeros(n, dtype=dt, device=dev), dist=torch.zeros(n, dtype=dt, device=dev),
                   delta=torch.zeros(n, dtype=torch.bool, device=dev),
                   p=torch.zeros(n, 3, dtype=dt, device=dev), n=torch.zeros(n, 3, dtype=dt, device=dev),
                   eps=torch.zeros(n, dtype=dt, device=dev))
        if self.empty or n == 0:
            return self._record(out)
        sel = self.selector
        e, u = sel.sample(u_sel, u)
        pmf = sel.dist.pmf(e).to(dt)
        if not self.points and self.env is None and not self.sphere_emitters:  # only area lights: no split
            out.update(self._sample_tris(si.p, take(sel.ref, e), pmf, u, mode))
            return self._record(out)
        if torch.compiler.is_compiling() and (self._stacked or len(self.points) <= MASKED_DELTA_LIGHTS):
            return self._record(self._sample_every_kind(si, e, u, pmf, mode, out))
        kind = sel.kind[e]

        def put(idx, vals):
            for k, v in vals.items():  # (a plugin's float64 values are cast to the batch's dtype)
                out[k] = out[k].index_put((idx,), v.to(out[k].dtype) if v.dtype != out[k].dtype else v)

        tri = rows_where(kind == KIND_TRI)
        if tri.numel():
            put(tri, self._sample_tris(si.p[tri], sel.ref[e[tri]], pmf[tri], u[tri], mode))
        pts = rows_where(kind == KIND_POINT)
        if pts.numel():
            if self._stacked:  # point lights only: one batched gather
                j = sel.ref[e[pts]]
                pos = torch.stack([p.position for p in self.points]).to(si.p)[j]
                inten = torch.stack([p.intensity for p in self.points]).to(si.p)[j]
                put(pts, sample_points(si.p[pts], pos, inten, pmf[pts]))
            else:  # other delta emitters (plugins): each samples its own points
                j = sel.ref[e[pts]]
                for k in j.unique().tolist():
                    sub = pts[j == k]
                    r = self.points[k].sample_from(si.p[sub])
                    put(sub, {**r, "weight": r["weight"] / pmf[sub][:, None], "pdf": r["pdf"] * pmf[sub]})
        env = rows_where(kind == KIND_ENV)
        if env.numel():
            put(env, self.env.sample(u[env], pmf[env]))
        sph = rows_where(kind == KIND_SPHERE) if self.sphere_emitters else pts[:0]
        if sph.numel():
            k = sel.ref[e[sph]]
            S = self.spheres
            rad = self.radiance_table()[sel.tri_emitter[S.offset + k]]
            put(sph, sample_sphere(si.p[sph], S.center[k], S.radius[k], S.flip[k], rad, pmf[sph], u[sph], mode))
        return self._record(out)

    def _sample_every_kind(self, si: Interaction, e: Tensor, u: Tensor, pmf: Tensor, mode, out: dict) -> dict:
        """sample_li's split by light kind without data-dependent sizes (compiled stages,
        mcrender.fused): each kind present in the scene samples every lane, from one of its own
        lights where the lane chose another kind, and each lane keeps its own kind's sample (the
        others are discarded by where, NaNs included)."""
        sel = self.selector
        kind, ref = take(sel.kind, e), take(sel.ref, e)

        def keep(mask, vals):
            for k, v in vals.items():
                v = v.to(out[k].dtype)
                out[k] = torch.where(mask.view((-1,) + (1,) * (v.dim() - 1)), v, out[k])

        def own(k: int):  # lanes of kind k, and its lights' references with its first one elsewhere
            m = kind == k
            return m, torch.where(m, ref, self._first_ref[k])

        if KIND_TRI in self._first_ref:
            m, t = own(KIND_TRI)
            keep(m, self._sample_tris(si.p, t, pmf, u, mode))
        if KIND_POINT in self._first_ref and self._stacked:
            m, j = own(KIND_POINT)
            pos = torch.stack([p.position for p in self.points]).to(si.p)
            inten = torch.stack([p.intensity for p in self.points]).to(si.p)
            keep(m, sample_points(si.p, take(pos, j), take(inten, j), pmf))
        elif KIND_POINT in self._first_ref:  # (delta lights that do not stack: each on every lane)
            is_point = kind == KIND_POINT
            for k, light in enumerate(self.points):
                r = light.sample_from(si.p)
                keep(is_point & (ref == k), {**r, "weight": r["weight"] / pmf[:, None], "pdf": r["pdf"] * pmf})
        if KIND_ENV in self._first_ref:
            keep(kind == KIND_ENV, self.env.sample(u, pmf))
        if KIND_SPHERE in self._first_ref:
            m, k = own(KIND_SPHERE)
            S = self.spheres
            rad = take(self.radiance_table(), take(sel.tri_emitter, S.offset + k))
            keep(m, sample_sphere(si.p, take(S.center, k), take(S.radius, k), take(S.flip, k), rad, pmf, u, mode))
        return out

    def _firsts(self) -> dict:
        """{light kind: the reference (triangle, point or sphere index) of its first element} of
        the kinds present, 0-d tensors (for `_sample_every_kind`; built with the selector)."""
        sel, firsts = self.selector, {}
        if sel.n_elements == 0:  # (no lights: nothing is sampled)
            return firsts
        for k in (KIND_TRI, KIND_POINT, KIND_ENV, KIND_SPHERE):
            rows = rows_where(sel.kind == k)
            if rows.numel():
                firsts[k] = sel.ref[rows[0]]
        return firsts

    @staticmethod
    def _record(o: dict) -> LightSample:
        return LightSample(o["wi"], o["weight"], o["pdf"], o["dist"], o["delta"], o["p"], o["n"], o["eps"])

    # -- densities of directions found by other techniques ---------------------------------------
    def pdf_li(self, si, wi: Tensor, hit: Interaction, mode: Optional[str] = None) -> Tensor:
        """Solid-angle density with which sample_li from the points si (an Interaction, or just
        their positions (N, 3)) would produce the rays along wi that found `hit` (invalid
        entries = escaped rays, which may hit the environment). Detached, (N,)."""
        mode = mode or self.mode
        with torch.no_grad():
            n = wi.shape[0]
            out = wi.new_zeros(n)
            if self.empty or n == 0:
                return out
            if self.env is not None:
                out = torch.where(~hit.valid, self.env.pdf(wi, self.selector.env_pmf), out)
            if not (self.area or self.sphere_emitters):
                return out
            prim = hit.prim.clamp_min(0)
            elem = torch.where(hit.valid, take(self.selector.tri_to_elem, prim), torch.full_like(prim, -1))
            F = len(self.soup)
            xs = si if torch.is_tensor(si) else si.p
            on_tri = (elem >= 0) & (prim < F)
            if torch.compiler.is_compiling():
                # a fused stage: every lane, masked (no data-dependent shapes, no host sync)
                pmf = self.selector.dist.pmf(elem.clamp_min(0)).to(wi.dtype)
                if self.area:
                    pt = torch.where(on_tri, prim, torch.zeros_like(prim))  # (sphere hits: prim >= F)
                    v0, v1, v2 = (v.detach() for v in self._tri(pt))
                    p = pdf_triangles(xs.detach(), wi, hit.p.detach(), v0, v1, v2, pmf, mode)
                    out = torch.where(on_tri, p, out)
                if self.sphere_emitters:
                    on_sphere = (elem >= 0) & (prim >= F)
                    S, k = self.spheres, torch.where(on_sphere, prim - F, torch.zeros_like(prim))
                    p = pdf_sphere(xs.detach(), hit.p.detach(), hit.ng.detach(), S.center[k], S.radius[k], pmf, mode)
                    out = torch.where(on_sphere, p, out)
                return out
            idx = rows_where(on_tri)
            if idx.numel():
                pmf = self.selector.dist.pmf(elem[idx]).to(wi.dtype)
                v0, v1, v2 = (v.detach() for v in self._tri(prim[idx]))
                p = pdf_triangles(xs[idx].detach(), wi[idx], hit.p[idx].detach(), v0, v1, v2, pmf, mode)
                out = out.index_put((idx,), p)
            sidx = rows_where((elem >= 0) & (prim >= F)) if self.sphere_emitters else idx[:0]
            if sidx.numel():
                S, k = self.spheres, prim[sidx] - F
                pmf = self.selector.dist.pmf(elem[sidx]).to(wi.dtype)
                p = pdf_sphere(xs[sidx].detach(), hit.p[sidx].detach(), hit.ng[sidx].detach(), S.center[k],
                               S.radius[k], pmf, mode)
                out = out.index_put((sidx,), p)
            return out

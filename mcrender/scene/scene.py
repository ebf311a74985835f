"""The scene: shapes with materials and emitters, lights, a camera, and scene queries.

A Scene answers what estimators ask: closest hit, occlusion, surface interaction, BSDFs of
hit points, emitted radiance and light sampling. The pipeline is assembled per scene: the
intersection backend by triangle count, BSDF dispatch only over materials present, no light
sampling without lights. Vertex tensors may require grad; the acceleration structure is built
from their detached values and rebuilt when they change.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Dict, List, Optional

import torch
from torch import Tensor

from .. import collector, malloc, threads
from ..bsdf import BSDF, BSDFTable
from ..camera import PerspectiveCamera
from ..errors import McRenderError, ParameterError
from ..geometry.interaction import surface_interaction
from ..geometry.intersector import make_intersector
from ..geometry.mesh import Mesh, TriangleSoup
from ..geometry.sphere import AnalyticSphere, SphereSet
from ..lights import AreaEmitter, ConstantEnvironment, LightSet, PointLight
from ..types import Hits, Interaction, Rays, take
from ..vecmath import rows_where

# The analytic spheres queried inside the Embree loop's pass, each task's rays right after their
# triangles (Scene._spheres_in_pass): the same bits as the spheres' own passes after it. False
# (tests, A/B timings): those passes.
SPHERES_IN_PASS = True


@dataclass
class Shape:
    name: str
    mesh: Mesh  # a triangle mesh, or an AnalyticSphere
    bsdf: str  # name of a material in Scene.bsdfs
    emitter: Optional[Tensor] = None  # area-light radiance (3,), or None

    @property
    def analytic(self) -> bool:
        return isinstance(self.mesh, AnalyticSphere)

    def params(self) -> dict:
        """Differentiable parameters: vertex positions (meshes) and, for emitters, the radiance."""
        out = {} if self.analytic else {"vertices": self.mesh.vertices}
        if torch.is_tensor(self.emitter):
            out["radiance"] = self.emitter
        elif self.emitter is not None:  # a texture's tensors
            out.update({f"radiance.{k}": v for k, v in self.emitter.params().items()})
        return out

    def set_param(self, key: str, value: Tensor) -> None:
        if key not in self.params():
            raise ParameterError(f"shape '{self.name}' has no parameter {key!r}; it has {sorted(self.params())}")
        if key == "vertices":
            if value.shape != self.mesh.vertices.shape:
                raise ParameterError(f"shape '{self.name}': vertices must keep shape {tuple(self.mesh.vertices.shape)}")
            self.mesh.vertices = value
        elif key.startswith("radiance."):
            self.emitter.set_param(key[len("radiance."):], value)
        else:
            self.emitter = value


def _integrator_of(spec):
    from ..integrators import make_integrator
    try:
        return make_integrator(spec)
    except Exception:
        return None


class Scene:
    # what a compiled stage's package may not bake in (mcrender.aot): the ids of the geometry
    # tensors (bookkeeping of this process, not content), and what only the render loop reads,
    # outside the fused stages -- the camera and film, the sample count, the sampler, the
    # integrator settings (they reach the stages as arguments) and the file name -- so another
    # resolution, spp or output loads the same packages
    _fingerprint_skip = ("_geom_key", "camera", "spp", "sampler", "integrator", "source")

    def __init__(self, shapes: List[Shape], bsdfs: Dict[str, BSDF], camera: Optional[PerspectiveCamera] = None,
                 point_lights: List[PointLight] = (), environment: Optional[ConstantEnvironment] = None,
                 backend: str = "auto", light_selection: str = "uniform",
                 device="cpu", integrator: Optional[dict] = None, spp: int = 16, source: str = "<python>",
                 sampler=None):
        if not shapes:
            raise McRenderError(f"{source}: scene has no shapes")
        self.device = torch.device(device)
        self.shapes = list(shapes)
        self.bsdf_names = list(bsdfs)
        for s in self.shapes:
            if s.bsdf not in bsdfs:
                raise McRenderError(f"{source}: shape '{s.name}' refers to unknown material '{s.bsdf}' "
                                    f"(known: {', '.join(bsdfs) or 'none'})")
        for s in self.shapes:
            if s.analytic and s.emitter is not None and not torch.is_tensor(s.emitter):
                raise McRenderError(f"{source}: shape '{s.name}': a textured emitter must be a mesh (analytic "
                                    "spheres emit a constant radiance)")
        self.bsdfs = {k: b.to(self.device) for k, b in bsdfs.items()}
        self.bsdf_table = BSDFTable([self.bsdfs[k] for k in self.bsdf_names])
        self.shape_material = torch.tensor([self.bsdf_names.index(s.bsdf) for s in self.shapes],
                                           dtype=torch.long, device=self.device)
        self.camera = camera
        self.point_lights = list(point_lights)
        self.environment = environment
        self.backend = backend
        self.light_selection = light_selection
        self.integrator = dict(integrator or {})
        self.spp = spp
        self.source = source
        from ..samplers import sampler_spec
        self.sampler = sampler_spec(sampler, source)  # {type: name, ...}: the render's default
        self.origin = self._place_in_render_frame()
        for s in self.shapes:
            s.mesh = s.mesh.to(self.device)
        self._geom_key = None
        self._soup = None
        self.intersector = None
        self.lights: Optional[LightSet] = None
        self.prepare()

    # -- the render frame ----------------------------------------------------------------
    def _place_in_render_frame(self) -> Tensor:
        """Round the geometry to float32 relative to a render-frame origin; returns the origin
        (float64 (3,), world coordinates).

        Loaders hand over vertices, point-light positions and the camera in float64 world
        coordinates. A scene given (partly) in float64 and far from the world origin relative to
        its size (the centre of its bounding box farther than the box's largest side) is moved
        so that the centre is at 0 *before* rounding: float32 then resolves the scene as finely as at the origin, so that a
        scene's image does not depend on where it sits (a Cornell box 1e5 units away would
        otherwise lose 0.4% of its size to float32 spacing). Other scenes keep origin 0: a scene
        built from float32 meshes (research code) is used exactly as given.
        Coordinates in the render frame are world minus origin: that is what `si.p`, vertex and
        position parameters and the camera's to_world hold after loading.
        """
        with torch.no_grad():
            v = torch.cat([s.mesh.vertices.detach().double().reshape(-1, 3) for s in self.meshes] +
                          [torch.stack([s.mesh.center.double() - s.mesh.radius, s.mesh.center.double() + s.mesh.radius])
                           for s in self.shapes if s.analytic])
            lo, hi = v.min(0).values, v.max(0).values
            centre, extent = (lo + hi) / 2, float((hi - lo).max())
            given64 = any(s.mesh.vertices.dtype == torch.float64 for s in self.meshes) or \
                any(s.mesh.center.dtype == torch.float64 for s in self.shapes if s.analytic)
            far = given64 and float(centre.abs().max()) > extent
            origin = centre if far else torch.zeros(3, dtype=torch.float64)

        def place(x: Tensor) -> Tensor:
            if not far and x.dtype == torch.float32:
                return x  # a caller's tensor (maybe a leaf that requires grad) is kept as it is
            return (x.double() - origin.to(x.device)).float() if far else x.float()
        for s in self.shapes:
            m = s.mesh
            if s.analytic:
                s.mesh = replace(m, center=place(m.center))
                continue
            n = None if m.normals is None else m.normals.float()
            uv = None if m.uvs is None else m.uvs.float()
            s.mesh = type(m)(place(m.vertices), m.faces, n, uv, m.name)
        for p in self.point_lights:  # every position-like parameter ('point', not a direction)
            for prm in getattr(p, "parameters", ()):
                v = getattr(p, prm.name, None)
                if prm.type == "point" and "direction" not in prm.name and isinstance(v, Tensor):
                    setattr(p, prm.name, place(v))
        if self.camera is not None:
            m = self.camera.to_world
            if far:
                m = m.double().clone()
                m[:3, 3] = m[:3, 3] - origin
            self.camera.to_world = m if (m.dtype == torch.float32) else m.float()
        return origin

    # -- assembly ----------------------------------------------------------------------
    @property
    def meshes(self) -> List[Shape]:
        """The shapes made of triangles (not analytic spheres)."""
        return [s for s in self.shapes if not s.analytic]

    def _key(self):
        return tuple((id(s.mesh.vertices), s.mesh.vertices._version) if not s.analytic else
                     (id(s.mesh), float(s.mesh.radius)) for s in self.shapes)

    @property
    def soup(self) -> TriangleSoup:
        """Triangles of all meshes (concatenated once per prepare()); shape ids index `shapes`."""
        if self._soup is None:
            ids = [i for i, s in enumerate(self.shapes) if not s.analytic]
            self._soup = TriangleSoup.from_meshes([self.shapes[i].mesh for i in ids], shape_ids=ids,
                                                  device=self.device)
        return self._soup

    @property
    def differentiable_geometry(self) -> bool:
        return any(s.mesh.vertices.requires_grad for s in self.meshes)

    def prepare(self, force: bool = False) -> None:
        """(Re)build the acceleration structure and light tables if the geometry changed.

        With vertex tensors that require grad, the triangle soup is re-concatenated on every
        call so that each render (or each chunk of a chunked backward) gets a live graph.
        """
        key = self._key()
        if not force and key == self._geom_key and self.lights is not None:
            if self.differentiable_geometry and torch.is_grad_enabled():
                self._soup = None
            self._refresh_lights()
            return
        self._soup = None
        soup = self.soup
        self.intersector = make_intersector(soup.v0.detach(), soup.v1.detach(), soup.v2.detach(), self.backend) \
            if len(soup) else None
        sph = [(i, s) for i, s in enumerate(self.shapes) if s.analytic]
        self.spheres = SphereSet([s.mesh for _, s in sph], [i for i, _ in sph], len(soup), self.device) \
            if sph else None
        self._geom_key = key
        pts = [soup.v0.detach(), soup.v1.detach(), soup.v2.detach()]
        if self.spheres is not None:
            r = self.spheres.radius.float()[:, None]
            pts += [self.spheres.center - r, self.spheres.center + r]
        pts = torch.cat(pts)
        lo, hi = pts.amin(0), pts.amax(0)
        self.bbox = (lo, hi)
        self.scene_radius = float((hi - lo).norm() / 2)
        area = [AreaEmitter(i, s.emitter, s.name) for i, s in enumerate(self.shapes)
                if s.emitter is not None and not s.analytic]
        spheres = [(k, self.shapes[i].emitter, self.shapes[i].name) for k, (i, _) in enumerate(sph)
                   if self.shapes[i].emitter is not None]
        # how points on lights are sampled (area / solid angle) is the estimator's choice, passed
        # with every query: the scene only decides which light (selection)
        self.lights = LightSet(soup, area, self.point_lights, self.environment, self.light_selection,
                               scene_radius=self.scene_radius, spheres=self.spheres, sphere_emitters=spheres)

    def _refresh_lights(self):
        """Keep the light set pointing at the current (possibly grad-carrying) tensors."""
        if self.lights is not None:
            self.lights.soup = self.soup
            k = j = 0
            for s in self.shapes:
                if s.emitter is not None and not s.analytic:
                    if torch.is_tensor(s.emitter):
                        self.lights.area[k].radiance = s.emitter
                    k += 1
                elif s.emitter is not None:
                    self.lights.sphere_emitters[j] = (*self.lights.sphere_emitters[j][:1], s.emitter,
                                                      *self.lights.sphere_emitters[j][2:])
                    j += 1

    # -- queries used by estimators ----------------------------------------------------------
    def intersect(self, rays: Rays, distances: bool = True) -> Hits:
        """Closest hits of the rays. distances=False: the caller needs the primitive alone (it
        recomputes t, u, v with `interaction`); a backend that can skip them (Embree) then
        returns Hits with t, u, v None. Spheres need the triangle distance, so they keep it."""
        threads.adapt()  # a shared machine: see mcrender.threads
        if not distances and self.spheres is None and hasattr(self.intersector, "closest_prim"):
            return Hits(None, self.intersector.closest_prim(rays), None, None)
        spheres = self._spheres_in_pass(rays)
        if spheres is not None:
            return self.intersector.trace_with_spheres(rays, None, spheres)[0]
        h = self.intersector.intersect(rays) if self.intersector is not None else \
            Hits.empty(len(rays), rays.o.device, rays.o.dtype)
        return self._nearer_spheres(rays, h)

    def _nearer_spheres(self, rays: Rays, h: Hits) -> Hits:
        """The triangle hits h with the analytic spheres that are nearer put in their place."""
        if self.spheres is None:
            return h
        merged = self.spheres.merged_native(rays, h.t, h.prim, h.u, h.v)  # (one pass on the CPU)
        if merged is not None:
            return Hits(*merged)
        t, k = self.spheres.intersect(rays, h.t)  # spheres nearer than the triangle hit
        hit = k >= 0
        return Hits(torch.where(hit, t.to(h.t.dtype), h.t), torch.where(hit, k + self.spheres.offset, h.prim),
                    torch.where(hit, torch.zeros_like(h.u), h.u), torch.where(hit, torch.zeros_like(h.v), h.v))

    def _spheres_in_pass(self, *rays: Optional[Rays]):
        """(centres, radii, primitive index of sphere 0) where the analytic spheres are queried
        in the intersector's own pass over these rays (Embree's native loop, where the spheres'
        native loop would serve them: the same bits without its passes over the rays), else None."""
        sph = self.spheres
        if sph is None or not SPHERES_IN_PASS or not getattr(self.intersector, "traces_spheres", False):
            return None
        if not all(r is None or sph._native(r, r.tmax) for r in rays):
            return None
        return sph.center, sph.radius, sph.offset

    def occluded(self, rays: Rays) -> Tensor:
        threads.adapt()  # a shared machine: see mcrender.threads
        spheres = self._spheres_in_pass(rays)
        if spheres is not None:
            return self.intersector.trace_with_spheres(None, rays, spheres)[1]
        occ = self.intersector.occluded(rays) if self.intersector is not None else \
            torch.zeros(len(rays), dtype=torch.bool, device=rays.o.device)
        if self.spheres is not None:
            occ = self.spheres.occluded_or(rays, occ)
        return occ

    def intersect_and_occluded(self, rays: Rays, shadow: Rays, distances: bool = True):
        """`intersect(rays, distances)` and `occluded(shadow)` in one pass of the backend where
        it offers one (Embree's native loop: a bounce's continuation and shadow rays share one
        threaded call), else one after the other. Returns (Hits, (M,) bool)."""
        if not hasattr(self.intersector, "closest_and_occluded"):
            return self.intersect(rays, distances), self.occluded(shadow)
        threads.adapt()  # a shared machine: see mcrender.threads
        spheres = self._spheres_in_pass(rays, shadow)
        if spheres is not None:
            return self.intersector.trace_with_spheres(rays, shadow, spheres)
        h, occ = self.intersector.closest_and_occluded(rays, shadow, distances or self.spheres is not None)
        if self.spheres is not None:
            h, occ = self._nearer_spheres(rays, h), self.spheres.occluded_or(shadow, occ)
        return h, occ

    def interaction(self, rays: Rays, hits: Hits) -> Interaction:
        if self.spheres is None:
            return surface_interaction(self.soup, rays, hits, self.bsdf_table.needs_tangents)
        F = self.spheres.offset
        on_sphere = hits.prim >= F
        if len(self.soup):
            tri_hits = Hits(hits.t, torch.where(on_sphere, torch.full_like(hits.prim, -1), hits.prim), hits.u, hits.v)
            si = surface_interaction(self.soup, rays, tri_hits, self.bsdf_table.needs_tangents)
        else:
            si = Interaction.miss(rays.rows, rays.o.device, rays.o.dtype)
        k = torch.where(on_sphere, hits.prim - F, torch.full_like(hits.prim, -1))
        rows = None if torch.compiler.is_compiling() else rows_where(on_sphere)
        if rows is not None and rows.numel() < 0.5 * len(rays):  # the sphere hits alone, scattered
            sub = self.spheres.interaction(rays.index(rows), take(hits.t, rows), take(k, rows))
            base = (si.p, si.ng, si.uv, si.eps, si.shape, si.dpdu if si.dpdu is not None else torch.zeros_like(si.p))
            p, ng, uv, eps, shape, dpdu = (b.index_put((rows,), v.to(b.dtype)) for b, v in zip(base, sub))
        else:
            p, ng, uv, eps, shape, dpdu = self.spheres.interaction(rays, hits.t, k)
        m, m1 = on_sphere[:, None], on_sphere
        return Interaction(p=torch.where(m, p, si.p), ng=torch.where(m, ng, si.ng), ns=torch.where(m, ng, si.ns),
                           uv=torch.where(m, uv, si.uv), t=torch.where(m1, hits.t.to(si.t.dtype), si.t),
                           prim=hits.prim, shape=torch.where(m1, shape, si.shape), valid=si.valid | m1,
                           eps=torch.where(m1, eps, si.eps),
                           dpdu=None if not self.bsdf_table.needs_tangents else
                           torch.where(m, dpdu, si.dpdu if si.dpdu is not None else dpdu))

    def trace(self, rays: Rays) -> Interaction:
        threads.adapt()
        return self.interaction(rays, self.intersect(rays, distances=False))

    def material(self, si: Interaction) -> Tensor:
        """(N,) material index of each interaction (0 for misses)."""
        return take(self.shape_material, si.shape.clamp_min(0))

    @property
    def params(self):
        """Differentiable parameters by name (see mcrender.params)."""
        from ..params import SceneParameters
        return SceneParameters(self)

    def _light_technique(self) -> str:
        from ..integrators import make_integrator
        try:
            cfg = make_integrator(dict(self.integrator) if self.integrator else None).estimator
        except McRenderError:
            return "set by the estimator"
        return f"{cfg.light or 'none'} (the integrator's estimator)"

    # -- description -------------------------------------------------------------------------------
    @property
    def num_triangles(self) -> int:
        return sum(s.mesh.num_faces for s in self.meshes)

    def summary(self) -> dict:
        used = sorted({s.bsdf for s in self.shapes})
        return {
            "source": self.source,
            "triangles": self.num_triangles,
            "shapes": len(self.shapes),
            "materials": {k: self.bsdfs[k].name for k in used},
            "bsdf_kinds_evaluated": self.bsdf_table.kinds,
            "bsdf_units": self.bsdf_table.describe(),
            "emitter_kinds": self.lights.kinds,
            "area_lights": sum(s.emitter is not None for s in self.shapes),
            "emissive_triangles": sum(s.mesh.num_faces for s in self.meshes if s.emitter is not None),
            "analytic_spheres": sum(s.analytic for s in self.shapes),
            "delta_lights": len(self.point_lights),
            "environment": self.environment is not None,
            "intersector": (getattr(self.intersector, "describe", lambda: self.intersector.name)()
                            if self.intersector is not None else "none") +
                           (" + analytic spheres" if self.spheres is not None else ""),
            "light_selection": "none (no emitters)" if self.lights.empty else self.light_selection,
            "light_sampling": "none (no emitters)" if self.lights.empty else self._light_technique(),
            "delta_bsdfs": self.bsdf_table.has_delta,
            "camera": None if self.camera is None else
                      f"{self.camera.width}x{self.camera.height}, fov_x {self.camera.fov_x:.4g}°",
            "pixel_filter": None if self.camera is None else
                            {**self.camera.rfilter.describe(), "sampling": "none (box)" if self.camera.rfilter.is_box
                             else self.camera.filter_sampling},
            "film_accumulation": None if self.camera is None else self._film_accumulation(),
            "native_loops": self._native_loops(),
            "malloc": malloc.report(),
            "garbage_collector": collector.report(),
            "integrator": self.integrator,
            "spp": self.spp,
            "sampler": self.sampler,
            "render_frame_origin": self.origin.tolist(),
            "shading_stages": self._stages(),
        }

    def _film_accumulation(self) -> str:
        """How samples reach the film's sums (mcrender.film.Accumulator)."""
        from ..film import FilmSpec
        if FilmSpec.of(self.camera) is None:
            return "per pixel (torch index_add_)"
        from .. import splat_native
        if self.device.type != "cpu":
            return f"splatted: torch products and index_add_ ({self.device.type})"
        why = splat_native.reason()
        return "splatted: native loop (torch's path for renders with gradients)" if why is None else \
            f"splatted: torch products and index_add_ (native loop {why})"

    def _native_loops(self) -> dict:
        """Which CPU loops run native (mcrender.native) and, where not, why: the independent
        sampler's numbers, the compaction's row gather, the heavy-tail statistics' pass and, in
        scenes with analytic spheres, their ray queries (the same results either way; the tail
        figures to float64 rounding)."""
        from .. import gather_native, tail_native
        from ..geometry import sphere_native
        from ..samplers import splitmix
        if self.device.type != "cpu":
            out = {"random_numbers": f"SplitMix64 in torch int64 ops ({self.device.type})",
                   "compaction": f"torch index_select ({self.device.type})",
                   "tail_statistics": f"torch ops ({self.device.type})"}
            if self.spheres is not None:
                out["sphere_queries"] = f"torch float64 ops ({self.device.type})"
            return out
        rw, gw, tw = splitmix.reason(), gather_native.reason(), tail_native.reason()
        out = {"random_numbers": "SplitMix64, native loop" if rw is None else f"SplitMix64 in torch int64 ops ({rw})",
               "compaction": "native row gather" if gw is None else f"torch index_select ({gw})",
               "tail_statistics": "native pass" if tw is None else f"torch ops ({tw})"}
        if self.spheres is not None:
            sw = sphere_native.reason()
            inside = " inside the Embree loop's pass" if SPHERES_IN_PASS and \
                getattr(self.intersector, "traces_spheres", False) else ""
            out["sphere_queries"] = f"native float64 loop{inside} (torch inside traced stages)" if sw is None \
                else f"torch float64 ops ({sw})"
        return out

    def _stages(self) -> str:
        """How the per-bounce stages run for a render of this scene at its spp (mcrender.fused)."""
        from .. import fused
        m = fused.mode()
        if m == "off":
            return "eager (MCRENDER_COMPILE=0)"
        from .. import aot
        built_as = f"built as {', '.join(aot.variants(self.device))}"  # (MCRENDER_AOT_VARIANTS)
        if m in ("on", "jit"):
            how = f"ahead-of-time packages {built_as}" if m == "on" else "torch.compile"
            return f"compiled (MCRENDER_COMPILE={'1' if m == 'on' else 'jit'}: {how}; renders with gradients run eager)"
        n = (self.camera.width * self.camera.height * int(self.spp or 1)) if self.camera is not None else 0
        warm = self.integrator is not None and fused.is_warm(self, _integrator_of(self.integrator))
        which = ("compiled: packages of its stages are on disk" if warm else
                 f"compiled on a quiet machine (builds packages {built_as})" if n >= fused.AUTO_MIN_SAMPLES
                 else "eager")
        return (f"auto: {which} at {self.spp} spp ({n} samples; without packages compiled from "
                f"{fused.AUTO_MIN_SAMPLES})")

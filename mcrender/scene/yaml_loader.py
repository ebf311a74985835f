"""YAML scene descriptions (configs/scenes/*.yaml).

    camera:     {fov, fov_axis, width, height, near_clip, far_clip, to_world: TRANSFORM,
                 filter: box|tent|gaussian|mitchell|lanczos or {type, ...} (default box),
                 filter_sampling: splat|importance (default splat; see mcrender.filters)}
    integrator: {type: path|direct|distribution, max_depth, rr, rr_depth, estimator, branching}
    spp:        samples per pixel (default 16)
    sampler:    independent | stratified | sobol (default independent), or {type: ...}
    options:    {backend: auto|torch|bruteforce|embree, light_selection: uniform|power}
                (how lights are sampled, area or solid angle, is the estimator's `light` field)
    materials:  {NAME: {type: diffuse|phong|roughconductor|conductor|dielectric|twosided|plastic|..., ...}}
                (a parameter marked 'or a texture' in `mcrender plugins bsdf` takes {type: bitmap,
                filename, filter_type, wrap_mode, raw, to_uv} or {type: checkerboard, color0, color1})
    shapes:     [{name, type: rectangle|cube|disk|sphere|mesh, file, transform: TRANSFORM,
                  material, emitter: {radiance}, flip_normals, face_normals, center, radius,
                  tessellate, subdivisions, segments}]
    lights:     [{type: point, name, position, intensity} | {type: directional, direction, irradiance}
                 | {type: constant, radiance} | {type: <a registered emitter>, ...}]
    plugins:    [user_plugins.py]  (Python files that register plugins, imported first)

TRANSFORM is a list of operations applied in order ({translate: [x, y, z]}, {scale: s or
[x, y, z]}, {rotate: {axis: [x, y, z], angle: degrees}}, {matrix: 16 values or 4x4},
{look_at: {origin, target, up}}), or one such operation. Paths are relative to the file.
Every error names the file, the key path and what was expected, before any rendering starts.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import torch

from ..camera import PerspectiveCamera
from ..errors import ConfigError, McRenderError, read_yaml
from ..filters import FILTER_SAMPLING, make_filter
from ..lights import SELECTION
from ..registry import BSDFS, EMITTERS, SHAPES, load_plugins
from . import transform as T
from .build import make_shape_mesh, place_shape
from .scene import Scene, Shape

TOP = {"camera", "integrator", "spp", "sampler", "options", "materials", "shapes", "lights", "description",
       "plugins"}
CAMERA = {"fov", "fov_axis", "width", "height", "near_clip", "far_clip", "to_world", "filter", "filter_sampling"}
OPTIONS = {"backend", "light_sampling", "light_selection"}
SHAPE = {"name", "type", "transform", "material", "emitter", "flip_normals"}  # + the kind's parameters
LIGHT = {"type", "name"}  # + the emitter kind's parameters


class _Ctx:
    def __init__(self, file):
        self.file = file

    def err(self, key, msg):
        return ConfigError(msg, self.file, key)

    def mapping(self, v, key, allowed=None) -> dict:
        if not isinstance(v, dict):
            raise self.err(key, f"expected a mapping, got {type(v).__name__}")
        if allowed is not None:
            unknown = set(v) - set(allowed)
            if unknown:
                raise self.err(key, f"unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        return v

    def number(self, v, key, lo=None, integer=False):
        ok = isinstance(v, int) if integer else isinstance(v, (int, float))
        if isinstance(v, bool) or not ok:
            raise self.err(key, f"expected {'an integer' if integer else 'a number'}, got {v!r}")
        if v != v or v in (float("inf"), float("-inf")):
            raise self.err(key, f"expected a finite number, got {v!r}")
        if lo is not None and v < lo:
            raise self.err(key, f"must be >= {lo}, got {v!r}")
        return v

    def vec(self, v, key, n=3):
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.err(key, f"expected a list of {n} numbers, got {v!r}")
        return [float(self.number(x, f"{key}[{i}]")) for i, x in enumerate(v)]

    def string(self, v, key, choices=None):
        if not isinstance(v, str):
            raise self.err(key, f"expected a string, got {v!r}")
        if choices is not None and v not in choices:
            raise self.err(key, f"expected one of {list(choices)}, got {v!r}")
        return v

    def transform(self, v, key) -> torch.Tensor:
        if isinstance(v, list) and v and all(isinstance(r, list) for r in v):  # a 4x4 matrix
            return self._matrix(v, key)
        ops = v if isinstance(v, list) else [v]
        m = torch.eye(4, dtype=torch.float64)
        for i, op in enumerate(ops):
            k = f"{key}[{i}]" if isinstance(v, list) else key
            op = self.mapping(op, k)
            if len(op) != 1:
                raise self.err(k, f"each transform operation is a mapping with one key, got {sorted(op)}")
            (name, val), = op.items()
            if name == "translate":
                t = T.translate(self.vec(val, f"{k}.translate"))
            elif name == "scale":
                t = T.scale(self.vec(val, f"{k}.scale") if isinstance(val, list) else float(self.number(val, f"{k}.scale")))
            elif name == "rotate":
                r = self.mapping(val, f"{k}.rotate", {"axis", "angle"})
                if "axis" not in r or "angle" not in r:
                    raise self.err(f"{k}.rotate", "needs 'axis' and 'angle' (degrees)")
                try:
                    t = T.rotate(self.vec(r["axis"], f"{k}.rotate.axis"), float(self.number(r["angle"], f"{k}.rotate.angle")))
                except McRenderError as exc:
                    raise self.err(f"{k}.rotate", str(exc)) from None
            elif name == "matrix":
                t = self._matrix(val, f"{k}.matrix")
            elif name == "look_at":
                la = self.mapping(val, f"{k}.look_at", {"origin", "target", "up"})
                try:
                    t = T.look_at(self.vec(la.get("origin"), f"{k}.look_at.origin"),
                                  self.vec(la.get("target"), f"{k}.look_at.target"),
                                  self.vec(la.get("up", [0, 1, 0]), f"{k}.look_at.up"))
                except McRenderError as exc:
                    raise self.err(f"{k}.look_at", str(exc)) from None
            else:
                raise self.err(k, f"unknown transform operation {name!r}; use translate, scale, rotate, "
                                  "matrix or look_at")
            m = t @ m
        return m

    def _matrix(self, v, key):
        flat = [x for row in v for x in row] if v and isinstance(v[0], list) else v
        if not isinstance(flat, list) or len(flat) != 16:
            raise self.err(key, "a matrix needs 16 numbers (row-major) or 4 rows of 4")
        vals = [float(self.number(x, f"{key}[{i}]")) for i, x in enumerate(flat)]
        return T.matrix(vals)


def _material(ctx: _Ctx, spec, key):
    spec = ctx.mapping(spec, key)
    if "type" not in spec:
        raise ctx.err(key, f"material needs a 'type' ({', '.join(BSDFS)})")
    kind = ctx.string(spec["type"], f"{key}.type", BSDFS.names())
    params = {k: v for k, v in spec.items() if k != "type"}
    for p in BSDFS[kind].parameters:  # nested materials are checked with their own key path
        if p.type == "bsdf" and p.name in params:
            params[p.name] = _material(ctx, params[p.name], f"{key}.{p.name}")
        elif isinstance(params.get(p.name), dict):  # a texture: built here (files relative to the scene)
            from ..textures import make_texture
            k = f"{key}.{p.name}"
            if not p.texture:
                raise ctx.err(k, f"'{p.name}' of a {kind} cannot be a texture")
            params[p.name] = make_texture(params[p.name], ctx.file, k,
                                          base_dir=ctx.file.parent if params[p.name].get("type") == "bitmap" else None)
    return BSDFS.build(kind, params, ctx.file, key)


def _string_list(ctx: _Ctx, v, key) -> list:
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ctx.err(key, f"expected a list of file names, got {v!r}")
    return v


def load_yaml_scene(path, device="cpu") -> Scene:
    path = Path(path)
    doc = read_yaml(path, "scene file")
    ctx = _Ctx(path)
    doc = ctx.mapping(doc, "<top level>", TOP)
    base = path.parent
    load_plugins(_string_list(ctx, doc.get("plugins", []), "plugins"), base, path)

    cam = ctx.mapping(doc.get("camera"), "camera", CAMERA) if "camera" in doc else None
    camera = None
    if cam is not None:
        for req in ("fov", "width", "height", "to_world"):
            if req not in cam:
                raise ctx.err(f"camera.{req}", "is required")
        try:
            camera = PerspectiveCamera(ctx.transform(cam["to_world"], "camera.to_world"),  # float64: see Scene
                                       float(ctx.number(cam["fov"], "camera.fov")),
                                       ctx.string(cam.get("fov_axis", "x"), "camera.fov_axis"),
                                       ctx.number(cam["width"], "camera.width", 1, True),
                                       ctx.number(cam["height"], "camera.height", 1, True),
                                       float(ctx.number(cam.get("near_clip", 1e-2), "camera.near_clip", 0)),
                                       float(ctx.number(cam.get("far_clip", 1e4), "camera.far_clip", 0)),
                                       make_filter(cam.get("filter"), path, "camera.filter"),
                                       ctx.string(cam.get("filter_sampling", "splat"), "camera.filter_sampling",
                                                  FILTER_SAMPLING))
        except McRenderError as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ctx.err("camera", str(exc)) from None

    opts = ctx.mapping(doc.get("options", {}), "options", OPTIONS)
    backend = ctx.string(opts.get("backend", "auto"), "options.backend", ("auto", "torch", "bruteforce", "embree"))
    if "light_sampling" in opts:
        raise ctx.err("options.light_sampling", "light sampling is chosen by the estimator, not the scene: "
                      "write integrator: {estimator: {preset: ..., light: area|solid_angle}}")
    selection = ctx.string(opts.get("light_selection", "uniform"), "options.light_selection", SELECTION)

    mats = ctx.mapping(doc.get("materials", {}), "materials")
    bsdfs = {str(k): _material(ctx, v, f"materials.{k}") for k, v in mats.items()}

    raw_shapes = doc.get("shapes")
    if not isinstance(raw_shapes, list) or not raw_shapes:
        raise ctx.err("shapes", "expected a non-empty list of shapes")
    shapes, names = [], set()
    for i, sp in enumerate(raw_shapes):
        key = f"shapes[{i}]"
        sp = ctx.mapping(sp, key)
        kind = ctx.string(sp.get("type"), f"{key}.type", SHAPES.names()) if "type" in sp else None
        if kind is None:
            raise ctx.err(f"{key}.type", f"is required ({', '.join(SHAPES)})")
        name = ctx.string(sp.get("name", f"shape{i}"), f"{key}.name")
        if name in names:
            raise ctx.err(f"{key}.name", f"duplicate shape name {name!r}")
        names.add(name)
        params = {k: v for k, v in sp.items() if k not in SHAPE}
        if "file" in params:  # YAML's short alias of Mitsuba's `filename`
            params["filename"] = params.pop("file")
        mesh = make_shape_mesh(kind, params, base, path, key)
        if "transform" in sp:
            mesh = place_shape(mesh, kind, ctx.transform(sp["transform"], f"{key}.transform"))
        if sp.get("flip_normals", False):
            mesh = mesh.flipped()
        mesh.name = name
        mat = sp.get("material")
        if mat is None:
            mat = "__default__"
            bsdfs.setdefault("__default__", BSDFS.build("diffuse", {}, path, key))
        elif mat not in bsdfs:
            raise ctx.err(f"{key}.material", f"unknown material {mat!r}; defined: {sorted(bsdfs) or 'none'}")
        radiance = None
        if "emitter" in sp:
            em = ctx.mapping(sp["emitter"], f"{key}.emitter")
            radiance = EMITTERS.build("area", em, path, f"{key}.emitter", shape=i, id=name,
                                      base_dir=path.parent).emission
        shapes.append(Shape(name, mesh, mat, radiance))

    points, env = [], None
    lights = doc.get("lights", [])
    if not isinstance(lights, list):
        raise ctx.err("lights", "expected a list")
    for i, lt in enumerate(lights):
        key = f"lights[{i}]"
        lt = ctx.mapping(lt, key)
        kinds = [k for k in EMITTERS if k != "area"]  # area emitters are attached to shapes
        kind = ctx.string(lt.get("type"), f"{key}.type", kinds)
        env_kind = EMITTERS[kind].is_environment
        name = ctx.string(lt.get("name", "environment" if env_kind else f"{kind}{i}"), f"{key}.name")
        lp = {k: v for k, v in lt.items() if k not in LIGHT}
        if "to_world" in lp and any(p.name == "to_world" for p in EMITTERS[kind].parameters):
            lp["to_world"] = ctx.transform(lp["to_world"], f"{key}.to_world")
        from .mitsuba_xml import takes_base_dir
        extra = {"base_dir": path.parent} if takes_base_dir(EMITTERS[kind]) else {}
        light = EMITTERS.build(kind, lp, path, key, id=name, **extra)
        if env_kind:
            if env is not None:
                raise ctx.err(key, "only one environment emitter (constant or envmap) is supported")
            env = light
        else:
            points.append(light)

    integrator = doc.get("integrator", {"type": "path"})
    if isinstance(integrator, str):
        integrator = {"type": integrator}
    integrator = dict(ctx.mapping(integrator, "integrator"))
    from ..integrators import make_integrator
    try:
        make_integrator(dict(integrator))  # validate now, before any work
    except ConfigError as exc:
        raise ctx.err("integrator", str(exc)) from None
    spp = ctx.number(doc.get("spp", 16), "spp", 1, True)
    from ..samplers import sampler_spec
    sampler = sampler_spec(doc.get("sampler"), path, "sampler")
    try:
        return Scene(shapes, bsdfs, camera, points, env, backend=backend, light_selection=selection,
                     device=device, integrator=integrator, spp=spp, source=str(path),
                     sampler=sampler)
    except McRenderError as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(str(exc), path) from None


def load_scene(path, device="cpu", params: Optional[dict] = None) -> Scene:
    """Load a scene by extension: .yaml/.yml (mcrender) or .xml (Mitsuba 3)."""
    p = Path(path)
    if p.suffix.lower() == ".xml":
        from .mitsuba_xml import load_mitsuba
        return load_mitsuba(p, params, device)
    if p.suffix.lower() in (".yaml", ".yml"):
        return load_yaml_scene(p, device)
    raise ConfigError(f"unknown scene format {p.suffix!r}; use .yaml/.yml or Mitsuba .xml", p)

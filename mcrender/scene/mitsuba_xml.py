"""Import of the Mitsuba 3 XML subset research scenes use (the README's table lists it).

Supported: scene, include, default/$param substitution, ref/id (BSDFs, textures), integrator
path|direct, sensor perspective (+ film hdrfilm with rfilter box|tent|gaussian|mitchell|lanczos,
gaussian by default as in Mitsuba, sampler independent); every shape, BSDF, texture and emitter
of the registries (`mcrender plugins`) with their Mitsuba parameter names; rgb, float, integer,
boolean, string, point, vector, transform and single-valued spectrum values. Everything else is
an error naming the element, its file and line and the supported alternatives; nothing is
silently ignored. Mitsuba's defaults apply where a value is absent. Emitters are sampled as
Mitsuba samples them (light mode 'native'): meshes by area, analytic spheres by the cone they
subtend (the expected image does not depend on it).
"""
from __future__ import annotations

import re
import xml.parsers.expat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

import torch

from ..camera import PerspectiveCamera
from ..errors import ConfigError, McRenderError
from ..registry import BSDFS, EMITTERS, FILTERS, SHAPES, TEXTURES
from . import transform as T
from .build import make_shape_mesh, place_shape
from .scene import Scene, Shape


@dataclass
class Node:
    tag: str
    attrib: Dict[str, str]
    line: int
    children: List["Node"] = field(default_factory=list)
    file: Optional[Path] = None  # the document it came from (an <include>d file)


def takes_base_dir(cls) -> bool:
    """Whether a plugin reads files (its from_params takes base_dir)."""
    import inspect
    return "base_dir" in inspect.signature(cls.from_params).parameters


def parse_xml(text: str, file) -> Node:
    root: List[Node] = []
    stack: List[Node] = []
    p = xml.parsers.expat.ParserCreate()

    def start(tag, attrs):
        n = Node(tag, dict(attrs), p.CurrentLineNumber, file=Path(file))
        (stack[-1].children if stack else root).append(n)
        stack.append(n)

    def end(tag):
        stack.pop()

    p.StartElementHandler, p.EndElementHandler = start, end
    try:
        p.Parse(text, True)
    except xml.parsers.expat.ExpatError as exc:
        raise ConfigError(f"malformed XML: {xml.parsers.expat.ErrorString(exc.code)}", file, line=exc.lineno) from None
    if not root:
        raise ConfigError("empty XML document", file)
    return root[0]


VALUE_TAGS = ("float", "integer", "boolean", "string", "rgb", "point", "vector", "transform")
PLUGINS = {
    "integrator": {"path": {"max_depth", "rr_depth"},
                   "direct": {"emitter_samples", "bsdf_samples", "shading_samples"}},
    "sensor": {"perspective": {"fov", "fov_axis", "near_clip", "far_clip", "to_world"}},
    "film": {"hdrfilm": {"width", "height", "pixel_format", "component_format", "file_format"}},
    "sampler": {"independent": {"sample_count", "seed"}},
}


# kinds read from the registries, with the XML-only values every plugin of the kind takes
REGISTERED = {"bsdf": (BSDFS, set()), "shape": (SHAPES, {"flip_normals", "to_world"}),
              "emitter": (EMITTERS, {"to_world"}), "rfilter": (FILTERS, set()),
              "texture": (TEXTURES, set())}


class MitsubaLoader:
    def __init__(self, path, params: Optional[dict] = None, device="cpu"):
        self.path = Path(path)
        self.dir = self.path.parent
        self.overrides = {k: str(v) for k, v in (params or {}).items()}
        self.defaults: Dict[str, str] = {}
        self.ids: Dict[str, object] = {}
        self.device = device

    def err(self, msg, node: Optional[Node] = None):
        return ConfigError(msg, node.file or self.path if node is not None else self.path,
                           line=node.line if node is not None else None)

    def where(self, node: Node) -> str:
        return f"{node.file or self.path}:{node.line}"

    # -- values ------------------------------------------------------------------------------
    def attr(self, node: Node, key: str, default=None, required=False) -> Optional[str]:
        if key not in node.attrib:
            if required:
                raise self.err(f"<{node.tag}> needs attribute '{key}'", node)
            return default
        v = node.attrib[key]

        def sub(m):
            name = m.group(1)
            if name in self.overrides:
                return self.overrides[name]
            if name in self.defaults:
                return self.defaults[name]
            raise self.err(f"undefined parameter ${name} (add <default name=\"{name}\" value=\"...\"/> "
                           f"or pass it on the command line)", node)
        return re.sub(r"\$([A-Za-z_][A-Za-z0-9_]*)", sub, v)

    def numbers(self, s: str, node: Node, count=None):
        try:
            vals = [float(x) for x in re.split(r"[,\s]+", s.strip()) if x]
        except ValueError:
            raise self.err(f"<{node.tag}>: expected numbers, got {s!r}", node) from None
        if count is not None and len(vals) not in (count if isinstance(count, tuple) else (count,)):
            raise self.err(f"<{node.tag}>: expected {count} numbers, got {len(vals)}", node)
        if any(v != v or v in (float("inf"), float("-inf")) for v in vals):
            raise self.err(f"<{node.tag}>: NaN or Inf in {s!r}", node)
        return vals

    def xyz(self, node: Node, default=0.0):
        if "value" in node.attrib:
            v = self.numbers(self.attr(node, "value"), node, (1, 3))
            return v * 3 if len(v) == 1 else v
        return [self.number(self.attr(node, c, default), node, c) for c in "xyz"]

    def number(self, v, node: Node, what: str) -> float:
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise self.err(f"<{node.tag}>: '{what}' must be a number, got {v!r}", node) from None
        if x != x or x in (float("inf"), float("-inf")):
            raise self.err(f"<{node.tag}>: '{what}' must be finite, got {v!r}", node)
        return x

    def transform(self, node: Node) -> torch.Tensor:
        m = torch.eye(4, dtype=torch.float64)
        for op in node.children:
            if op.tag == "translate":
                t = T.translate(self.xyz(op, 0.0))
            elif op.tag == "scale":
                t = T.scale(self.xyz(op, 1.0))
            elif op.tag == "rotate":
                axis = self.xyz(op, 0.0)
                angle = self.number(self.attr(op, "angle", required=True), op, "angle")
                try:
                    t = T.rotate(axis, angle)
                except McRenderError as exc:
                    raise self.err(str(exc), op) from None
            elif op.tag == "matrix":
                try:
                    t = T.matrix(self.numbers(self.attr(op, "value", required=True), op, (9, 16)))
                except McRenderError as exc:
                    raise self.err(str(exc), op) from None
            elif op.tag == "lookat":
                g = lambda k: self.numbers(self.attr(op, k, required=(k != "up")) or "0 1 0", op, 3)  # noqa: E731
                t = T.look_at(g("origin"), g("target"), g("up"))
            else:
                raise self.err(f"unsupported transform operation <{op.tag}>; supported: translate, "
                               "scale, rotate, matrix, lookat", op)
            m = t @ m
        return m

    def value(self, node: Node):
        tag = node.tag
        if tag == "transform":
            return self.transform(node)
        v = self.attr(node, "value", required=tag not in ("point", "vector"))
        try:
            if tag == "float":
                x = float(v)
                if x != x:
                    raise ValueError
                return x
            if tag == "integer":
                return int(v)
            if tag == "boolean":
                if v.lower() not in ("true", "false"):
                    raise ValueError
                return v.lower() == "true"
            if tag == "string":
                return v
            if tag == "rgb":
                vals = self.numbers(v, node, (1, 3))
                return vals * 3 if len(vals) == 1 else vals
            if tag in ("point", "vector"):
                return self.xyz(node)
        except ValueError:
            raise self.err(f"<{tag} name=\"{node.attrib.get('name')}\">: invalid value {v!r}", node) from None
        raise self.err(f"unsupported value type <{tag}>", node)

    def spectrum(self, node: Node):
        """<spectrum value="v"/>: a grey (flat) spectrum, as RGB (v, v, v). Spectral curves
        (wavelength:value pairs, files) need a spectral renderer: an error."""
        if "filename" in node.attrib or ":" in node.attrib.get("value", ""):
            raise self.err("spectral curves are not supported (mcrender renders RGB); give a single "
                           "value for a flat spectrum, or use <rgb>", node)
        v = self.numbers(self.attr(node, "value", required=True), node, 1)
        return v * 3

    def properties(self, node: Node, kind: str, ptype: str, allow_children=()):
        """Named values of a plugin element, plus its nested plugin children."""
        allowed = self.plugins(kind)[ptype]
        props, nested = {}, []
        for c in node.children:
            if c.tag in VALUE_TAGS:
                name = self.attr(c, "name", required=True)
                if name not in allowed:
                    raise self.err(f"{kind} '{ptype}' has no parameter '{name}'; supported: "
                                   f"{', '.join(sorted(allowed)) or 'none'}", c)
                props[name] = self.value(c)
            elif c.tag == "spectrum":
                name = self.attr(c, "name", required=True)
                if name not in allowed:
                    raise self.err(f"{kind} '{ptype}' has no parameter '{name}'; supported: "
                                   f"{', '.join(sorted(allowed)) or 'none'}", c)
                props[name] = self.spectrum(c)
            elif c.tag == "texture" or (c.tag == "ref" and "name" in c.attrib and self._is_texture_ref(c)):
                name = self.attr(c, "name", required=True)
                if name not in allowed:
                    raise self.err(f"{kind} '{ptype}' has no parameter '{name}'; supported: "
                                   f"{', '.join(sorted(allowed)) or 'none'}", c)
                reg = {"bsdf": BSDFS, "emitter": EMITTERS}.get(kind)
                if reg is None or not reg[ptype].param(name).texture:
                    raise self.err(f"{kind} '{ptype}': '{name}' cannot be a texture", c)
                props[name] = self.texture(c)
            elif c.tag in allow_children or c.tag == "ref":
                nested.append(c)
            else:
                raise self.err(f"unexpected <{c.tag}> inside <{node.tag} type=\"{ptype}\">", c)
        return props, nested

    @staticmethod
    def plugins(kind: str) -> dict:
        """type -> allowed value names; BSDFs come from the registry (nested bsdfs are children)."""
        if kind in REGISTERED:
            extra = REGISTERED[kind][1]
            return {n: {p.name for p in c.parameters if p.type != "bsdf"} | extra
                    for n, c in REGISTERED[kind][0].items()}
        return PLUGINS[kind]

    def plugin_type(self, node: Node, kind: str) -> str:
        t = self.attr(node, "type", required=True)
        if t not in self.plugins(kind):
            raise self.err(f"unsupported {kind} type '{t}'; supported: {', '.join(self.plugins(kind))}", node)
        return t

    # -- plugins -------------------------------------------------------------------------------
    def bsdf(self, node: Node):
        t = self.plugin_type(node, "bsdf")
        props, nested = self.properties(node, "bsdf", t, allow_children=("bsdf",))
        where, key = self.where(node), f"bsdf '{t}'"
        slots = [p.name for p in BSDFS[t].parameters if p.type == "bsdf"]
        if slots and len(nested) != len(slots):
            raise self.err(f"{t} needs exactly {len(slots)} nested <bsdf> or <ref>", node)
        if not slots and nested:
            raise self.err(f"bsdf '{t}' takes no nested bsdf", nested[0])
        for name, c in zip(slots, nested):
            props[name] = self.resolve_bsdf(c)
        return BSDFS.build(t, props, where, key)

    def _is_texture_ref(self, node: Node) -> bool:
        from ..textures import Texture
        return isinstance(self.ids.get(node.attrib.get("id")), Texture)

    def texture(self, node: Node):
        """A <texture> (bitmap, checkerboard) or a <ref> to one defined before."""
        from ..textures import Texture
        if node.tag == "ref":
            i = self.attr(node, "id", required=True)
            if not isinstance(self.ids.get(i), Texture):
                raise self.err(f"<ref id=\"{i}\"> does not name a texture defined before it", node)
            return self.ids[i]
        t = self.plugin_type(node, "texture")
        props, _ = self.properties(node, "texture", t)
        base = (node.file or self.path).parent
        return TEXTURES.build(t, props, self.where(node), f"texture '{t}'", base_dir=base) if t == "bitmap" \
            else TEXTURES.build(t, props, self.where(node), f"texture '{t}'")

    def resolve_bsdf(self, node: Node):
        if node.tag == "ref":
            i = self.attr(node, "id", required=True)
            if i not in self.ids or not hasattr(self.ids[i], "eval"):
                raise self.err(f"<ref id=\"{i}\"> does not name a bsdf defined before it", node)
            return self.ids[i]
        return self.bsdf(node)

    def emitter(self, node: Node, **context):
        """An emitter through the registry; a point light may be placed by to_world."""
        t = self.plugin_type(node, "emitter")
        props, _ = self.properties(node, "emitter", t)
        m = props.pop("to_world", None)
        names = {p.name for p in EMITTERS[t].parameters}
        if m is not None and "position" in names and "position" not in props:
            props["position"] = m[:3, 3].tolist()
        if m is not None and "direction" in names and "direction" not in props:
            props["direction"] = m[:3, 2].tolist()  # Mitsuba: the light travels along local +z
        if m is not None and "to_world" in names:
            props["to_world"] = m
        elif m is not None and not ({"position", "direction"} & names):
            raise self.err(f"emitter '{t}' takes no to_world", node)
        where, key = self.where(node), f"emitter '{t}'"
        if takes_base_dir(EMITTERS[t]):
            context = {**context, "base_dir": (node.file or self.path).parent}
        return t, EMITTERS.build(t, props, where, key, **context)

    def expand_includes(self, root: Node, chain: list):
        """The scene's children with every <include filename="..."/> replaced by the children of
        the included file's <scene> (paths relative to the including file; recursive)."""
        out = []
        for c in root.children:
            if c.tag != "include":
                out.append(c)
                continue
            f = Path(self.attr(c, "filename", required=True))
            f = (chain[-1].parent / f).resolve() if not f.is_absolute() else f
            if not f.is_file():
                raise self.err(f"included file not found: {f}", c)
            if f in chain:
                raise self.err(f"<include> cycle: {' -> '.join(str(x) for x in chain + [f])}", c)
            sub = parse_xml(f.read_text(), f)
            if sub.tag != "scene":
                raise ConfigError(f"root element must be <scene>, got <{sub.tag}>", f, line=sub.line)
            out.extend(self.expand_includes(sub, chain + [f]))
        return out

    def load(self) -> Scene:
        if not self.path.is_file():
            raise ConfigError("scene file not found", self.path)
        root = parse_xml(self.path.read_text(), self.path)
        if root.tag != "scene":
            raise self.err(f"root element must be <scene>, got <{root.tag}>", root)
        shapes, bsdfs, points = [], {}, []
        env = None
        camera, spp, integrator = None, 4, self.path_integrator({})  # Mitsuba's default: path
        for c in self.expand_includes(root, [self.path.resolve()]):
            if c.tag == "default":
                n = self.attr(c, "name", required=True)
                self.defaults[n] = c.attrib.get("value", "")
            elif c.tag == "integrator":
                integrator = self.integrator(c)
            elif c.tag == "sensor":
                camera, spp = self.sensor(c)
            elif c.tag == "bsdf":
                i = self.attr(c, "id")
                b = self.bsdf(c)
                name = i or f"bsdf_{len(bsdfs)}"
                bsdfs[name] = b
                if i:
                    self.ids[i] = b
            elif c.tag == "texture":
                tex = self.texture(c)
                if "id" in c.attrib:
                    self.ids[self.attr(c, "id")] = tex
            elif c.tag == "shape" and self.attr(c, "type", required=True) == "shapegroup":
                self.shapegroup(c, bsdfs)
            elif c.tag == "shape" and self.attr(c, "type") == "instance":
                shapes.extend(self.instance(c))
            elif c.tag == "shape":
                shapes.append(self.shape(c, bsdfs))
            elif c.tag == "emitter":
                if self.attr(c, "type", required=True) == "area":
                    raise self.err("an area emitter must be nested inside a <shape>", c)
                t = self.plugin_type(c, "emitter")
                is_env = EMITTERS[t].is_environment
                default_id = "environment" if is_env else f"{t}_{len(points)}"
                t, light = self.emitter(c, id=self.attr(c, "id", default_id))
                if is_env:
                    if env is not None:
                        raise self.err("only one environment emitter is supported", c)
                    env = light
                else:
                    points.append(light)
            else:
                raise self.err(f"unsupported element <{c.tag}> in <scene>; supported: default, include, "
                               "integrator, sensor, bsdf, texture, shape, emitter", c)
        if camera is None:
            raise ConfigError("scene has no <sensor>", self.path)
        if not shapes:
            raise ConfigError("scene has no <shape>", self.path)
        for s in shapes:
            if s.bsdf == "__default__" and "__default__" not in bsdfs:
                from ..bsdf import Lambertian
                bsdfs["__default__"] = Lambertian(0.5)  # Mitsuba's default BSDF
        est = integrator.get("estimator", {})
        if est.get("light") == "native" and not any(s.analytic and s.emitter is not None for s in shapes):
            integrator = {**integrator, "estimator": {**est, "light": "area"}}  # meshes only: the same thing
        return Scene(shapes, bsdfs, camera, points, env, integrator=integrator, spp=spp,
                     source=str(self.path), device=self.device)

    @staticmethod
    def path_integrator(props: dict) -> dict:
        """Mitsuba's `path`: MIS with the power heuristic, emitters sampled by area."""
        return {"type": "path", "max_depth": int(props.get("max_depth", -1)), "rr_depth": int(props.get("rr_depth", 5)),
                "rr": "throughput", "estimator": {"preset": "mis_power", "light": "native"}}

    def integrator(self, node: Node) -> dict:
        t = self.plugin_type(node, "integrator")
        props, _ = self.properties(node, "integrator", t)
        if t == "path":
            return self.path_integrator(props)
        n = int(props.get("shading_samples", 1))
        n_light, n_dir = int(props.get("emitter_samples", n)), int(props.get("bsdf_samples", n))
        if n_light < 0 or n_dir < 0 or n_light + n_dir == 0:
            raise ConfigError(f"integrator 'direct': emitter_samples = {n_light} and bsdf_samples = {n_dir}: "
                              "give counts >= 0, not both 0", self.path)
        if n_dir == 0:  # emitter sampling alone (Mitsuba: the one technique takes weight 1)
            est = {"preset": "light", "light": "native", "n_light": n_light}
        elif n_light == 0:  # BSDF sampling alone
            est = {"preset": "bsdf", "n_dir": n_dir}
        else:
            est = {"preset": "mis_power", "light": "native", "n_light": n_light, "n_dir": n_dir}
        return {"type": "direct", "estimator": est}

    def sensor(self, node: Node):
        t = self.plugin_type(node, "sensor")
        props, nested = self.properties(node, "sensor", t, allow_children=("film", "sampler"))
        width, height, spp = 768, 576, 4
        rfilter = FILTERS.build("gaussian")  # Mitsuba's default reconstruction filter
        for c in nested:
            if c.tag == "film":
                ft = self.plugin_type(c, "film")
                fp, fn = self.properties(c, "film", ft, allow_children=("rfilter",))
                width, height = int(fp.get("width", 768)), int(fp.get("height", 576))
                for r in fn:
                    if r.tag == "ref":
                        raise self.err("<ref> is not supported inside <film>; give the <rfilter>", r)
                    rt = self.plugin_type(r, "rfilter")
                    rp, _ = self.properties(r, "rfilter", rt)
                    rfilter = FILTERS.build(rt, rp, self.where(r), f"rfilter '{rt}'")
            elif c.tag == "sampler":
                st = self.plugin_type(c, "sampler")
                sp, _ = self.properties(c, "sampler", st)
                spp = int(sp.get("sample_count", 4))
            else:
                raise self.err(f"unexpected <{c.tag}> in sensor", c)
        fov = props.get("fov")
        if fov is None:
            raise self.err("perspective sensor needs a 'fov' (focal_length is not supported)", node)
        m = props.get("to_world", torch.eye(4, dtype=torch.float64))
        try:
            cam = PerspectiveCamera(m.double(), float(fov), props.get("fov_axis", "x"), width, height,
                                    float(props.get("near_clip", 1e-2)), float(props.get("far_clip", 1e4)),
                                    rfilter)
        except McRenderError as exc:
            raise self.err(str(exc), node) from None
        return cam, spp

    def shapegroup(self, node: Node, bsdfs: dict) -> None:
        """<shape type="shapegroup" id="..."> of shapes, placed by <shape type="instance">s."""
        i = self.attr(node, "id", required=True)
        group = []
        for c in node.children:
            if c.tag != "shape" or self.attr(c, "type", required=True) in ("shapegroup", "instance"):
                raise self.err(f"a shapegroup holds shapes only (no <{c.tag}>, no nested groups or instances)", c)
            group.append(self.shape(c, bsdfs))
        if not group:
            raise self.err(f"shapegroup '{i}' is empty", node)
        self.ids[i] = ("shapegroup", group)

    def instance(self, node: Node) -> list:
        """Copies of a shapegroup's shapes under the instance's to_world (instancing by copy:
        the same image as Mitsuba's instances, with the memory of the copies)."""
        refs = [c for c in node.children if c.tag == "ref"]
        others = [c for c in node.children if c.tag not in ("ref", "transform")]
        if len(refs) != 1 or others:
            raise self.err("an instance takes one <ref id=\"...\"/> to a shapegroup and a to_world", node)
        i = self.attr(refs[0], "id", required=True)
        g = self.ids.get(i)
        if not (isinstance(g, tuple) and g[0] == "shapegroup"):
            raise self.err(f"<ref id=\"{i}\"> does not name a shapegroup defined before it", refs[0])
        m = torch.eye(4, dtype=torch.float64)
        for c in node.children:
            if c.tag == "transform":
                if self.attr(c, "name", required=True) != "to_world":
                    raise self.err("an instance takes only the transform 'to_world'", c)
                m = self.transform(c)
        name = self.attr(node, "id") or f"instance_{node.line}"
        out = []
        for s in g[1]:
            mesh = s.mesh.transformed(m) if s.analytic else s.mesh.to(dtype=torch.float64).transformed(m)
            mesh.name = f"{name}.{s.name}"
            out.append(Shape(f"{name}.{s.name}", mesh, s.bsdf, s.emitter))
        return out

    def shape(self, node: Node, bsdfs: dict) -> Shape:
        t = self.plugin_type(node, "shape")
        props, nested = self.properties(node, "shape", t, allow_children=("bsdf", "emitter"))
        name = self.attr(node, "id") or f"{t}_{node.line}"
        where = self.where(node)
        own = {k: v for k, v in props.items() if k not in REGISTERED["shape"][1]}
        mesh = make_shape_mesh(t, own, (node.file or self.path).parent, where, f"shape '{name}'")
        bsdf_name, radiance = "__default__", None
        for c in nested:
            if c.tag == "emitter":
                if self.attr(c, "type", required=True) != "area":
                    raise self.err(f"emitter '{self.attr(c, 'type')}' cannot be attached to a shape; use 'area'", c)
                _, em = self.emitter(c, id=name)
                radiance = em.emission
            else:
                b = self.resolve_bsdf(c)
                key = self.attr(c, "id") if c.tag == "ref" else None
                if key is None:
                    key = f"{name}.bsdf"
                    bsdfs[key] = b
                bsdf_name = key
        if "to_world" in props:
            m = props.get("to_world", torch.eye(4, dtype=torch.float64))
            mesh = place_shape(mesh, t, m)
        if props.get("flip_normals", False):
            mesh = mesh.flipped()
        mesh.name = name
        return Shape(name, mesh, bsdf_name, radiance)


def load_mitsuba(path, params: Optional[dict] = None, device="cpu") -> Scene:
    """Load a Mitsuba 3 XML scene (see the module docstring for the subset)."""
    return MitsubaLoader(path, params, device).load()

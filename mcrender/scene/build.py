"""Turning checked descriptions into scene objects; shared by the YAML and Mitsuba XML loaders.

Each builder takes plain Python values plus `where` (file and key path, or file and line) so
that every error names the place at fault.
"""
from __future__ import annotations

from pathlib import Path

import torch

from ..bsdf import BSDFS
from ..errors import ConfigError, McRenderError
from ..geometry.mesh import load_mesh
from . import shapes as builtin

SHAPES = ("rectangle", "cube", "disk", "sphere", "mesh", "obj", "ply", "stl", "glb")


def make_bsdf(kind: str, p: dict, where, key=""):
    """kind + params -> BSDF through the registry (unknown kinds / params and bad ranges are
    errors naming `where` and `key`)."""
    return BSDFS.build(kind, p, where, key)


def make_shape_mesh(kind: str, p: dict, base_dir: Path, where, key=""):
    """The mesh of a shape description (before to_world)."""
    if kind == "rectangle":
        m = builtin.rectangle()
    elif kind == "cube":
        m = builtin.cube()
    elif kind == "disk":
        m = builtin.disk(int(p.get("segments", 64)))
    elif kind == "sphere":
        r = float(p.get("radius", 1.0))
        if r <= 0:
            raise ConfigError(f"sphere radius must be > 0, got {r}", where, key)
        m = builtin.sphere(int(p.get("subdivisions", 4)), p.get("center", (0.0, 0.0, 0.0)), r)
    elif kind in ("mesh", "obj", "ply", "stl", "glb"):
        fn = p.get("filename") or p.get("file")
        if fn is None:
            raise ConfigError(f"shape '{kind}' needs a file name", where, key)
        path = (base_dir / fn) if not Path(fn).is_absolute() else Path(fn)
        if not path.is_file():
            raise ConfigError(f"mesh file not found: {path}", where, key)
        try:
            m = load_mesh(path, face_normals=bool(p.get("face_normals", False)))
        except McRenderError as exc:
            raise ConfigError(str(exc), where, key) from None
    else:
        raise ConfigError(f"unknown shape type {kind!r}; supported: {', '.join(SHAPES)}", where, key)
    if p.get("face_normals") and m.normals is not None:
        m.normals = None
    return m


def check_rgb(v, where, key, lo=0.0):
    try:
        t = torch.as_tensor(v, dtype=torch.float32)
    except (TypeError, ValueError):
        raise ConfigError(f"expected a number or an RGB triple, got {v!r}", where, key) from None
    if t.numel() == 1:
        t = t.reshape(1).expand(3).clone()
    if t.shape != (3,):
        raise ConfigError(f"expected a number or 3 values, got {t.numel()}", where, key)
    if not bool(torch.isfinite(t).all()):
        raise ConfigError(f"values must be finite, got {t.tolist()}", where, key)
    if lo is not None and bool((t < lo).any()):
        raise ConfigError(f"values must be >= {lo}, got {t.tolist()}", where, key)
    return t


ORIENTED_IN_MITSUBA = ("rectangle", "disk", "sphere", "cube")


def place_shape(mesh, kind: str, to_world: torch.Tensor):
    """Apply to_world like Mitsuba 3 (checked against it): mesh files (obj, ply, ...) keep their
    winding, so a mirroring transform flips their normals; the built-in rectangle, disk, sphere
    and cube keep their orientation (the normal is transformed as a normal). Our versions of
    those four re-wind their faces under a mirroring transform to match."""
    m = mesh.transformed(to_world.to(mesh.vertices.dtype))
    if kind in ORIENTED_IN_MITSUBA and float(torch.det(to_world[:3, :3].double())) < 0:
        from ..geometry.mesh import Mesh
        m = Mesh(m.vertices, m.faces[:, [0, 2, 1]], m.normals, m.uvs, m.name)
    return m

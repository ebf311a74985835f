"""Turning checked descriptions into scene objects; shared by the YAML and Mitsuba XML loaders.

Each builder takes plain Python values plus `where` (file and key path, or file and line) so
that every error names the place at fault.
"""
from __future__ import annotations

from pathlib import Path

import torch

from .. import bsdf, lights  # noqa: F401  (register the built-in materials and emitters)
from ..errors import ConfigError
from ..registry import BSDFS, SHAPES
from . import shapes  # noqa: F401  (registers the built-in shapes)


def make_bsdf(kind: str, p: dict, where, key=""):
    """kind + params -> BSDF through the registry (unknown kinds / params and bad ranges are
    errors naming `where` and `key`)."""
    return BSDFS.build(kind, p, where, key)


def make_shape_mesh(kind: str, p: dict, base_dir: Path, where, key=""):
    """The mesh of a shape description (before to_world), through the shape registry."""
    return SHAPES.build(kind, p, where, key, base_dir=base_dir)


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

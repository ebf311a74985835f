"""Turning checked descriptions into scene objects; shared by the YAML and Mitsuba XML loaders.

Each builder takes plain Python values plus `where` (file and key path, or file and line) so
that every error names the place at fault.
"""
from __future__ import annotations

from pathlib import Path

import torch

from .. import bsdf, lights  # noqa: F401  (register the built-in materials and emitters)
from ..registry import SHAPES
from . import shapes  # noqa: F401  (registers the built-in shapes)


def make_shape_mesh(kind: str, p: dict, base_dir: Path, where, key=""):
    """The mesh of a shape description (before to_world), through the shape registry."""
    return SHAPES.build(kind, p, where, key, base_dir=base_dir)


def place_shape(mesh, kind: str, to_world: torch.Tensor):
    """Apply to_world like Mitsuba 3 (checked against it): mesh files (obj, ply, ...) keep their
    winding, so a mirroring transform flips their normals; the built-in rectangle, disk, sphere
    and cube keep their orientation (the normal is transformed as a normal): shape plugins say
    which with `keeps_orientation`, and re-wind their faces under a mirroring transform.
    The result is float64: the scene rounds it to float32 in its render frame (see Scene)."""
    from ..geometry.mesh import Mesh
    from ..geometry.sphere import AnalyticSphere
    if isinstance(mesh, AnalyticSphere):
        return mesh.transformed(to_world)
    m = mesh.to(dtype=torch.float64).transformed(to_world.double())
    if SHAPES[kind].keeps_orientation and float(torch.det(to_world[:3, :3].double())) < 0:
        m = Mesh(m.vertices, m.faces[:, [0, 2, 1]], m.normals, m.uvs, m.name)
    return m

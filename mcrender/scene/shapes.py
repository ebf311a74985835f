"""Built-in shapes with Mitsuba 3's conventions (before to_world):
rectangle [-1, 1]² in z = 0 with normal +z; cube [-1, 1]³ (flat faces, outward normals);
disk of radius 1 in z = 0 with normal +z; sphere of radius 1 at the origin.
Spheres are analytic (mcrender.geometry.sphere), or icospheres with smooth vertex normals
(`tessellate: true`); disks are tessellated (Mitsuba intersects them analytically): a polygon
with `segments` sides.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from ..errors import McRenderError
from ..geometry.mesh import Mesh, load_mesh
from ..registry import SHAPES, Param, Plugin


def _mesh(v, f, n=None, uv=None, name="shape", dtype=torch.float32):
    t = lambda x: None if x is None else torch.as_tensor(np.asarray(x), dtype=dtype)  # noqa: E731
    return Mesh(t(v), torch.as_tensor(np.asarray(f), dtype=torch.long), t(n), t(uv), name)


def rectangle(name="rectangle") -> Mesh:
    v = [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]
    uv = [[0, 0], [1, 0], [1, 1], [0, 1]]
    return _mesh(v, [[0, 1, 2], [2, 3, 0]], None, uv, name)


# Texture coordinates of the cube's faces, Mitsuba's layout, as functions of the corner (x, y, z)
# per (axis, sign) of the face normal
_CUBE_UV = {(0, 1.0): lambda x, y, z: ((y + 1) / 2, (1 - z) / 2), (0, -1.0): lambda x, y, z: ((y + 1) / 2, (z + 1) / 2),
            (1, 1.0): lambda x, y, z: ((1 - x) / 2, (1 - z) / 2), (1, -1.0): lambda x, y, z: ((z + 1) / 2, (x + 1) / 2),
            (2, 1.0): lambda x, y, z: ((y + 1) / 2, (x + 1) / 2), (2, -1.0): lambda x, y, z: ((1 - y) / 2, (x + 1) / 2)}


def cube(name="cube") -> Mesh:
    verts, faces, uvs = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            a, b = (axis + 1) % 3, (axis + 2) % 3
            base = len(verts)
            for (x, y) in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis], p[a], p[b] = sign, x, y
                verts.append(p)
                uvs.append(_CUBE_UV[(axis, sign)](*p))
            # winding so that the geometric normal points along n
            if sign > 0:
                faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
            else:
                faces += [[base, base + 2, base + 1], [base, base + 3, base + 2]]
    return _mesh(verts, faces, None, uvs, name)


def disk(segments: int = 64, name="disk") -> Mesh:
    ang = np.arange(segments) * 2 * math.pi / segments
    v = np.concatenate([[[0.0, 0.0, 0.0]], np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], -1)])
    f = [[0, 1 + i, 1 + (i + 1) % segments] for i in range(segments)]
    return _mesh(v, f, None, None, name)


def sphere(subdivisions: int = 4, center=(0.0, 0.0, 0.0), radius: float = 1.0, name="sphere") -> Mesh:
    import trimesh
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = np.asarray(m.vertices)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return _mesh(v * radius + np.asarray(center), np.asarray(m.faces), v, None, name)




# -- the shape plugins: parameters specific to each kind (placement, material and emitter are
# common to every shape and handled by the loaders) ----------------------------------------------
class _Fixed(Plugin):
    """A built-in shape without parameters of its own."""

    keeps_orientation = True  # Mitsuba transforms its normal as a normal (see place_shape)

    mesh = None  # the function building it

    @classmethod
    def from_params(cls, p, base_dir=None) -> Mesh:
        return cls.mesh()


@SHAPES.register
class Rectangle(_Fixed):
    """[-1, 1]² in z = 0 with normal +z."""

    name, mesh = "rectangle", staticmethod(rectangle)


@SHAPES.register
class Cube(_Fixed):
    """[-1, 1]³ with flat faces and outward normals."""

    name, mesh = "cube", staticmethod(cube)


@SHAPES.register
class Disk(Plugin):
    """The unit disk in z = 0 with normal +z (a polygon: Mitsuba's disk is analytic)."""

    name = "disk"
    keeps_orientation = True
    parameters = (Param("segments", "int", 64, 3, None, doc="polygon sides"),)

    @classmethod
    def from_params(cls, p, base_dir=None) -> Mesh:
        return disk(p["segments"])


@SHAPES.register
class Sphere(Plugin):
    """A sphere: analytic (ray-sphere intersection, exact area, emitters sampled by the cone
    they subtend), as Mitsuba's; or an icosphere with smooth normals (`tessellate`)."""

    name = "sphere"
    keeps_orientation = True
    parameters = (Param("center", "point", (0.0, 0.0, 0.0)),
                  Param("radius", "float", 1.0, 1e-30, None),
                  Param("tessellate", "bool", False, doc="an icosphere instead of the analytic sphere"),
                  Param("subdivisions", "int", None, 0, 8, doc="icosphere subdivisions (tessellate: true; 4)"))

    @classmethod
    def from_params(cls, p, base_dir=None):
        c = Param("center", "point").tensor(p["center"], "sphere")
        if not p["tessellate"]:
            if p["subdivisions"] is not None:
                raise McRenderError("sphere: 'subdivisions' needs 'tessellate: true' (the sphere is analytic)")
            from ..geometry.sphere import AnalyticSphere
            return AnalyticSphere(c.double(), float(p["radius"]))
        return sphere(4 if p["subdivisions"] is None else p["subdivisions"], c.tolist(), float(p["radius"]))


class MeshFile(Plugin):
    """A triangle mesh file (OBJ, PLY, STL, GLB via trimesh); vertex normals are kept."""

    name = "mesh"
    keeps_orientation = False  # a mesh file keeps its winding: a mirroring transform flips it
    parameters = (Param("filename", "str", doc="path, relative to the scene file"),
                  Param("face_normals", "bool", False, doc="ignore the file's vertex normals"))

    @classmethod
    def from_params(cls, p, base_dir=None) -> Mesh:
        fn = Path(p["filename"])
        path = fn if fn.is_absolute() or base_dir is None else Path(base_dir) / fn
        if not path.is_file():
            raise McRenderError(f"mesh file not found: {path}")
        m = load_mesh(path, dtype=torch.float64, face_normals=p["face_normals"])  # world placement in float64
        if p["face_normals"]:
            m.normals = None
        return m


for _kind in ("mesh", "obj", "ply", "stl", "glb"):
    SHAPES.register(MeshFile, name=_kind)

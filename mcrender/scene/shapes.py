"""Built-in shapes with Mitsuba 3's conventions (before to_world):
rectangle [-1, 1]² in z = 0 with normal +z; cube [-1, 1]³ (flat faces, outward normals);
disk of radius 1 in z = 0 with normal +z; sphere of radius 1 at the origin.
Disks and spheres are tessellated (Mitsuba intersects them analytically): the disk is a
polygon with `segments` sides, the sphere an icosphere with smooth vertex normals.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..geometry.mesh import Mesh


def _mesh(v, f, n=None, uv=None, name="shape", dtype=torch.float32):
    t = lambda x: None if x is None else torch.as_tensor(np.asarray(x), dtype=dtype)  # noqa: E731
    return Mesh(t(v), torch.as_tensor(np.asarray(f), dtype=torch.long), t(n), t(uv), name)


def rectangle(name="rectangle") -> Mesh:
    v = [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]
    uv = [[0, 0], [1, 0], [1, 1], [0, 1]]
    return _mesh(v, [[0, 1, 2], [2, 3, 0]], None, uv, name)


def cube(name="cube") -> Mesh:
    verts, faces = [], []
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
            # winding so that the geometric normal points along n
            if sign > 0:
                faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
            else:
                faces += [[base, base + 2, base + 1], [base, base + 3, base + 2]]
    return _mesh(verts, faces, None, None, name)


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


BUILTIN = {"rectangle": rectangle, "cube": cube, "disk": disk, "sphere": sphere}

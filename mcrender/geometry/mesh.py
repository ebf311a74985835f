"""Triangle meshes as tensors, and their loading with trimesh."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch
from torch import Tensor

from ..errors import MeshError


@dataclass
class Mesh:
    """A triangle mesh.

    vertices: (V, 3) float, faces: (F, 3) int64, normals: optional (V, 3), uvs: optional (V, 2).
    `vertices` may require grad (a differentiable scene parameter).
    """

    vertices: Tensor
    faces: Tensor
    normals: Optional[Tensor] = None
    uvs: Optional[Tensor] = None
    name: str = "mesh"

    def __post_init__(self):
        validate(self.vertices, self.faces, self.name)

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    def transformed(self, matrix: Tensor) -> "Mesh":
        """Apply a 4x4 to_world matrix (normals by the inverse transpose)."""
        m = torch.as_tensor(matrix, dtype=self.vertices.dtype, device=self.vertices.device)
        v = self.vertices @ m[:3, :3].T + m[:3, 3]
        n = None
        if self.normals is not None:
            n = self.normals @ torch.linalg.inv(m[:3, :3])
            n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-20)
        return Mesh(v, self.faces, n, self.uvs, self.name)

    def flipped(self) -> "Mesh":
        n = -self.normals if self.normals is not None else None
        return Mesh(self.vertices, self.faces[:, [0, 2, 1]], n, self.uvs, self.name)

    def to(self, device=None, dtype=None) -> "Mesh":
        """The mesh on `device` and/or with float `dtype` (vertices, normals, uvs)."""
        f = lambda x: None if x is None else x.to(device=device, dtype=dtype)  # noqa: E731
        return Mesh(f(self.vertices), self.faces.to(device), f(self.normals), f(self.uvs), self.name)

    def face_areas(self) -> Tensor:
        v = self.vertices[self.faces]
        return 0.5 * torch.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], dim=-1).norm(dim=-1)


def validate(vertices: Tensor, faces: Tensor, name: str = "mesh") -> None:
    if vertices.ndim != 2 or vertices.shape[-1] != 3:
        raise MeshError(f"{name}: vertices must have shape (V, 3), got {tuple(vertices.shape)}")
    if faces.ndim != 2 or faces.shape[-1] != 3:
        raise MeshError(f"{name}: faces must have shape (F, 3), got {tuple(faces.shape)}")
    if faces.shape[0] == 0 or vertices.shape[0] == 0:
        raise MeshError(f"{name}: mesh is empty (no faces or no vertices)")
    if not bool(torch.isfinite(vertices.detach()).all()):
        raise MeshError(f"{name}: vertices contain NaN or Inf")
    if int(faces.min()) < 0 or int(faces.max()) >= vertices.shape[0]:
        raise MeshError(f"{name}: face index out of range [0, {vertices.shape[0] - 1}] "
                        f"(found {int(faces.min())}..{int(faces.max())})")


def load_mesh(path, dtype=torch.float32, device="cpu", face_normals: bool = False,
              name: Optional[str] = None) -> Mesh:
    """Load an OBJ / PLY / STL / GLB file with trimesh into a `Mesh` (no re-processing).

    face_normals=True drops vertex normals (flat shading, Mitsuba's `face_normals`).
    """
    import trimesh

    path = Path(path)
    name = name or path.name
    if not path.is_file():
        raise MeshError(f"{path}: mesh file not found")
    try:
        tm = trimesh.load(str(path), process=False)
        if isinstance(tm, trimesh.Scene):  # GLB and friends: bake node transforms, concatenate
            tm = tm.to_geometry() if hasattr(tm, "to_geometry") else tm.dump(concatenate=True)
    except Exception as exc:  # trimesh raises many types
        raise MeshError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})") from exc
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise MeshError(f"{path}: file contains no triangles")
    v = torch.as_tensor(np.asarray(tm.vertices, dtype=np.float64), dtype=dtype, device=device)
    f = torch.as_tensor(np.asarray(tm.faces, dtype=np.int64), device=device)
    normals = uvs = None
    # normals given by the file live in trimesh's cache; computed ones would not be the file's
    cache = getattr(getattr(tm, "_cache", None), "cache", {})
    if not face_normals and "vertex_normals" in cache:
        normals = torch.as_tensor(np.array(tm.vertex_normals), dtype=dtype, device=device)
    vis = getattr(tm, "visual", None)
    uv = getattr(vis, "uv", None)
    if uv is not None and len(uv) == len(tm.vertices):
        uvs = torch.as_tensor(np.array(uv), dtype=dtype, device=device)
        if path.suffix.lower() == ".obj":  # Mitsuba's convention: OBJ's v runs upwards, images downwards
            uvs = torch.stack([uvs[:, 0], 1 - uvs[:, 1]], -1)
    try:
        return Mesh(v, f, normals, uvs, name=str(path))
    except MeshError as exc:
        raise MeshError(f"{path}: {exc}") from None


@dataclass
class TriangleSoup:
    """All scene triangles concatenated.

    v0, v1, v2: (F, 3) vertex positions (differentiable), n0..n2: optional (F, 3) vertex normals,
    uv0..uv2: optional (F, 2), shape_id: (F,) int64.
    """

    v0: Tensor
    v1: Tensor
    v2: Tensor
    shape_id: Tensor
    normals: Optional[Tensor] = None  # (F, 3, 3) or None
    uvs: Optional[Tensor] = None  # (F, 3, 2) or None
    has_normals: Optional[Tensor] = None  # (F,) bool

    def __len__(self):
        return int(self.v0.shape[0])

    @staticmethod
    def from_meshes(meshes: Sequence[Mesh], shape_ids: Optional[Sequence[int]] = None, device=None) -> "TriangleSoup":
        """shape_ids: the shape index of each mesh (default 0, 1, ...); no meshes: an empty soup."""
        if not meshes:
            z = torch.zeros(0, 3, device=device)
            return TriangleSoup(z, z.clone(), z.clone(), torch.zeros(0, dtype=torch.long, device=device))
        shape_ids = list(range(len(meshes))) if shape_ids is None else list(shape_ids)
        tris = [m.vertices[m.faces] for m in meshes]
        tri = torch.cat(tris, 0)
        ids = torch.cat([torch.full((m.num_faces,), i, dtype=torch.long, device=tri.device)
                         for i, m in zip(shape_ids, meshes)])
        normals = uvs = has_n = None
        if any(m.normals is not None for m in meshes):
            normals = torch.cat([m.normals[m.faces] if m.normals is not None
                                 else torch.zeros_like(t) for m, t in zip(meshes, tris)], 0)
            has_n = torch.cat([torch.full((m.num_faces,), m.normals is not None,
                                          device=tri.device) for m in meshes])
        if any(m.uvs is not None for m in meshes):
            # a mesh without texture coordinates gets the barycentric ones, (u, v) = (b1, b2), as
            # when no mesh has any (and as in Mitsuba)
            bary = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=tri.dtype, device=tri.device)
            uvs = torch.cat([m.uvs[m.faces] if m.uvs is not None else bary.expand(m.num_faces, 3, 2)
                             for m in meshes], 0)
        return TriangleSoup(tri[:, 0], tri[:, 1], tri[:, 2], ids, normals, uvs, has_n)

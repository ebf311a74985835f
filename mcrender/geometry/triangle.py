"""Ray-triangle intersection.

`watertight` is the non-differentiable test used for traversal (Woop, Benthin, Wald 2013):
rays are sheared so they point along +z, and the 2D edge functions decide the hit exactly, so a
ray through a shared edge or vertex of a closed mesh is counted by at least one triangle.
`moller_trumbore` is the differentiable re-evaluation of (t, u, v) for a known triangle.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..vecmath import dot


def ray_shear(d: Tensor):
    """Per-ray axis permutation and shear constants of the watertight test.

    d: (N, 3). Returns perm (N, 3) long (kx, ky, kz) and Sx, Sy, Sz (N,).
    """
    kz = d.abs().argmax(-1)
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    dz = d.gather(-1, kz[:, None])[:, 0]
    swap = dz < 0  # keep the triangle's winding
    kx, ky = torch.where(swap, ky, kx), torch.where(swap, kx, ky)
    perm = torch.stack([kx, ky, kz], -1)
    dp = d.gather(-1, perm)
    sz = 1.0 / dp[:, 2]
    return perm, dp[:, 0] * sz, dp[:, 1] * sz, sz


def _edge_functions(A, B, C, Sx, Sy):
    """2D edge functions of the sheared triangle; A, B, C: (x, y, z) triples of tensors."""
    Ax = A[0] - Sx * A[2]
    Ay = A[1] - Sy * A[2]
    Bx = B[0] - Sx * B[2]
    By = B[1] - Sy * B[2]
    Cx = C[0] - Sx * C[2]
    Cy = C[1] - Sy * C[2]
    U = Cx * By - Cy * Bx
    V = Ax * Cy - Ay * Cx
    W = Bx * Ay - By * Ax
    return U, V, W


def _sheared(o, perm, v0, v1, v2):
    """Triangle vertices relative to the ray origin, axes permuted to (kx, ky, kz), as triples."""
    a, b, c = v0 - o, v1 - o, v2 - o
    perm = perm.expand(a.shape)  # gather does not broadcast
    return a.gather(-1, perm).unbind(-1), b.gather(-1, perm).unbind(-1), c.gather(-1, perm).unbind(-1)


def _decide(A, B, C, U, V, W, Sz, tmin, tmax):
    """Hit decision from the edge functions, then t and barycentrics."""
    miss = ((U < 0) | (V < 0) | (W < 0)) & ((U > 0) | (V > 0) | (W > 0))
    det = U + V + W
    miss = miss | (det == 0)
    T = U * (Sz * A[2]) + V * (Sz * B[2]) + W * (Sz * C[2])
    det_safe = torch.where(det == 0, torch.ones_like(det), det)
    t = T / det_safe
    hit = ~miss & (t >= tmin) & (t <= tmax)
    t = torch.where(hit, t, torch.full_like(t, float("inf")))
    return hit, t, V / det_safe, W / det_safe


def watertight(o: Tensor, perm: Tensor, Sx: Tensor, Sy: Tensor, Sz: Tensor,
               v0: Tensor, v1: Tensor, v2: Tensor, tmin: Tensor, tmax: Tensor):
    """Watertight ray-triangle test, broadcast over leading dims.

    o, perm: (..., 3); Sx, Sy, Sz, tmin, tmax: (...); v0, v1, v2: (..., 3).
    Returns (hit (...) bool, t, u, v) with t = inf where there is no hit.
    """
    A, B, C = _sheared(o, perm, v0, v1, v2)
    U, V, W = _edge_functions(A, B, C, Sx, Sy)
    if bool(((U == 0) | (V == 0) | (W == 0)).any()):
        U, V, W = exact_on_edges(A, B, C, Sx, Sy, U, V, W)
    return _decide(A, B, C, U, V, W, Sz, tmin, tmax)


def exact_on_edges(A, B, C, Sx, Sy, U, V, W):
    """Where an edge function rounds to exactly zero, all three are recomputed in double
    precision, as in the paper (branch-free, so it also fuses inside compiled kernels)."""
    on_edge = (U == 0) | (V == 0) | (W == 0)
    A, B, C = ([x.double() for x in X] for X in (A, B, C))
    U64, V64, W64 = _edge_functions(A, B, C, Sx.double(), Sy.double())
    return (torch.where(on_edge, U64.to(U.dtype), U), torch.where(on_edge, V64.to(V.dtype), V),
            torch.where(on_edge, W64.to(W.dtype), W))


def safe_inv(d: Tensor) -> Tensor:
    """1 / d with components below 1e-20 in magnitude replaced by ±1e-20 (slab tests)."""
    tiny = 1e-20
    return 1.0 / torch.where(d.abs() < tiny, torch.where(d < 0, -tiny, tiny) + 0 * d, d)


def moller_trumbore(o: Tensor, d: Tensor, v0: Tensor, v1: Tensor, v2: Tensor):
    """Differentiable (t, u, v) of the ray with the plane of the triangle, (N, 3) inputs.

    Used to re-evaluate a known hit with autograd; degenerate triangles give t = 0 safely.
    """
    e1 = v1 - v0
    e2 = v2 - v0
    pv = torch.cross(d, e2, dim=-1)
    det = dot(e1, pv)
    det = torch.where(det.abs() < 1e-30, torch.full_like(det, 1e-30), det)
    inv = 1.0 / det
    tv = o - v0
    u = dot(tv, pv) * inv
    qv = torch.cross(tv, e1, dim=-1)
    v = dot(d, qv) * inv
    t = dot(e2, qv) * inv
    return t, u, v

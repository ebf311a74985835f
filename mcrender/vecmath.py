"""Row-wise vector operations on (N, 3) batches, written for the CPU kernels torch has.

Advanced indexing and reductions over a last dimension of size 3 take TensorIterator's slow
paths on the CPU; these forms do the same arithmetic several times faster (see
benchmarks/render_vs_mitsuba.py for what they buy in a render).
"""
from __future__ import annotations

import torch
from torch import Tensor

from . import gather_native


def take(x: Tensor, idx) -> Tensor:
    """Rows idx of x: x[idx] for a 1-D integer index tensor, as index_select (a plain row copy,
    4-8x faster than advanced indexing on the CPU; differentiable the same way).

    Example:
        >>> take(torch.eye(3), torch.tensor([2, 0]))
        tensor([[0., 0., 1.],
                [1., 0., 0.]])
    """
    if torch.is_tensor(idx) and idx.ndim == 1 and idx.dtype in (torch.int64, torch.int32):
        if gather_native.usable(x, idx):  # (a native row copy on the CPU, the same bits)
            return gather_native.rows(x, idx)
        return x.index_select(0, idx)
    return x[idx]


def put(dst: Tensor, idx: Tensor, src: Tensor) -> Tensor:
    """dst[idx] = src for a 1-D int64 idx, in place, returned (index_copy_; on the CPU one native
    row copy: gather_native.put_rows; differentiable through index_copy_ otherwise).

    Example:
        >>> put(torch.zeros(3, 2), torch.tensor([1]), torch.ones(1, 2))
        tensor([[0., 0.],
                [1., 1.],
                [0., 0.]])
    """
    return gather_native.put_rows(dst, idx, src)


def add_rows(dst: Tensor, idx: Tensor, src: Tensor) -> Tensor:
    """dst.index_add(0, idx, src) for idx without repeats (rows_where's): the same bits (one
    addition per row). Without an autograd graph on the CPU as a native gather, an add and a
    native put, into dst itself (so dst must be the caller's own): torch's index_add runs on
    one thread (Veach scene, 2^18 rows of 3 floats: 1.2 ms).

    Example:
        >>> add_rows(torch.zeros(3), torch.tensor([0, 2]), torch.tensor([1., 2.]))
        tensor([1., 0., 2.])
    """
    if dst.requires_grad or src.requires_grad or dst.device.type != "cpu" or not gather_native.usable(dst, idx):
        return dst.index_add(0, idx, src)
    return put(dst, idx, take(dst, idx) + src)


def rows_where(mask: Tensor) -> Tensor:
    """The indices of the True rows of a 1-D bool mask, ascending: mask.nonzero()[:, 0] (on the
    CPU two native passes on torch's threads, a count and a fill: for 2^18 rows 45-90 us,
    several times torch's speed; see gather_native.nonzero_rows).

    Example:
        >>> rows_where(torch.tensor([True, False, True]))
        tensor([0, 2])
    """
    return gather_native.nonzero_rows(mask)


def count_rows(mask: Tensor):
    """The number of True rows of a 1-D bool mask: an int where the native count pass runs (on
    the CPU, see gather_native.count_rows), torch.count_nonzero's 0-d tensor elsewhere (no
    host-device sync on an accelerator).

    Example:
        >>> int(count_rows(torch.tensor([True, False, True])))
        2
    """
    return gather_native.count_rows(mask)


def nonfinite_rows(x: Tensor) -> Tensor:
    """(N,) bool: the rows of x (N, C, ...) that hold a NaN or an infinity ((N,) or 0-d x: its
    entries).

    (Eager on the CPU, contiguous float32 or float64 of at least gather_native.MIN_BYTES: one
    native pass over the bits, `gather_native.nonfinite_rows`. Else, up to 4 columns, eager:
    the columns of x · 0 summed, ±0 where every entry is finite and
    NaN where one is a NaN or an infinity, and compared with 0: 5 passes over (N,) where
    testing each column with isfinite took 11 (its own 3 each, and the ands), 2.7x faster on
    the CPU. `~isfinite(x).all(-1)` reduces a last dimension of 3 on torch's slow path. Inside
    a fused stage: the column-wise isfinite form, which inductor fuses, so that no rewrite of
    x · 0 can drop a NaN.)

    Example:
        >>> nonfinite_rows(torch.tensor([[1.0, 2, 3], [0, float("nan"), 1]]))
        tensor([False,  True])
    """
    if x.ndim <= 1:
        return ~torch.isfinite(x)
    x = x.flatten(1)
    fast = gather_native.nonfinite_rows(x.detach())
    if fast is not None:
        return fast
    C = x.shape[1]
    if C == 0 or C > 4:
        return ~torch.isfinite(x).all(-1)
    if torch.compiler.is_compiling() or not x.is_floating_point():
        ok = torch.isfinite(x[:, 0])
        for j in range(1, C):
            ok = ok & torch.isfinite(x[:, j])
        return ~ok
    z = x.detach() * 0
    s = z[:, 0]
    for j in range(1, C):
        s = s + z[:, j]
    return s != 0


def dot(a: Tensor, b: Tensor, keepdim: bool = False) -> Tensor:
    """Row-wise dot product of (N, C) batches: (N,), or (N, 1) with keepdim; differentiable.
    (For C = 3, the usual case, three multiply-adds over the columns: about twice as fast as
    torch.linalg.vecdot on the CPU, which reduces a last dimension of 3 poorly.)

    Example:
        >>> dot(torch.tensor([[1., 2., 3.]]), torch.tensor([[1., 0., 1.]]))
        tensor([4.])
    """
    if a.dtype != b.dtype:  # (vecdot does not promote; (a * b).sum(-1) did)
        t = torch.result_type(a, b)
        a, b = a.to(t), b.to(t)
    if a.shape[-1] == 3 and b.shape[-1] == 3 and a.is_floating_point():
        r = torch.addcmul(torch.addcmul(a[..., 0] * b[..., 0], a[..., 1], b[..., 1]), a[..., 2], b[..., 2])
    else:
        r = torch.linalg.vecdot(a, b)
    return r.unsqueeze(-1) if keepdim else r


def matmul_small(v: Tensor, m: Tensor) -> Tensor:
    """v (N, K) @ m (K, C) or (K,) for a small K (a rotation, a colour's weights), differentiable.
    Inside a fused stage written out as K multiply-adds over the columns of v: inductor lowers a
    matmul to an external BLAS call on the CPU, which cuts the stage's loop in two around a
    buffer, and BLAS multiplies (N, 3) by (3, 3) slowly (the camera stage's sgemm was 2% of a
    Veach render); eager, torch's matmul.

    Example:
        >>> matmul_small(torch.tensor([[1., 2.]]), torch.tensor([[1., 0.], [0., 3.]]))
        tensor([[1., 6.]])
    """
    if not torch.compiler.is_compiling():
        return v @ m
    col = (lambda k: v[:, k]) if m.ndim == 1 else (lambda k: v[:, k:k + 1])
    r = col(0) * m[0]
    for k in range(1, m.shape[0]):
        r = r + col(k) * m[k]
    return r


def cross(a: Tensor, b: Tensor) -> Tensor:
    """Row-wise cross product of (N, 3) batches, (N, 3); differentiable.
    (Inside a fused stage written out by components: inductor lowers torch.cross to gathers at
    (i + 1) % 3 and (i + 2) % 3 along the last dimension, which its CPU code assembles element
    by element in a buffer; eager, torch.cross's own kernel.)

    Example:
        >>> cross(torch.tensor([[1., 0., 0.]]), torch.tensor([[0., 1., 0.]]))
        tensor([[0., 0., 1.]])
    """
    if not torch.compiler.is_compiling():
        return torch.cross(a, b, dim=-1)
    a0, a1, a2 = a.unbind(-1)
    b0, b1, b2 = b.unbind(-1)
    return torch.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)

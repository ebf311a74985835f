"""Rows of a CPU tensor gathered by one native loop (see mcrender.native): `vecmath.take`'s fast
path for the path tracer's compaction (every live path's state gathered at each depth).

Why: torch's CPU `index_select` copies a (N, 3) float32 row in ~2.1 ns (measured here: 495 µs
for 236K of 262K rows, against 143 µs to copy the whole tensor); the loop copies each row with a
fixed-size memcpy, on torch's OpenMP threads. The result is the same bits; an index out of range
raises IndexError, as index_select does.

    MCRENDER_GATHER_NATIVE=0    torch's index_select everywhere
"""
from __future__ import annotations

import ctypes
from typing import Optional

import torch
from torch import Tensor

from .native import load_loop

_SOURCE = r"""
#include <stdint.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#endif
#define ROW(B) memcpy(dst + (B) * i, src + (B) * j, (B))
/* dst[i] = src[idx[i]] for rows of rb bytes; rows whose index is outside [0, rows) are left
   unwritten and counted (the caller raises) */
int64_t mc_gather(const char* src, int64_t rows, const int64_t* idx, int64_t n, int64_t rb, char* dst,
                  int nthreads) {
  int64_t bad = 0;
#pragma omp parallel for schedule(static) num_threads(nthreads) reduction(+:bad)
  for (int64_t i = 0; i < n; ++i) {
    const int64_t j = idx[i];
    if ((uint64_t)j >= (uint64_t)rows) { ++bad; continue; }
    switch (rb) {  /* (fixed sizes: the copy is a few moves) */
      case 1: ROW(1); break;
      case 4: ROW(4); break;
      case 8: ROW(8); break;
      case 12: ROW(12); break;
      case 16: ROW(16); break;
      case 24: ROW(24); break;
      case 36: ROW(36); break;
      default: memcpy(dst + rb * i, src + rb * j, rb);
    }
  }
  return bad;
}

/* dst[idx[i]] = src[i] for rows of rb bytes (index_copy_: where idx repeats a row, which copy
   lands is not defined); indices outside [0, rows) are skipped and counted (the caller raises) */
int64_t mc_put(char* dst, int64_t rows, const int64_t* idx, int64_t n, int64_t rb, const char* src,
               int nthreads) {
  int64_t bad = 0;
#pragma omp parallel for schedule(static) num_threads(nthreads) reduction(+:bad)
  for (int64_t i = 0; i < n; ++i) {
    const int64_t j = idx[i];
    if ((uint64_t)j >= (uint64_t)rows) { ++bad; continue; }
    switch (rb) {
      case 1: memcpy(dst + j, src + i, 1); break;
      case 4: memcpy(dst + 4 * j, src + 4 * i, 4); break;
      case 8: memcpy(dst + 8 * j, src + 8 * i, 8); break;
      case 12: memcpy(dst + 12 * j, src + 12 * i, 12); break;
      case 24: memcpy(dst + 24 * j, src + 24 * i, 24); break;
      default: memcpy(dst + rb * j, src + rb * i, rb);
    }
  }
  return bad;
}

/* The indices of the nonzero bytes of m (n), ascending, into out (n + nthreads entries); returns
   their count. Each thread counts its block, then writes its indices after those of the blocks
   before it, without a branch: every index is written, and the write position advances where
   the byte is nonzero (the block's last writes past its share go to a slot of its own after n). */
int64_t mc_nonzero(const uint8_t* m, int64_t n, int64_t* out, int nthreads) {
  enum { MAXT = 256 };
  int64_t cnt[MAXT + 1];
  const int T = nthreads < 1 ? 1 : (nthreads > MAXT ? MAXT : nthreads);
  int used = 1;
  for (int k = 0; k <= MAXT; ++k) cnt[k] = 0;
#pragma omp parallel num_threads(T)
  {
    int t = 0, nt = 1;
#ifdef _OPENMP
    t = omp_get_thread_num(); nt = omp_get_num_threads();
#endif
    const int64_t b = n * t / nt, e = n * (t + 1) / nt;
    int64_t c = 0;
    for (int64_t i = b; i < e; ++i) c += m[i] != 0;
    cnt[t + 1] = c;
    if (t == 0) used = nt;
#pragma omp barrier
    int64_t off = 0;
    for (int k = 0; k < t; ++k) off += cnt[k + 1];
    const int64_t lim = off + c, spare = n + t;
    for (int64_t i = b; i < e; ++i) {
      out[off < lim ? off : spare] = i;
      off += m[i] != 0;
    }
  }
  int64_t total = 0;
  for (int k = 0; k < used; ++k) total += cnt[k + 1];
  return total;
}
"""

_state: dict = {}
MIN_BYTES = 1 << 16  # smaller gathers stay with index_select (the call costs more than it saves)


def _declare(lib) -> None:
    lib.mc_gather.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64,
                              ctypes.c_void_p, ctypes.c_int]
    lib.mc_gather.restype = ctypes.c_int64
    lib.mc_nonzero.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int]
    lib.mc_put.argtypes = lib.mc_gather.argtypes
    lib.mc_put.restype = ctypes.c_int64
    lib.mc_nonzero.restype = ctypes.c_int64


def load():
    """The loop's library, or None where it is off or does not build (`reason()` says why)."""
    return load_loop(_state, _SOURCE, "gather", "MCRENDER_GATHER_NATIVE", _declare)


def reason() -> Optional[str]:
    """Why the loop is not used (None when it is)."""
    load()
    return _state["reason"]


def usable(x: Tensor, idx: Tensor) -> bool:
    """Whether rows idx of x go through the loop: both on the CPU, x contiguous without an
    autograd graph, idx int64, the gather large enough, not inside a traced stage."""
    if torch.compiler.is_compiling() or torch.compiler.is_exporting():  # (first: sizes may be symbolic)
        return False
    return (x.device.type == "cpu" and idx.device.type == "cpu" and idx.dtype == torch.int64 and x.ndim >= 1
            and not x.requires_grad and x.is_contiguous() and not x.is_quantized
            and idx.shape[0] * x.element_size() * (x[0].numel() if x.shape[0] else 0) >= MIN_BYTES
            and load() is not None)


def rows(x: Tensor, idx: Tensor) -> Tensor:
    """x.index_select(0, idx) for a contiguous CPU x and 1-D int64 idx (see `usable`)."""
    idx = idx.contiguous()
    out = torch.empty((idx.shape[0],) + tuple(x.shape[1:]), dtype=x.dtype)
    rb = x.element_size() * x[0].numel() if x.shape[0] else 0
    bad = _state["lib"].mc_gather(x.data_ptr(), x.shape[0], idx.data_ptr(), idx.shape[0], rb, out.data_ptr(),
                                  max(1, torch.get_num_threads()))
    if bad:
        raise IndexError(f"take: {bad} of {idx.shape[0]} indices outside [0, {x.shape[0]})")
    return out


NONZERO_MIN = 1 << 12  # shorter masks stay with torch's nonzero


def nonzero_rows(mask: Tensor) -> Tensor:
    """mask.nonzero()[:, 0] for a 1-D bool mask: (count,) int64, ascending. On the CPU (mask
    large enough, the loop built, not inside a traced stage) one native pass on torch's threads;
    the result is then a view of a buffer of len(mask) + threads entries (a copy where it is
    shorter than half the mask).

    >>> nonzero_rows(torch.tensor([False, True, True]))
    tensor([1, 2])
    """
    if (mask.device.type != "cpu" or mask.dtype != torch.bool or mask.ndim != 1 or mask.shape[0] < NONZERO_MIN
            or torch.compiler.is_compiling() or torch.compiler.is_exporting() or load() is None):
        return mask.nonzero()[:, 0]
    m = mask.contiguous()
    k = max(1, torch.get_num_threads())
    out = torch.empty(m.shape[0] + k, dtype=torch.int64)
    count = _state["lib"].mc_nonzero(m.data_ptr(), m.shape[0], out.data_ptr(), k)
    # (a short result is copied out, so that it does not hold the whole buffer)
    return out[:count].clone() if count < m.shape[0] // 2 else out[:count]


def put_rows(dst: Tensor, idx: Tensor, src: Tensor) -> Tensor:
    """dst.index_copy_(0, idx, src), returned: on the CPU (both contiguous, the same dtype, no
    autograd graph on either, the copy large enough, not inside a traced stage) one native loop
    on torch's threads, ~4x faster than torch's for 2^18 rows of 3 floats; an index out of
    range raises IndexError, as index_copy_ does.

    >>> put_rows(torch.zeros(3), torch.tensor([2, 0]), torch.tensor([5., 7.]))
    tensor([7., 0., 5.])
    """
    if (dst.device.type == "cpu" and src.device.type == "cpu" and idx.device.type == "cpu" and idx.ndim == 1
            and idx.dtype == torch.int64 and dst.dtype == src.dtype and dst.ndim >= 1
            and src.shape == (idx.shape[0],) + tuple(dst.shape[1:])
            and dst.is_contiguous() and src.is_contiguous() and not dst.requires_grad and not src.requires_grad
            and not (torch.compiler.is_compiling() or torch.compiler.is_exporting())
            and idx.shape[0] * src.element_size() * (src[0].numel() if src.shape[0] else 0) >= MIN_BYTES
            and load() is not None):
        idx = idx.contiguous()
        rb = src.element_size() * src[0].numel()
        bad = _state["lib"].mc_put(dst.data_ptr(), dst.shape[0], idx.data_ptr(), idx.shape[0], rb, src.data_ptr(),
                                   max(1, torch.get_num_threads()))
        if bad:
            raise IndexError(f"put_rows: {bad} of {idx.shape[0]} indices outside [0, {dst.shape[0]})")
        if not dst.is_inference():  # (as index_copy_ does: a tensor saved for backward is now stale)
            torch.autograd.graph.increment_version(dst)
        return dst
    return dst.index_copy_(0, idx, src)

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

NONZERO_BLOCKS = 64  # the fixed blocks of rows_where's two passes (NB in the loop's source)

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

/* The indices of the nonzero bytes of m (n), ascending, in two passes over NB fixed blocks of
   the mask (the same blocks on any thread count). mc_count_blocks counts each block's nonzero
   bytes into cnt (NB) and returns the total; the caller allocates total entries and a block's
   length more (n / NB + 1), and mc_fill_blocks writes each block's indices after those of the
   blocks before it. A dense
   block writes without a branch, up to its last nonzero byte; a sparse one (under 1/8 nonzero)
   writes only its indices, skipping 8 zero bytes at a time, so a mask with few rows set costs
   its count, not len(mask) writes. */
#define NB @NB@
/* how many of the 8 bytes at p are nonzero (any byte values: the high bit of each byte's
   (low 7 bits + 0x7f) | byte is set exactly where the byte is nonzero) */
static inline int64_t nonzero_bytes(const uint8_t* p) {
  uint64_t w;
  memcpy(&w, p, 8);
  const uint64_t hi = (((w & 0x7f7f7f7f7f7f7f7fULL) + 0x7f7f7f7f7f7f7f7fULL) | w) & 0x8080808080808080ULL;
  return (int64_t)(((hi >> 7) * 0x0101010101010101ULL) >> 56);
}
int64_t mc_count_blocks(const uint8_t* m, int64_t n, int64_t* cnt, int nthreads) {
  int64_t total = 0;
#pragma omp parallel for schedule(static) num_threads(nthreads) reduction(+:total)
  for (int b = 0; b < NB; ++b) {
    const int64_t i0 = n * b / NB, i1 = n * (b + 1) / NB;
    int64_t c = 0, i = i0;
    for (; i + 8 <= i1; i += 8) c += nonzero_bytes(m + i);
    for (; i < i1; ++i) c += m[i] != 0;
    cnt[b] = c;
    total += c;
  }
  return total;
}

void mc_fill_blocks(const uint8_t* m, int64_t n, const int64_t* cnt, int64_t* out, int nthreads) {
  int64_t first[NB], total = 0;
  for (int b = 0; b < NB; ++b) { first[b] = total; total += cnt[b]; }
#pragma omp parallel for schedule(static) num_threads(nthreads)
  for (int b = 0; b < NB; ++b) {
    const int64_t i0 = n * b / NB, i1 = n * (b + 1) / NB;
    int64_t off = first[b];
    /* (lim: the block's share. Where the mask changed between the two passes, another thread's
       bug, a sparse block stops at its share, and a dense one writes at most a block's length
       past it: the caller's buffer has that much more) */
    const int64_t lim = off + cnt[b];
    if (8 * cnt[b] < i1 - i0) {
      int64_t i = i0;
      for (; i + 8 <= i1; i += 8)
        if (nonzero_bytes(m + i))
          for (int64_t j = i; j < i + 8; ++j)
            if (m[j] && off < lim) out[off++] = j;
      for (; i < i1; ++i)
        if (m[i] && off < lim) out[off++] = i;
    } else if (cnt[b] > 0) {
      /* without a branch up to the block's last nonzero byte: every index is written and the
         position advances where the byte is nonzero (with the counted mask, no write lands
         past the block's share) */
      int64_t last = i1 - 1;
      while (last >= i0 && !m[last]) --last;
      for (int64_t i = i0; i <= last; ++i) {
        out[off] = i;
        off += m[i] != 0;
      }
    }
  }
}

/* out[i] = 1 where row i of x (n rows of C values of B bytes, contiguous) holds a NaN or an
   infinity (every exponent bit set), else 0: one pass, on torch's threads */
#define NONFINITE_LOOP(T, EXP, CC)                                                   \
  for (int64_t i = i0; i < i1; ++i) {                                               \
    int bad = 0;                                                                    \
    for (int64_t j = 0; j < (CC); ++j) bad |= (((const T*)x)[i * (CC) + j] & (EXP)) == (EXP); \
    out[i] = (uint8_t)bad;                                                          \
  }
void mc_nonfinite_rows(const void* x, int64_t n, int64_t C, int B, uint8_t* out, int nthreads) {
#pragma omp parallel num_threads(nthreads)
  {
#ifdef _OPENMP
    const int T = omp_get_num_threads(), t = omp_get_thread_num();
#else
    const int T = 1, t = 0;
#endif
    const int64_t i0 = n * t / T, i1 = n * (t + 1) / T;
    if (B == 4) {
      if (C == 3) { NONFINITE_LOOP(uint32_t, 0x7f800000u, 3) } else { NONFINITE_LOOP(uint32_t, 0x7f800000u, C) }
    } else {
      if (C == 3) { NONFINITE_LOOP(uint64_t, 0x7ff0000000000000ull, 3) } else { NONFINITE_LOOP(uint64_t, 0x7ff0000000000000ull, C) }
    }
  }
}
""".replace("@NB@", str(NONZERO_BLOCKS))

_state: dict = {}
MIN_BYTES = 1 << 16  # smaller gathers stay with index_select (the call costs more than it saves)


def _declare(lib) -> None:
    lib.mc_gather.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64,
                              ctypes.c_void_p, ctypes.c_int]
    lib.mc_gather.restype = ctypes.c_int64
    lib.mc_count_blocks.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_int]
    lib.mc_count_blocks.restype = ctypes.c_int64
    lib.mc_fill_blocks.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    lib.mc_fill_blocks.restype = None
    lib.mc_put.argtypes = lib.mc_gather.argtypes
    lib.mc_nonfinite_rows.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64, ctypes.c_int, ctypes.c_void_p,
                                      ctypes.c_int]
    lib.mc_nonfinite_rows.restype = None
    lib.mc_put.restype = ctypes.c_int64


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




def _mask_usable(mask: Tensor) -> bool:
    """Whether a mask goes through the native passes: 1-D bool on the CPU, at least NONZERO_MIN
    rows, not inside a traced stage, the loop built."""
    return (mask.device.type == "cpu" and mask.dtype == torch.bool and mask.ndim == 1
            and mask.shape[0] >= NONZERO_MIN and not (torch.compiler.is_compiling() or torch.compiler.is_exporting())
            and load() is not None)


def nonzero_rows(mask: Tensor) -> Tensor:
    """mask.nonzero()[:, 0] for a 1-D bool mask: (count,) int64, ascending. On the CPU (mask
    large enough, the loop built, not inside a traced stage) two native passes on torch's
    threads, a count and a fill.

    >>> nonzero_rows(torch.tensor([False, True, True]))
    tensor([1, 2])
    """
    if not _mask_usable(mask):
        return mask.nonzero()[:, 0]
    m = mask.contiguous()
    k = max(1, torch.get_num_threads())
    lib = _state["lib"]
    cnt = torch.empty(NONZERO_BLOCKS, dtype=torch.int64)
    count = lib.mc_count_blocks(m.data_ptr(), m.shape[0], cnt.data_ptr(), k)
    # (a block's length more than the count: see the loop's lim)
    out = torch.empty(count + m.shape[0] // NONZERO_BLOCKS + 1, dtype=torch.int64)
    lib.mc_fill_blocks(m.data_ptr(), m.shape[0], cnt.data_ptr(), out.data_ptr(), k)
    return out[:count]


def count_rows(mask: Tensor):
    """torch.count_nonzero of a 1-D bool mask: on the CPU (mask large enough, the loop built, not
    inside a traced stage) an int from the native count pass (~20 against ~38 us for 2^18 rows),
    else torch's 0-d tensor (no host-device sync on an accelerator).

    >>> int(count_rows(torch.tensor([False, True, True])))
    2
    """
    if not _mask_usable(mask):
        return torch.count_nonzero(mask)
    m = mask.contiguous()
    cnt = torch.empty(NONZERO_BLOCKS, dtype=torch.int64)
    return int(_state["lib"].mc_count_blocks(m.data_ptr(), m.shape[0], cnt.data_ptr(),
                                             max(1, torch.get_num_threads())))


def nonfinite_rows(x: Tensor) -> Optional[Tensor]:
    """(N,) bool: the rows of a contiguous float32 or float64 CPU x (N, C) that hold a NaN or an
    infinity, by one native pass over x's bits (a value's exponent bits all set); None where the
    loop does not serve x (another device or dtype, not contiguous, under MIN_BYTES, inside a
    traced stage, the loop not built): the caller's torch form then.

    >>> nonfinite_rows(torch.tensor([[1.0, 2, 3], [0, float("inf"), 1]] * 3000))[:2]
    tensor([False,  True])
    """
    if (torch.compiler.is_compiling() or torch.compiler.is_exporting() or x.device.type != "cpu" or x.ndim != 2
            or x.dtype not in (torch.float32, torch.float64) or not x.is_contiguous()
            or x.numel() * x.element_size() < MIN_BYTES or load() is None):
        return None
    out = torch.empty(x.shape[0], dtype=torch.bool)
    _state["lib"].mc_nonfinite_rows(x.data_ptr(), x.shape[0], x.shape[1], x.element_size(), out.data_ptr(),
                                    max(1, torch.get_num_threads()))
    return out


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

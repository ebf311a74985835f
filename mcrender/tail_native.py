"""The heavy-tail statistics of a chunk's samples (mcrender.film.TailStats) in one native pass
(see mcrender.native): each sample's mean over RGB, the largest, the sums and sums of squares of
the two halves and the samples above the top-k threshold, read once from the radiance rows.

Why: in torch the same took about twelve passes over the chunk (three float64 copies of the
columns, their sum and quotient, max, a comparison and its gather, two sums and two dot
products): 4.4-6.7 ms a chunk of 2^20 samples, ~2% of the Veach scene's render (2-core EPYC).

Order and threads: the samples are cut into blocks of TAIL_BLOCK, one task each; a block sums in
sample order and the blocks' sums are added in block order, so the figures are the same bits on
any thread count (they differ from torch's own reduction order in the last bits). The samples
above the threshold come out in sample order.

    MCRENDER_TAIL_NATIVE=0    torch's ops (used anyway on other devices and for other shapes)
"""
from __future__ import annotations

import ctypes
from typing import Optional

import torch
from torch import Tensor

from .native import load_loop

TAIL_BLOCK = 1 << 16  # samples of one task (the loop's own constant below)

_SOURCE = r"""
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

#define TAIL_BLOCK 65536

/* Sample i's mean over RGB as TailStats takes it: ((L0 + L1) + L2) / 3 in float64. */
static inline double mean_of(const void* L, int f64, int64_t i) {
  if (f64) {
    const double* l = (const double*)L + 3 * i;
    return ((l[0] + l[1]) + l[2]) / 3;
  }
  const float* l = (const float*)L + 3 * i;
  return (((double)l[0] + (double)l[1]) + (double)l[2]) / 3;
}

/* For n samples of radiance L (n, 3), float32 (f64 0) or float64 rows: out[0] the largest mean
   (NaN where a mean is NaN), out[1], out[2] the sum and the sum of squares of the means of samples
   i < cut, out[3], out[4] of those i >= cut; the means > thr written to cand in sample order, or
   with `all` every mean (NaN and -inf too, as torch's path takes them while its top is not full).
   Returns their count, or -1 where the blocks' memory could not be had (nothing written). */
int64_t mc_tail(int64_t n, const void* L, int f64, int64_t cut, double thr, int all, double* out, double* cand,
                int nthreads) {
  out[0] = -INFINITY; out[1] = out[2] = out[3] = out[4] = 0;
  if (n <= 0) return 0;
  const int64_t nb = (n + TAIL_BLOCK - 1) / TAIL_BLOCK;
  double* part = (double*)malloc(sizeof(double) * (size_t)(5 * nb));
  int64_t* count = (int64_t*)malloc(sizeof(int64_t) * (size_t)(nb + 1));
  if (!part || !count) { free(part); free(count); return -1; }
  const int T = nthreads < 1 ? 1 : (nthreads > nb ? (int)nb : nthreads);
#pragma omp parallel for schedule(static) num_threads(T)
  for (int64_t b = 0; b < nb; ++b) {
    const int64_t i0 = b * TAIL_BLOCK, i1 = i0 + TAIL_BLOCK < n ? i0 + TAIL_BLOCK : n;
    double mx = -INFINITY, s0 = 0, q0 = 0, s1 = 0, q1 = 0;
    int64_t c = 0;
    for (int64_t i = i0; i < i1; ++i) {
      const double x = mean_of(L, f64, i);
      if (x > mx || x != x) mx = (mx != mx) ? mx : x;  /* (NaN sticks, as torch's max) */
      if (i < cut) { s0 += x; q0 += x * x; } else { s1 += x; q1 += x * x; }
      c += all || x > thr;
    }
    part[5 * b] = mx; part[5 * b + 1] = s0; part[5 * b + 2] = q0; part[5 * b + 3] = s1; part[5 * b + 4] = q1;
    count[b + 1] = c;
  }
  count[0] = 0;
  for (int64_t b = 0; b < nb; ++b) {
    const double mx = part[5 * b];
    if (mx > out[0] || mx != mx) out[0] = (out[0] != out[0]) ? out[0] : mx;
    for (int j = 1; j < 5; ++j) out[j] += part[5 * b + j];
    count[b + 1] += count[b];
  }
  const int64_t total = count[nb];
  if (total) {
#pragma omp parallel for schedule(static) num_threads(T)
    for (int64_t b = 0; b < nb; ++b) {
      if (count[b + 1] == count[b]) continue;
      const int64_t i0 = b * TAIL_BLOCK, i1 = i0 + TAIL_BLOCK < n ? i0 + TAIL_BLOCK : n;
      double* w = cand + count[b];
      for (int64_t i = i0; i < i1; ++i) {
        const double x = mean_of(L, f64, i);
        if (all || x > thr) *w++ = x;
      }
    }
  }
  free(part);
  free(count);
  return total;
}
"""

_state: dict = {}


def _declare(lib) -> None:
    lib.mc_tail.argtypes = [ctypes.c_int64, ctypes.c_void_p, ctypes.c_int, ctypes.c_int64, ctypes.c_double,
                            ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    lib.mc_tail.restype = ctypes.c_int64


def load():
    """The loop's library, or None where it is off or does not build (`reason()` says why)."""
    return load_loop(_state, _SOURCE, "tail_stats", "MCRENDER_TAIL_NATIVE", _declare)


def reason() -> Optional[str]:
    """Why the loop is not used (None when it is)."""
    load()
    return _state["reason"]


def usable(L: Tensor) -> bool:
    """Whether radiance L goes through the loop: (n, 3) float32 or float64 on the CPU."""
    return (L.device.type == "cpu" and L.dim() == 2 and L.shape[1] == 3
            and L.dtype in (torch.float32, torch.float64) and load() is not None)


def tail_pass(L: Tensor, cut: int, thr: Optional[float]):
    """One pass over the samples' radiance L (n, 3): (the largest mean over RGB, [Σx, Σx²] of
    the samples before `cut`, [Σx, Σx²] of those from it on, the means above `thr` in sample
    order as a float64 tensor, or every mean where thr is None), x = ((L0 + L1) + L2) / 3 in
    float64.

    Example:
        >>> mx, first, second, above = tail_pass(torch.ones(4, 3), 2, None)
        >>> mx, first, second, above.tolist()
        (1.0, [2.0, 2.0], [2.0, 2.0], [1.0, 1.0, 1.0, 1.0])
    """
    L = L.detach().contiguous()
    n = L.shape[0]
    out = torch.empty(5, dtype=torch.float64)
    cand = torch.empty(n, dtype=torch.float64)  # (pages untouched beyond the count are never mapped)
    c = load().mc_tail(n, L.data_ptr(), int(L.dtype == torch.float64), int(cut), 0.0 if thr is None else float(thr),
                       int(thr is None), out.data_ptr(), cand.data_ptr(), max(1, torch.get_num_threads()))
    if c < 0:
        raise MemoryError(f"tail_native.tail_pass: no memory for the blocks of {n} samples")
    o = out.tolist()
    return o[0], o[1:3], o[3:5], cand[:c]

"""The splatting film's accumulation as one native loop (see mcrender.native): each sample's
window of targets (mcrender.filters.splat_window) added to the film's float64 sums in place.

Why: in torch the film first wrote, for every (target, sample) entry, the 14 float64 products
it adds (w L, w, w L², w², w² L, w² L²) and then scattered them with `index_add_`, which on
the CPU walks its index once per row; with a tent filter that was a quarter of a direct-light
render's time. The loop here forms the products in registers and adds them where they go.

Order and threads: the film's image rows are cut into blocks of a few rows (`block_rows`:
BLOCK_BYTES of sums), one task each, and the samples ordered by their own pixel's row (in
sample order within a row); a block adds, in that order, the targets inside it of the samples
whose window can reach it. Every sum is thus added to by one task in the same order (own row, then
sample) whatever the thread count and the block height, so a render is bit-for-bit the same
on any thread count. (The order holds within one call, a chunk or a piece of one: a render
cut into other chunks adds in another order, the same sums to float64 rounding.) Why blocks:
a block's sums stay in the core's cache while its samples add to them; in the chunk's own
order (the film's pixels 2-3 times over) every target's 18 sums were fetched from memory anew
on each pass over the film. (The torch path adds target by target, so the two agree to
float64 rounding, not bit for bit.) A target outside the film, outside the footprint's slots
or more than k rows or columns from its sample's own raises IndexError, as index_add_ does.
`add` (targets given one by one, for tests) keeps two parts of the sums, one thread each, in
sample order.

    MCRENDER_SPLAT_NATIVE=0    the torch path (used anyway on other devices, for chunks whose
                               radiance carries an autograd graph, and where the loop does not build)
"""
from __future__ import annotations

import ctypes
from typing import Optional

import torch
from torch import Tensor

from .native import load_loop

_SOURCE = r"""
#include <stdint.h>
#include <stdlib.h>

/* One target j (its footprint slot sl) of weight a of a sample of radiance l, squares s, added
   to part `which` of the sums. part 0: sum (3, P) += w L, wmom row 0 += w; with moments also wmom
   rows 1-3 += w L², row 4 += w². part 1 (moments only): wmom rows 5-7 += w² L, rows 8-10 += w² L²,
   pairs (4, P K) at j K + slot += [w L, w]. ld: the row strides of sum, wmom and pairs in
   elements (at least P, P and P K: the film pads its rows, see mcrender.film.row_stride).
   Returns 1 where the pixel or slot is out of range (nothing added: counted, and the caller
   raises). */
static inline int64_t add_one(int which, int64_t j, int64_t sl, double a, double l0, double l1, double l2,
                              double s0, double s1, double s2, int64_t P, int64_t K, const int64_t* ld,
                              double* restrict sum, double* restrict wmom, double* restrict pairs, int moments) {
  if ((uint64_t)j >= (uint64_t)P || (which && (uint64_t)sl >= (uint64_t)K)) return 1;
  const double a2 = a * a;
  const int64_t S = ld[0], M = ld[1];  /* (the rows' strides) */
  if (which == 0) {
    sum[j] += a * l0; sum[S + j] += a * l1; sum[2 * S + j] += a * l2; wmom[j] += a;
    if (moments) {
      wmom[M + j] += a * s0; wmom[2 * M + j] += a * s1; wmom[3 * M + j] += a * s2; wmom[4 * M + j] += a2;
    }
  } else {
    const int64_t R = ld[2], kk = j * K + sl;
    wmom[5 * M + j] += a2 * l0; wmom[6 * M + j] += a2 * l1; wmom[7 * M + j] += a2 * l2;
    wmom[8 * M + j] += a2 * s0; wmom[9 * M + j] += a2 * s1; wmom[10 * M + j] += a2 * s2;
    pairs[kk] += a * l0; pairs[R + kk] += a * l1; pairs[2 * R + kk] += a * l2; pairs[3 * R + kk] += a;
  }
  return 0;
}

/* part `which` of the sums for pix, w, slot (n, Q) row-major, L (n, 3) */
static int64_t part(int which, int64_t n, int64_t Q, const int64_t* pix, const double* w, const int64_t* slot,
                    const double* L, int64_t P, int64_t K, const int64_t* ld, double* sum, double* wmom,
                    double* pairs, int moments) {
  int64_t bad = 0;
  for (int64_t i = 0; i < n; ++i) {
    const double l0 = L[3 * i], l1 = L[3 * i + 1], l2 = L[3 * i + 2];
    const double s0 = l0 * l0, s1 = l1 * l1, s2 = l2 * l2;
    for (int64_t q = 0; q < Q; ++q) {
      const int64_t e = i * Q + q;
      bad += add_one(which, pix[e], which ? slot[e] : 0, w[e], l0, l1, l2, s0, s1, s2, P, K, ld, sum, wmom, pairs,
                     moments);
    }
  }
  return bad;
}

/* The sums for separable windows (mcrender.filters.splat_axes) of the samples order[b0..b1)
   whose targets lie in image rows [y0, y1): per sample i, candidate columns cand[i, 0, :] and
   rows cand[i, 1, :] (n, 2, m) with filter values f (n, 2, m), its own pixel own (n, 2);
   targets in window order (rows b, then columns a), weight f[1, b] f[0, a], pixel
   clamp(row) W + clamp(column), slot (row - own_y + k)(2k+1) + (column - own_x + k): the
   targets, weights and order of splat_window, added to both parts (see add_one). Zero weights
   add nothing (the sums, never -0, stay as they are). Returns the targets out of range. */
static int64_t block_axes(int64_t y0, int64_t y1, const int64_t* order, int64_t b0, int64_t b1, int64_t m,
                          const int32_t* cand, const double* f, const int32_t* own, int64_t W, int64_t H, int64_t k,
                          const void* Lv, int L64, int64_t P, int64_t K, const int64_t* ld, double* restrict sum,
                          double* restrict wmom, double* restrict pairs, int moments) {
  const int64_t side = 2 * k + 1;
  int64_t bad = 0;
  for (int64_t o = b0; o < b1; ++o) {
    const int64_t i = order[o];
    const int32_t *cx = cand + 2 * m * i, *cy = cx + m;
    const double *fx = f + 2 * m * i, *fy = fx + m;
    const int64_t ox = own[2 * i], oy = own[2 * i + 1];
    double l0, l1, l2;  /* (float32 radiance widened here: exact, as torch's .double()) */
    if (L64) {
      const double* L = (const double*)Lv;
      l0 = L[3 * i], l1 = L[3 * i + 1], l2 = L[3 * i + 2];
    } else {
      const float* L = (const float*)Lv;
      l0 = L[3 * i], l1 = L[3 * i + 1], l2 = L[3 * i + 2];
    }
    const double s0 = l0 * l0, s1 = l1 * l1, s2 = l2 * l2;
    const int64_t oyc = oy < 0 ? 0 : (oy >= H ? H - 1 : oy);
    if (oyc >= y0 && oyc < y1) {
      /* (the one block that checks the sample's window, the block of its own row) a row or a
         column more than k from the sample's own: no block would take such a row, and its
         slot would be another's (counted) */
      for (int64_t b = 0; b < m; ++b) bad += fy[b] != 0 && (cy[b] - oy > k || oy - cy[b] > k);
      for (int64_t a = 0; a < m; ++a) bad += fx[a] != 0 && (cx[a] - ox > k || ox - cx[a] > k);
    }
    for (int64_t b = 0; b < m; ++b) {
      const double wy = fy[b];
      const int64_t y = cy[b], iy = y < 0 ? 0 : (y >= H ? H - 1 : y);
      if (wy == 0 || iy < y0 || iy >= y1) continue;
      const int64_t dy = y - oy + k;
      for (int64_t a = 0; a < m; ++a) {
        const double w = wy * fx[a];
        if (w == 0) continue;
        const int64_t x = cx[a], ix = x < 0 ? 0 : (x >= W ? W - 1 : x), j = iy * W + ix, sl = dy * side + (x - ox + k);
        bad += add_one(0, j, sl, w, l0, l1, l2, s0, s1, s2, P, K, ld, sum, wmom, pairs, moments);
        if (moments) bad += add_one(1, j, sl, w, l0, l1, l2, s0, s1, s2, P, K, ld, sum, wmom, pairs, moments);
      }
    }
  }
  return bad;
}

/* The work as blocks of `rows` image rows, one task each (dynamic: any thread takes the next).
   The samples are first ordered by their own (clamped) row, in sample order within a row (a
   counting sort); a block takes those whose own row lies within k of its rows, whose window
   can reach it, and adds their targets inside it. So each sum is added to by one task, in the
   order (own row, sample): the same bits on any thread count and for any block height. Why
   blocks: a block's sums (the tent's 50 float64 a pixel with the variance layer) stay in the
   core's cache while its samples add to them, where the chunk's samples in their own order
   (the film's pixels 2-3 times over) swept all of the film's ~40 MB each time. Returns the
   targets out of range (a pixel or slot outside the film's, or a row or column more than k
   from the sample's own: each sample's window is checked by the block of its own row), or -1
   where the order's memory could not be had (nothing added). */
int64_t mc_splat_axes(int64_t n, int64_t m, const int32_t* cand, const double* f, const int32_t* own, int64_t W,
                      int64_t H, int64_t k, const void* L, int L64, int64_t P, int64_t K, const int64_t* ld,
                      double* sum, double* wmom, double* pairs, int moments, int nthreads, int64_t rows) {
  if (n <= 0 || H <= 0) return 0;
  if (rows < 1) rows = 1;
  int64_t* order = (int64_t*)malloc(sizeof(int64_t) * (size_t)n);
  int64_t* start = (int64_t*)calloc((size_t)H + 1, sizeof(int64_t));
  if (!order || !start) { free(order); free(start); return -1; }
  for (int64_t i = 0; i < n; ++i) {
    const int64_t y = own[2 * i + 1];
    ++start[(y < 0 ? 0 : (y >= H ? H - 1 : y)) + 1];
  }
  for (int64_t y = 0; y < H; ++y) start[y + 1] += start[y];
  {
    int64_t* next = (int64_t*)malloc(sizeof(int64_t) * (size_t)H);
    if (!next) { free(order); free(start); return -1; }
    for (int64_t y = 0; y < H; ++y) next[y] = start[y];
    for (int64_t i = 0; i < n; ++i) {
      const int64_t y = own[2 * i + 1];
      order[next[y < 0 ? 0 : (y >= H ? H - 1 : y)]++] = i;
    }
    free(next);
  }
  const int64_t blocks = (H + rows - 1) / rows;
  const int T = nthreads < 1 ? 1 : (nthreads > blocks ? (int)blocks : nthreads);
  int64_t bad = 0;
#pragma omp parallel for schedule(dynamic, 1) num_threads(T) reduction(+ : bad)
  for (int64_t t = 0; t < blocks; ++t) {
    const int64_t y0 = t * rows, y1 = y0 + rows < H ? y0 + rows : H;
    const int64_t r0 = y0 - k < 0 ? 0 : y0 - k, r1 = y1 + k > H ? H : y1 + k;
    bad += block_axes(y0, y1, order, start[r0], start[r1], m, cand, f, own, W, H, k, L, L64, P, K, ld, sum, wmom,
                      pairs, moments);
  }
  free(order);
  free(start);
  return bad;
}

/* Returns the entries out of range (part 0's count; part 1 also checks the slot). */
int64_t mc_splat(int64_t n, int64_t Q, const int64_t* pix, const double* w, const int64_t* slot, const double* L,
                 int64_t P, int64_t K, const int64_t* ld, double* sum, double* wmom, double* pairs, int moments,
                 int nthreads) {
  const int parts = moments ? 2 : 1;
  int64_t bad[2] = {0, 0};
#pragma omp parallel for schedule(static, 1) num_threads(nthreads)
  for (int p = 0; p < parts; ++p) bad[p] = part(p, n, Q, pix, w, slot, L, P, K, ld, sum, wmom, pairs, moments);
  return bad[0] > bad[1] ? bad[0] : bad[1];
}

"""

_state: dict = {}
VP, I64 = ctypes.c_void_p, ctypes.c_int64
# bytes of the sums of one block of image rows in add_axes (at least one row): within one
# core's L2 cache (2048 pixels of the tent's 50 float64 with the variance layer)
BLOCK_BYTES = 800 * 1024


def block_rows(width: int, wmom_rows: int, K: int, moments: bool) -> int:
    """Image rows of one block of add_axes: BLOCK_BYTES of the film's sums (3 + wmom_rows
    float64 a pixel, 4 K more with the variance layer), at least one row."""
    per_pixel = 8 * (3 + wmom_rows + (4 * K if moments else 0))
    return max(1, BLOCK_BYTES // max(1, per_pixel * int(width)))


def _declare(lib) -> None:
    lib.mc_splat.argtypes = [I64, I64, VP, VP, VP, VP, I64, I64, VP, VP, VP, VP, ctypes.c_int, ctypes.c_int]
    lib.mc_splat.restype = I64
    lib.mc_splat_axes.argtypes = [I64, I64, VP, VP, VP, I64, I64, I64, VP, ctypes.c_int, I64, I64, VP, VP, VP, VP,
                                  ctypes.c_int, ctypes.c_int, I64]
    lib.mc_splat_axes.restype = I64


def load():
    """The loop's library, or None where it is off or does not build (`reason()` says why)."""
    return load_loop(_state, _SOURCE, "film_splat", "MCRENDER_SPLAT_NATIVE", _declare)


def reason() -> Optional[str]:
    """Why the loop is not used (None when it is)."""
    load()
    return _state["reason"]


def usable(sums: Tensor, L: Tensor) -> bool:
    """Whether a chunk of radiance L goes through the loop into sums (float64 on the CPU; neither
    carries an autograd graph: decided per chunk)."""
    return sums.device.type == "cpu" and L.device.type == "cpu" and not (L.requires_grad or sums.requires_grad) \
        and load() is not None


def _rows(t: Optional[Tensor], C: int, n: int) -> bool:
    """Whether t is (C, n) float64 rows of unit stride, each row's start at least n apart (the
    film pads its rows: see mcrender.film.row_stride)."""
    return (t is not None and t.dtype == torch.float64 and t.dim() == 2 and t.shape == (C, n)
            and (n <= 1 or t.stride(1) == 1) and (C <= 1 or t.stride(0) >= n))


def _sums_layout(sum_rows: Tensor, wmom_rows: Tensor, pair_rows: Optional[Tensor]):
    """(P, moments, K, ok, ld) of a film's sums as `add` and `add_axes` take them: ok says whether
    they are float64 rows (3, P), (11 or 1, P) and (4, P K) or None, each of unit stride (rows
    may be padded); ld (3,) int64: the row strides of the three."""
    P = sum_rows.shape[1] if sum_rows.dim() == 2 else 0
    moments = wmom_rows.dim() == 2 and wmom_rows.shape[0] == 11
    K = pair_rows.shape[1] // P if moments and pair_rows is not None and pair_rows.dim() == 2 and P else 1
    ok = (_rows(sum_rows, 3, P) and _rows(wmom_rows, 11 if moments else 1, P) and moments == (pair_rows is not None)
          and (pair_rows is None or (pair_rows.shape[1] == P * K and _rows(pair_rows, 4, P * K))))
    ld = torch.tensor([sum_rows.stride(0), wmom_rows.stride(0), P * K if pair_rows is None else pair_rows.stride(0)],
                      dtype=torch.int64) if ok else None
    return P, moments, K, ok, ld


def add(sum_rows: Tensor, wmom_rows: Tensor, pair_rows: Optional[Tensor], pix: Tensor, w: Tensor,
        slot: Tensor, L: Tensor) -> None:
    """Add samples to a splatted film's sums in place.

    sum_rows (3, P), wmom_rows (11, P) with moments or (1, P) without, pair_rows (4, P K) or
    None without moments: float64 rows of unit stride, padded or not (the film's column-major
    storage); pix, w, slot
    (n, Q) from splat_window; L (n, 3) the samples' radiance (detached)."""
    n, Q = pix.shape
    P, moments, K, ok, ld = _sums_layout(sum_rows, wmom_rows, pair_rows)
    ok = ok and w.shape == slot.shape == (n, Q) and L.shape == (n, 3)
    if not ok:
        raise ValueError("splat_native.add: sums (3, P), (11 or 1, P), (4, P K) float64 rows and "
                         f"pix, w, slot (n, Q), L (n, 3) expected; got {tuple(sum_rows.shape)}, "
                         f"{tuple(wmom_rows.shape)}, {None if pair_rows is None else tuple(pair_rows.shape)}, "
                         f"{tuple(pix.shape)}, {tuple(w.shape)}, {tuple(slot.shape)}, {tuple(L.shape)}")
    pix, slot = pix.to(torch.int64).contiguous(), slot.to(torch.int64).contiguous()
    w, L = w.to(torch.float64).contiguous(), L.detach().to(torch.float64).contiguous()
    ptr = lambda t: None if t is None else t.data_ptr()  # noqa: E731
    bad = load().mc_splat(n, Q, ptr(pix), ptr(w), ptr(slot), ptr(L), P, K, ptr(ld), ptr(sum_rows), ptr(wmom_rows),
                          ptr(pair_rows), int(moments), max(1, torch.get_num_threads()))
    if bad:  # (as index_add_ would: a window outside the film is a caller's bug, never dropped silently)
        raise IndexError(f"splat_native.add: {bad} (target, sample) entries outside the film's {P} pixels "
                         f"or {K} footprint slots")


def add_axes(sum_rows: Tensor, wmom_rows: Tensor, pair_rows: Optional[Tensor], cand: Tensor, f: Tensor,
             own: Tensor, width: int, height: int, k: int, L: Tensor) -> None:
    """`add` for the separable windows of mcrender.filters.splat_axes: cand (n, 2, m) int32
    (or int64, converted), f (n, 2, m) float64, own (n, 2) int32 (or int64) of a film width x
    height with footprint k, L float32 or float64 (widened in the loop); the same
    targets, weights, order and sums as `add` of splat_window's (pix, w, slot), without forming
    the m² targets of each sample in memory."""
    n = cand.shape[0]
    m = cand.shape[2] if cand.dim() == 3 else 0
    P, moments, K, ok, ld = _sums_layout(sum_rows, wmom_rows, pair_rows)
    ok = ok and P == width * height and cand.shape == f.shape == (n, 2, m) and own.shape == (n, 2) \
        and L.shape == (n, 3) and int(k) >= 0
    if not ok:
        raise ValueError("splat_native.add_axes: sums (3, P), (11 or 1, P), (4, P K) float64 rows, "
                         f"P = width x height, k >= 0 and cand, f (n, 2, m), own (n, 2), L (n, 3) expected; got "
                         f"{tuple(sum_rows.shape)}, {tuple(wmom_rows.shape)}, "
                         f"{None if pair_rows is None else tuple(pair_rows.shape)}, {width}x{height}, "
                         f"{tuple(cand.shape)}, {tuple(f.shape)}, {tuple(own.shape)}, {tuple(L.shape)}, k = {k}")
    # (int32 windows and float32 radiance as they come: the fused stage writes int32, see
    # film._splat_axes; the chunk's radiance is float32. Others are converted, wider integers
    # only where they fit: a caller's column past int32 would wrap onto the film instead of
    # being refused)
    for t in (cand, own):
        if t.dtype != torch.int32 and t.numel() and not bool(((t >= -2 ** 31) & (t < 2 ** 31)).all()):
            raise IndexError("splat_native.add_axes: candidate or own pixels beyond int32, outside any film")
    cand, own = cand.to(torch.int32).contiguous(), own.to(torch.int32).contiguous()
    L = L.detach()
    L = (L if L.dtype in (torch.float32, torch.float64) else L.to(torch.float64)).contiguous()
    f = f.to(torch.float64).contiguous()
    ptr = lambda t: None if t is None else t.data_ptr()  # noqa: E731
    bad = load().mc_splat_axes(n, m, ptr(cand), ptr(f), ptr(own), int(width), int(height), int(k), ptr(L),
                               int(L.dtype == torch.float64), P, K, ptr(ld), ptr(sum_rows), ptr(wmom_rows),
                               ptr(pair_rows), int(moments), max(1, torch.get_num_threads()),
                               block_rows(width, wmom_rows.shape[0], K, moments))
    if bad < 0:
        raise MemoryError(f"splat_native.add_axes: no memory for the order of {n} samples")
    if bad:
        raise IndexError(f"splat_native.add_axes: {bad} (target, sample) entries outside the film's {P} pixels "
                         f"or {K} footprint slots, or more than k = {k} rows or columns from their sample's own")

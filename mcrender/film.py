"""The accumulator shared by `render`, the reference renderer and the gradient renderer.

Per pixel it keeps Σ L and (optionally) Σ L² in float64, so that long references do not drift,
and the number of samples taken; per render the samples dropped by cause and the rays traced at
each depth. Its state is plain tensors and numbers, so a checkpoint is `state_dict()`.

The per-pixel count includes dropped (non-finite) samples: a dropped sample contributes 0 to
the pixel mean, exactly as the render loop has always defined it.

With a splatting reconstruction filter (see `mcrender.filters`) the film is weighted: pixel j
holds S_w = Σ_i w_ij and S_wL = Σ_i w_ij L_i, and its estimate is I_j = S_wL / S_w; its second
moment is the weighted mean of squares Σ w L² / S_w. The variance of I_j is the delta-method
variance of the ratio, Var(Σ_i Y_i) / S_w² with Y_i = w_ij (L_i - I_j), taken over the strata
the samples come from: the n_k samples of each source pixel k are independent and uniform in
it (the image's pixels stratify the film), so

    Var(I_j) = Σ_k n_k / (n_k - 1) [Σ_{i∈k} Y_i² - (Σ_{i∈k} Y_i)² / n_k] / S_w².

For that the film keeps, besides Σ w², Σ w² L and Σ w² L², the sums A_jk = Σ_{i∈k} w_ij L_i and
B_jk = Σ_{i∈k} w_ij for every source pixel k of the filter's footprint ((2r+1)² per pixel).
For the box filter (w = 1, k = j) this is s²/spp.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional

import torch
from torch import Tensor

from . import splat_native, tail_native
from .filters import splat_axes, splat_window, window_width
from .fused import fused
from .integrators.contract import LiStats

MAX_RUNS = 8  # a chunk of more runs than this takes index_add_ where the film is small ...
RUN_PIXELS = 1 << 12  # ... below this many pixels: runs that short cost more slice adds than
                      # index_add_ saves (2^20 samples of 3 float64 and their count, 2-core EPYC:
                      # 256 px 37 against 7.4 ms, 1024 px 9.6 against 7.2, 4096 px 3.4 against
                      # 5.2, 65536 px 0.74 against 5.3)


def pixel_runs(first: int, n: int, P: int) -> list:
    """The samples (first + i) mod P, i < n, as runs of consecutive pixels: (i, pixel, length).
    A chunk of the render loop covers its pixels in order, so its sums are dense slice adds
    (one per pass over the image) instead of index_add_'s walk of the index: Cornell box, 2^18
    samples, 2^16 pixels, float64: ~4x faster (see README, Speed)."""
    out, i, p = [], 0, first % P if P else 0
    while i < n and P:
        m = min(P - p, n - i)
        out.append((i, p, m))
        i, p = i + m, 0
    return out


def row_stride(n: int) -> int:
    """Elements from one row of a splatted film's (columns, pixels) float64 sums to the next: n
    rounded up to 2^14 (128 KB), plus 1544 (193 cache lines).

    Why: a target's 18 sums lie one row apart, and with rows of exactly n pixels, n a multiple
    of 2^14 (the Veach scene's 384 x 256), all 18 fall in the same sets of a 1 MB 8-way cache
    wherever the pages are physically contiguous, as fresh ones often are: more lines than the
    set has ways, and the splat's blocks (sized to stay in that cache) miss. Measured, Veach
    scene 64 spp, 2-core EPYC: each first render of a process spent 17-21 ms a splat call
    against 9-10 ms in later ones (whose film reused freed, scattered pages), until the rows
    were padded. With the pad a row's lines shift by 193 sets against the last."""
    return -(-n // (1 << 14)) * (1 << 14) + 1544


def padded_rows(c: int, n: int, device="cpu") -> Tensor:
    """(c, n) float64 zeros whose rows start `row_stride(n)` elements apart (unit stride within)."""
    return torch.zeros(c, row_stride(n), dtype=torch.float64, device=device)[:, :n]


def _unit_rows(t: Tensor) -> bool:
    """Whether (C, n, ...) t keeps each row's entries consecutive and its rows apart (padded or
    not): the layout the native splat takes (splat_native._rows)."""
    return t.shape[0] == 0 or (t[0].is_contiguous() and (t.shape[0] == 1 or t.stride(0) >= t[0].numel()))


def _padded_copy(t: Tensor) -> Tensor:
    """(C, n, ...) t as padded rows (`padded_rows`), one copy."""
    out = padded_rows(t.shape[0], t[0].numel(), t.device).view(t.shape)
    return out.copy_(t)


@dataclass
class ChunkResult:
    """pix: (n,) pixel of each sample; L: (n, 3) radiance (dropped samples are 0);
    invalid: number of dropped samples; stats: the integrator's LiStats."""

    pix: Tensor
    L: Tensor
    invalid: int
    stats: LiStats
    pos: Optional[Tensor] = None  # (n, 2) film positions in pixels (for splatting filters)
    first: Optional[int] = None  # s0 where pix = (s0 + arange(n)) mod P (the render loop's order)


@dataclass(frozen=True)
class FilmSpec:
    """How samples reach pixels: the camera's splatting filter and the film size."""

    rfilter: object
    width: int
    height: int

    @staticmethod
    def of(camera) -> Optional["FilmSpec"]:
        """None where each sample stays in its own pixel: the box filter, or filter importance
        sampling (whose weights f/p are already in the samples' L)."""
        f = camera.rfilter
        if f is None or f.is_box or camera.filter_sampling == "importance":
            return None
        return FilmSpec(f, camera.width, camera.height)

    def window(self, chunk: "ChunkResult"):
        """(pixel (n, m²), weight (n, m²) float64, slot (n, m²)): each sample's fixed window
        of targets, zero weights included (see mcrender.filters.splat_window)."""
        return splat_window(self.rfilter, chunk.pos, self.width, self.height)


class Accumulator:
    """Running sums over the pixels of one image.

    Example:
        >>> acc = Accumulator(64 * 64, "cpu", moments=True)
        >>> acc.add(chunk)            # a ChunkResult
        >>> img = acc.mean(64, 64)    # (64, 64, 3) float32
    """

    # the weighted film's extra sums, packed so that a chunk adds them in two index_adds:
    # wmom (P, 11) = [Σw, Σw L² (3), Σw², Σw² L (3), Σw² L² (3)] (only Σw without moments),
    # pairs (P, K, 4) = [A_jk (3), B_jk] per footprint slot k
    WEIGHTED = ("wmom", "pairs")

    def __init__(self, n_pixels: int, device="cpu", moments: bool = False, film: Optional[FilmSpec] = None):
        self.n_pixels = n_pixels
        self.film = film
        z = lambda *shape: torch.zeros(n_pixels, *shape, dtype=torch.float64, device=device)  # noqa: E731
        self.sum = z(3)
        self.sum2 = z(3) if moments else None
        self.count = z()
        self.weighted = film is not None
        self._size: dict = {}  # device -> the film size as 0-d tensors (inputs of _splat_rows)
        if self.weighted:
            # (P, ...) views of (columns, pixels) storage: a chunk adds each column as one
            # contiguous row (see _add_weighted)
            K = (2 * film.rfilter.footprint() + 1) ** 2
            cm = lambda c: padded_rows(c, n_pixels, device).T  # noqa: E731  (rows padded: see row_stride)
            self.sum = cm(3)
            self.wmom = cm(11) if moments else cm(1)
            self.pairs = padded_rows(4, n_pixels * K, device).view(4, n_pixels, K).permute(1, 2, 0) \
                if moments else None
            self._views()
        self.samples = 0
        self.invalid = 0
        self.unslotted = 0  # sampler draws outside its pattern (see mcrender.samplers.base)
        self.discarded: Dict[str, int] = {}
        self.rays_per_depth: List[int] = []

    def _views(self) -> None:
        """The weighted film's named sums as views of its packed buffers."""
        m = self.wmom
        self.wsum = m[:, 0]
        if m.shape[1] > 1:
            self.sum2, self.w2sum, self.w2L, self.w2L2 = m[:, 1:4], m[:, 4], m[:, 5:8], m[:, 8:11]
            self.pairA, self.pairB = self.pairs[..., :3], self.pairs[..., 3]

    def add(self, chunk: ChunkResult) -> None:
        n = chunk.L.shape[0]
        runs = None if chunk.first is None or chunk.L.requires_grad else pixel_runs(chunk.first, n, self.n_pixels)
        if runs is not None and len(runs) > MAX_RUNS and self.n_pixels < RUN_PIXELS:  # (short runs: index_add_)
            runs = None
        if self.weighted and self._add_native(chunk):  # (the native loop widens float32 radiance itself)
            return self._add_counts(chunk, runs)
        L = chunk.L.to(torch.float64)
        if self.weighted:
            self._add_weighted(chunk, L)
        elif runs is not None:  # (the same additions in the same order as index_add_: the same bits)
            Ld2 = L * L if self.sum2 is not None else None
            for i, p, m in runs:
                self.sum[p:p + m] += L[i:i + m]
                if Ld2 is not None:
                    self.sum2[p:p + m] += Ld2[i:i + m]
        else:
            self.sum = self.sum.index_add(0, chunk.pix, L)
            if self.sum2 is not None:
                Ld = L.detach()
                self.sum2.index_add_(0, chunk.pix, Ld * Ld)
        self._add_counts(chunk, runs)

    def _add_counts(self, chunk: ChunkResult, runs) -> None:
        """The chunk's samples counted per pixel (in runs of consecutive pixels where given) and
        its bookkeeping."""
        if runs is not None:
            for i, p, m in runs:
                self.count[p:p + m] += 1
        else:
            self.count.index_add_(0, chunk.pix, torch.ones_like(self.count[:1]).expand(chunk.pix.shape[0]))
        self.samples += int(chunk.pix.shape[0])
        self.invalid += int(chunk.invalid)
        self.unslotted += int(chunk.stats.unslotted)
        self._add_stats(chunk.stats.discarded, chunk.stats.rays_per_depth)

    # elements of one block of per-target columns (14 rows of float64: 8 MB per 2^16)
    BLOCK = 1 << 22
    # (target, sample) entries of one call of the native loop (the tent's window: ~20 MB per
    # 2^20 entries, ~80 MB a call): a default chunk of the tent filter in one call. Each call
    # sweeps all of the film's sums block by block (~40 MB at 384x256 with the variance layer),
    # so fewer, larger calls sweep them less often: Veach, 64 spp, alternated in one process,
    # medians of eight, the film's accumulation 0.321 s against 0.429 with 2^20 (four calls a
    # chunk), the render B/A 0.91
    NATIVE_BLOCK = 1 << 22

    def _column_major(self) -> None:
        """The weighted sums back in (columns, pixels) storage where a merge or a checkpoint
        left them otherwise (one copy)."""
        if not _unit_rows(self.sum.T):
            self.sum = _padded_copy(self.sum.T).T
        if not _unit_rows(self.wmom.T):
            self.wmom = _padded_copy(self.wmom.T).T
        if self.pairs is not None and not _unit_rows(self.pairs.permute(2, 0, 1)):
            self.pairs = _padded_copy(self.pairs.permute(2, 0, 1)).permute(1, 2, 0)
        self._views()

    def _add_weighted(self, chunk: ChunkResult, L: Tensor) -> None:
        """Add a chunk to a splatted film: each sample to the m² pixels of its window (zero
        weights outside the filter or the image add nothing), in pieces of samples whose
        per-target rows (`_splat_rows`, a fused stage) hold at most BLOCK elements. The rows are
        added along the pixel axis of the (columns, pixels) sums: contiguous rows, where
        (target, column) rows of 4-14 entries would cost several times as much in torch's
        kernels."""
        self._column_major()
        f = self.film
        Q = window_width(f.rfilter) ** 2                           # targets per sample
        K = None if self.pairs is None else self.pairs.shape[1]
        C = 4 if K is None else 14
        n = L.shape[0]
        step = max(1, self.BLOCK // (C * Q))
        size = self._size_on(L.device)
        Ld = L.detach()
        sumT, wmomT, pairsT = self.sum.T, self.wmom.T, self._pairs_T()
        for s0 in range(0, n, step):
            s1 = min(n, s0 + step)
            G, idx, pidx = _splat_rows(f.rfilter, chunk.pos[s0:s1], Ld[s0:s1], *size, K)
            if L.requires_grad:  # (the image's sum carries the graph: w L with L's graph)
                Lq = L[s0:s1].T[:, None, :].expand(3, Q, s1 - s0).reshape(3, -1)
                sumT = sumT.index_add(1, idx, G[3:4] * Lq)
            else:
                sumT.index_add_(1, idx, G[0:3])
            wmomT.index_add_(1, idx, G[3:])
            if pidx is not None:
                pairsT.index_add_(1, pidx, G[0:4])
        self.sum = sumT.T
        self._views()

    def _size_on(self, device) -> tuple:
        """The film's width and height as 0-d int64 tensors on device (the window stages' inputs),
        made once per device: no host-to-device copy per chunk."""
        size = self._size.get(device)
        if size is None:
            size = self._size[device] = tuple(torch.tensor(v, device=device) for v in (self.film.width, self.film.height))
        return size

    def _pairs_T(self) -> Optional[Tensor]:
        """The pair sums as (4, pixels K), a view of their storage; None without them."""
        return None if self.pairs is None else self.pairs.permute(2, 0, 1).view(4, -1)

    def _add_native(self, chunk: ChunkResult) -> bool:
        """Add a chunk to a splatted film with the native loop (mcrender.splat_native: the
        products formed and added in place), in pieces of NATIVE_BLOCK (target, sample) entries;
        False where the loop does not take it (another device, a graph, no compiler)."""
        if not splat_native.usable(self.sum.T, chunk.L):
            return False
        L = chunk.L.detach()
        self._column_major()
        f = self.film
        size, pairsT = self._size_on(L.device), self._pairs_T()
        n = L.shape[0]
        step = max(1, self.NATIVE_BLOCK // window_width(f.rfilter) ** 2)
        for s0 in range(0, n, step):
            s1 = min(n, s0 + step)
            cand, fw, own = _splat_axes(f.rfilter, chunk.pos[s0:s1], *size)
            splat_native.add_axes(self.sum.T, self.wmom.T, pairsT, cand, fw, own, f.width, f.height,
                                  f.rfilter.footprint(), L[s0:s1])
        return True

    def _add_stats(self, discarded: dict, per: list) -> None:
        for cause, k in discarded.items():
            self.discarded[cause] = self.discarded.get(cause, 0) + k
        r = self.rays_per_depth
        self.rays_per_depth = [a + b for a, b in zip(r, per)] + (per[len(r):] if len(per) > len(r) else r[len(per):])

    def merge(self, other: "Accumulator") -> None:
        """Add another accumulator's sums (e.g. one chunk's), in float64."""
        self.sum = self.sum + other.sum.to(self.sum.device)
        if self.sum2 is not None:
            self.sum2 = self.sum2 + other.sum2.to(self.sum2.device)
        self.count = self.count + other.count.to(self.count.device)
        if self.weighted:
            for k in self.WEIGHTED:
                a = getattr(self, k)
                if a is not None:
                    setattr(self, k, a + getattr(other, k).to(a.device))
            self._views()
        self.samples += other.samples
        self.invalid += other.invalid
        self.unslotted += other.unslotted
        self._add_stats(other.discarded, other.rays_per_depth)

    def _norm(self) -> Tensor:
        """Per-pixel normaliser: the sample count, or the filter weight sum (0 -> 1)."""
        if not self.weighted:
            return self.count.clamp_min(1)
        return torch.where(self.wsum != 0, self.wsum, torch.ones_like(self.wsum))

    def _per_pixel(self, s: Tensor, h: int, w: int, dtype=torch.float32) -> Tensor:
        # (contiguous: the splatted film's sums are column-major views)
        return (s / self._norm()[:, None]).to(dtype).contiguous().view(h, w, 3)

    def mean(self, h: int, w: int, dtype=torch.float32) -> Tensor:
        """(h, w, 3) mean radiance per pixel (float32; carries the graph if L did)."""
        return self._per_pixel(self.sum, h, w, dtype)

    def second_moment(self, h: int, w: int, dtype=torch.float32) -> Optional[Tensor]:
        """(h, w, 3) (weighted) mean of squares per pixel, or None without moments."""
        return None if self.sum2 is None else self._per_pixel(self.sum2, h, w, dtype)

    def variance_of_mean(self, h: int, w: int, dtype=torch.float32) -> Optional[Tensor]:
        """(h, w, 3) variance of each pixel's estimate (see the module docstring): s² / n for
        the box filter; the delta-method variance of the weighted mean otherwise."""
        if self.sum2 is None:
            return None
        m = (self.sum.detach() / self._norm()[:, None])
        if not self.weighted:
            n = self.count[:, None]
            var = (self.sum2 / n.clamp_min(1) - m * m).clamp_min(0) / (n - 1).clamp_min(1)
        else:
            # Σ_i Y_i² and Σ_k (Σ_{i∈k} Y_i)² / n_k, Y_i = w_ij (L_i - I_j) (module docstring)
            sq = self.w2L2 - 2 * m * self.w2L + m * m * self.w2sum[:, None]
            K = self.pairB.shape[1]
            r = (math.isqrt(K) - 1) // 2
            j = torch.arange(self.n_pixels, device=m.device)
            o = torch.arange(K, device=m.device)
            sy = (j // w)[:, None] - (o // (2 * r + 1) - r)[None, :]  # source pixel of each slot
            sx = (j % w)[:, None] - (o % (2 * r + 1) - r)[None, :]
            inside = (sx >= 0) & (sx < w) & (sy >= 0) & (sy < h)
            n_src = torch.where(inside, self.count[(sy.clamp(0, h - 1) * w + sx.clamp(0, w - 1))],
                                torch.ones_like(sx, dtype=self.count.dtype)).clamp_min(1)
            strata = ((self.pairA - m[:, None, :] * self.pairB[..., None]) ** 2 / n_src[..., None]).sum(1)
            n = self.count[:, None]  # the spp of the pixels around j (equal in a complete render)
            var = (sq - strata).clamp_min(0) * n / (n - 1).clamp_min(1) / (self._norm()[:, None] ** 2)
        return var.to(dtype).contiguous().view(h, w, 3)

    def sample_coefficients(self, chunk: ChunkResult, g: Tensor) -> Tensor:
        """∂(Σ_j g_j · I_j) / ∂L_i for a chunk's samples, (n, 3): g_j / count_j for the box,
        Σ_j g_j w_ij / S_w,j for a weighted film (the weights do not depend on parameters).
        g: (P, 3) per-pixel gradient of the loss."""
        if not self.weighted:
            return g[chunk.pix] / self.count.clamp_min(1)[chunk.pix, None].to(g.dtype)
        tgt, w, _ = self.film.window(chunk)
        c = g[tgt].double() * (w / self._norm()[tgt])[..., None]
        # (targets of zero weight do not take part: a non-finite g there must not reach the sample)
        c = torch.where((w != 0)[..., None], c, torch.zeros_like(c))
        return c.sum(1).to(g.dtype)

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        # (clone: a padded view's own entries only, not its storage's pads; see row_stride)
        weighted = {k: (None if getattr(self, k) is None else getattr(self, k).cpu().clone()) for k in self.WEIGHTED} \
            if self.weighted else None
        return {"sum": self.sum.detach().cpu().clone(), "sum2": None if self.sum2 is None else self.sum2.cpu().clone(),
                "weighted": weighted,
                "count": self.count.cpu(), "samples": self.samples, "invalid": self.invalid,
                "unslotted": self.unslotted,
                "discarded": dict(self.discarded), "rays_per_depth": list(self.rays_per_depth)}

    @staticmethod
    def from_state(st: dict, device="cpu") -> "Accumulator":
        acc = Accumulator(st["sum"].shape[0], device, st["sum2"] is not None)
        acc.sum = st["sum"].to(device)
        acc.sum2 = None if st["sum2"] is None else st["sum2"].to(device)
        acc.count = st["count"].to(device)
        if st.get("weighted") is not None:  # sums of a filtered film (merge and read only)
            acc.weighted = True
            for k, v in st["weighted"].items():
                setattr(acc, k, None if v is None else v.to(device))
            acc._views()
        acc.samples, acc.invalid = st["samples"], st["invalid"]
        acc.unslotted = st.get("unslotted", 0)
        acc.discarded, acc.rays_per_depth = dict(st["discarded"]), list(st["rays_per_depth"])
        return acc


@fused
def _splat_axes(rfilter, pos: Tensor, width: Tensor, height: Tensor):
    """splat_axes of a piece of samples, for the native loop (a fused stage): cand, f (n, 2, m),
    own (n, 2) -- width, height: the film size (0-d int64: inputs, so that one package serves
    every resolution); cand and own as int32, half the bytes to write and read back. (The cast is
    exact where it matters: own lies in the film or within the filter's radius of it, and a
    candidate of nonzero weight within k of own; one outside the film has weight 0, which the
    native loop skips before it reads the candidate.)"""
    cand, f, own = splat_axes(rfilter, pos, width, height)
    return cand.int(), f, own.int()


@fused
def _splat_rows(rfilter, pos: Tensor, L: Tensor, width: Tensor, height: Tensor, K: Optional[int]):
    """The rows a piece of samples adds to a splatted film (a fused stage, see mcrender.fused).

    pos (n, 2), L (n, 3) (detached) of the samples; width, height: the film size (0-d int64:
    inputs, so that one package serves every resolution); K: the footprint slots of the
    variance layer, or None without it. Every sample has Q = m² targets (its fixed window,
    `mcrender.filters.splat_window`), ordered target-major: entry q n + i is sample i's q-th.
    Returns G (C, Q n) float64 -- [w L (3), w, w L² (3), w², w² L (3), w² L² (3)] (C = 14), or
    [w L (3), w] without the variance layer (C = 4) --, the target pixels (Q n,) and their
    (pixel, slot) index j K + slot (None without the variance layer)."""
    pix, w, slot = splat_window(rfilter, pos, width, height)          # (n, Q) each
    w1 = w.T[None]                                                     # (1, Q, n)
    Lc = L.T[:, None, :]                                               # (3, 1, n) float64
    if K is None:
        G = torch.cat([w1 * Lc, w1])                                   # (4, Q, n)
        return G.reshape(4, -1), pix.T.reshape(-1), None
    w2, L2 = w1 * w1, Lc * Lc
    if torch.compiler.is_compiling():  # (one kernel writes G)
        G = torch.cat([w1 * Lc, w1, w1 * L2, w2, w2 * Lc, w2 * L2])    # (14, Q, n)
    else:  # (eager: each product written into its rows, no copy by cat)
        G = torch.empty(14, *w1.shape[1:], dtype=torch.float64, device=w.device)
        torch.mul(w1, Lc, out=G[0:3])
        G[3:4] = w1
        torch.mul(w1, L2, out=G[4:7])
        G[7:8] = w2
        torch.mul(w2, Lc, out=G[8:11])
        torch.mul(w2, L2, out=G[11:14])
    return G.reshape(14, -1), pix.T.reshape(-1), (pix * K + slot).T.reshape(-1)


class TailStats:
    """Heavy tails made visible, over the samples of one render in their order.

    max_sample: the largest single-sample contribution (mean over RGB); top_fraction: the share
    of the image's energy carried by the top 0.1% of samples (~0.001 for a flat integrand); the
    sample variance of the first and second half of the samples: for a finite-variance estimator
    they agree (doubling spp halves the variance of the mean), for a heavy tail they often
    differ by a large factor, and `settled` is False when they differ by more than 2×.
    """

    TOP = 1e-3

    def __init__(self, total_samples: int, device="cpu"):
        self.total = total_samples
        self.k = max(1, int(total_samples * self.TOP + 0.999))
        self.top = torch.zeros(0, dtype=torch.float64, device=device)
        self.seen = 0
        self.energy = 0.0
        self.max_sample = 0.0
        self.halves = [[0, 0.0, 0.0], [0, 0.0, 0.0]]  # count, Σx, Σx² per half

    def add(self, L: Tensor) -> None:
        Ld = L.detach()
        if Ld.shape[0] and tail_native.usable(Ld):  # (one native pass instead of ~12 of torch's)
            full = self.top.numel() >= self.k
            cut = max(0, min(Ld.shape[0], self.total // 2 - self.seen))
            mx, first, second, x_top = tail_native.tail_pass(Ld, cut, float(self.top[-1]) if full else None)
            self.max_sample = max(self.max_sample, mx)
            self._add_top(x_top)
            self._add_halves(((cut, *first), (Ld.shape[0] - cut, *second)))
            return
        if Ld.dim() == 2 and Ld.shape[1] == 3:  # (the columns summed: the same bits as mean(-1), 4x faster)
            x = ((Ld[:, 0].double() + Ld[:, 1].double()) + Ld[:, 2].double()) / 3
        else:
            x = Ld.to(torch.float64).mean(-1)
        if x.numel() == 0:
            return
        self.max_sample = max(self.max_sample, float(x.max()))
        if self.top.numel() >= self.k:  # (only samples above the k-th largest so far can enter the top k)
            x_top = x[x > self.top[-1]]
        else:
            x_top = x
        self._add_top(x_top)
        cut = max(0, min(x.numel(), self.total // 2 - self.seen))
        self._add_halves([(p.numel(), float(p.sum()), float(torch.dot(p, p))) if p.numel() else (0, 0.0, 0.0)
                          for p in (x[:cut], x[cut:])])

    def _add_halves(self, parts) -> None:
        """A chunk's (count, Σx, Σx²) in the render's first and second half of samples, added (and
        its samples counted as seen)."""
        for h, (k, s, s2) in enumerate(parts):
            if k:
                self.energy += s
                self.halves[h][0] += k
                self.halves[h][1] += s
                self.halves[h][2] += s2
            self.seen += k

    def _add_top(self, x_top: Tensor) -> None:
        """The k largest of the top so far and the candidates x_top (float64)."""
        if x_top.numel():
            self.top = torch.topk(torch.cat([self.top, x_top.to(self.top.device)]),
                                  min(self.k, self.top.numel() + x_top.numel())).values

    def _var(self, h) -> float:
        n, s, s2 = self.halves[h]
        return (s2 - s * s / n) / max(n - 1, 1) if n > 1 else float("nan")

    def summary(self) -> dict:
        v0, v1 = self._var(0), self._var(1)
        ratio = max(v0, v1) / min(v0, v1) if min(v0, v1) > 0 else (1.0 if v0 == v1 else float("inf"))
        enough = min(self.halves[0][0], self.halves[1][0]) >= 1000
        return {"max_sample": self.max_sample,
                "top_fraction": float(self.top.sum()) / self.energy if self.energy > 0 else 0.0,
                "variance_halves": [v0, v1], "settled": bool(not enough or ratio <= 2.0)}

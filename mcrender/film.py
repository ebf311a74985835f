"""The accumulator shared by `render`, the reference renderer and the gradient renderer.

Per pixel it keeps Σ L and (optionally) Σ L² in float64, so that long references do not drift,
and the number of samples taken; per render the samples dropped by cause and the rays traced at
each depth. Its state is plain tensors and numbers, so a checkpoint is `state_dict()`.

The per-pixel count includes dropped (non-finite) samples: a dropped sample contributes 0 to
the pixel mean, exactly as the render loop has always defined it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Optional

import torch
from torch import Tensor

from .integrators.contract import LiStats


@dataclass
class ChunkResult:
    """pix: (n,) pixel of each sample; L: (n, 3) radiance (dropped samples are 0);
    invalid: number of dropped samples; stats: the integrator's LiStats."""

    pix: Tensor
    L: Tensor
    invalid: int
    stats: LiStats


class Accumulator:
    """Running sums over the pixels of one image.

    Example:
        >>> acc = Accumulator(64 * 64, "cpu", moments=True)
        >>> acc.add(chunk)            # a ChunkResult
        >>> img = acc.mean(64, 64)    # (64, 64, 3) float32
    """

    def __init__(self, n_pixels: int, device="cpu", moments: bool = False):
        self.n_pixels = n_pixels
        self.sum = torch.zeros(n_pixels, 3, dtype=torch.float64, device=device)
        self.sum2 = torch.zeros(n_pixels, 3, dtype=torch.float64, device=device) if moments else None
        self.count = torch.zeros(n_pixels, dtype=torch.float64, device=device)
        self.samples = 0
        self.invalid = 0
        self.unslotted = 0  # sampler draws outside its pattern (see mcrender.samplers.base)
        self.discarded: Dict[str, int] = {}
        self.rays_per_depth: List[int] = []

    def add(self, chunk: ChunkResult) -> None:
        L = chunk.L.to(torch.float64)
        self.sum = self.sum.index_add(0, chunk.pix, L)
        if self.sum2 is not None:
            Ld = L.detach()
            self.sum2.index_add_(0, chunk.pix, Ld * Ld)
        self.count.index_add_(0, chunk.pix, torch.ones_like(self.count[:1]).expand(chunk.pix.shape[0]))
        self.samples += int(chunk.pix.shape[0])
        self.invalid += int(chunk.invalid)
        self.unslotted += int(chunk.stats.unslotted)
        self._add_stats(chunk.stats.discarded, chunk.stats.rays_per_depth)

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
        self.samples += other.samples
        self.invalid += other.invalid
        self.unslotted += other.unslotted
        self._add_stats(other.discarded, other.rays_per_depth)

    def _per_pixel(self, s: Tensor, h: int, w: int) -> Tensor:
        return (s / self.count.clamp_min(1)[:, None]).to(torch.float32).view(h, w, 3)

    def mean(self, h: int, w: int) -> Tensor:
        """(h, w, 3) mean radiance per pixel (float32; carries the graph if L did)."""
        return self._per_pixel(self.sum, h, w)

    def second_moment(self, h: int, w: int) -> Optional[Tensor]:
        """(h, w, 3) mean of squares per pixel, or None without moments."""
        return None if self.sum2 is None else self._per_pixel(self.sum2, h, w)

    # -- checkpoints -----------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"sum": self.sum.detach().cpu(), "sum2": None if self.sum2 is None else self.sum2.cpu(),
                "count": self.count.cpu(), "samples": self.samples, "invalid": self.invalid,
                "unslotted": self.unslotted,
                "discarded": dict(self.discarded), "rays_per_depth": list(self.rays_per_depth)}

    @staticmethod
    def from_state(st: dict, device="cpu") -> "Accumulator":
        acc = Accumulator(st["sum"].shape[0], device, st["sum2"] is not None)
        acc.sum = st["sum"].to(device)
        acc.sum2 = None if st["sum2"] is None else st["sum2"].to(device)
        acc.count = st["count"].to(device)
        acc.samples, acc.invalid = st["samples"], st["invalid"]
        acc.unslotted = st.get("unslotted", 0)
        acc.discarded, acc.rays_per_depth = dict(st["discarded"]), list(st["rays_per_depth"])
        return acc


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
        x = L.detach().to(torch.float64).mean(-1)
        if x.numel() == 0:
            return
        self.energy += float(x.sum())
        self.max_sample = max(self.max_sample, float(x.max()))
        self.top = torch.topk(torch.cat([self.top, x.to(self.top.device)]), min(self.k, self.top.numel() + x.numel())).values
        cut = max(0, min(x.numel(), self.total // 2 - self.seen))
        for h, part in ((0, x[:cut]), (1, x[cut:])):
            if part.numel():
                self.halves[h][0] += part.numel()
                self.halves[h][1] += float(part.sum())
                self.halves[h][2] += float((part * part).sum())
        self.seen += x.numel()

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

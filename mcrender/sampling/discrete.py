"""Sampling an index proportional to non-negative weights: CDF + binary search, O(log n)."""
from __future__ import annotations

import torch
from torch import Tensor

from ..errors import ParameterError

# tables up to this size are searched by comparing against every entry (a fused stage keeps it
# in its kernel: inductor has no lowering of searchsorted, which would split the stage there)
SMALL_TABLE = 8


def search_right(cdf: Tensor, v: Tensor) -> Tensor:
    """torch.searchsorted(cdf, v, right=True) for a non-decreasing 1D cdf: the number of
    entries <= v, NaN counting as above every entry (as searchsorted's binary search does);
    (N,) int64. Small tables by comparisons, the same indices.

    Example:
        >>> search_right(torch.tensor([0.25, 0.5, 1.0], dtype=torch.float64), torch.tensor([0.3, 0.5]).double())
        tensor([1, 2])
    """
    n = cdf.shape[0]
    if n <= SMALL_TABLE:
        return n - (cdf[None, :] > v[:, None]).sum(-1)
    return torch.searchsorted(cdf, v, right=True)


class DiscreteDistribution:
    """weights: (n,) non-negative, not all zero (detached: probabilities are sampling decisions).

    Example:
        >>> d = DiscreteDistribution(torch.tensor([1.0, 3.0]))
        >>> i = d.sample(torch.rand(8))  # (8,) int64, index 1 three times as likely
    """

    def __init__(self, weights: Tensor):
        w = weights.detach().to(torch.float64)
        if w.ndim != 1 or w.numel() == 0:
            raise ParameterError("DiscreteDistribution needs a non-empty 1D weight tensor")
        if bool((w < 0).any()) or not bool(torch.isfinite(w).all()):
            raise ParameterError("DiscreteDistribution weights must be finite and >= 0")
        total = w.sum()
        if total <= 0:
            raise ParameterError("DiscreteDistribution weights sum to zero")
        self.pmf_table = (w / total).to(weights.dtype if weights.is_floating_point() else torch.float32)
        cdf = torch.cumsum(w, 0) / total
        cdf[-1] = 1.0
        self.cdf = cdf
        self.n = w.numel()

    def sample(self, u: Tensor) -> Tensor:
        """u: (N,) in [0, 1). Returns (N,) int64 indices."""
        i = search_right(self.cdf.to(u.device), u.detach().to(torch.float64))
        # right=True skips zero-weight entries: their CDF interval is empty
        return i.clamp_max(self.n - 1)

    def pmf(self, i: Tensor) -> Tensor:
        return self.pmf_table.to(i.device)[i]

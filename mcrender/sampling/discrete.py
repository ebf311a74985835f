"""Sampling an index proportional to non-negative weights: CDF + binary search, O(log n)."""
from __future__ import annotations

import torch
from torch import Tensor

from ..errors import ParameterError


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
        i = torch.searchsorted(self.cdf.to(u.device), u.detach().to(torch.float64), right=True)
        # right=True skips zero-weight entries: their CDF interval is empty
        return i.clamp_max(self.n - 1)

    def pmf(self, i: Tensor) -> Tensor:
        return self.pmf_table.to(i.device)[i]

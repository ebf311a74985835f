"""Russian roulette (the notes' eq. 8-12): a path survives with probability q and its throughput
is divided by q, so that the estimator stays unbiased: E[β'] = q · β / q = β."""
from __future__ import annotations

from torch import Tensor


def roulette(β: Tensor, q: Tensor, u: Tensor):
    """β: (N, 3) throughput, q: (N,) survival probability, u: (N,) uniforms.
    Returns (β / q where the path survives, survive (N,) bool)."""
    survive = u < q
    return β / q.where(survive, q.new_ones(())).unsqueeze(-1), survive

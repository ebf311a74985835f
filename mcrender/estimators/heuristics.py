"""Multiple importance sampling weights (eq. 15-18) as pure functions of pdf tensors.

Every function takes q = (N, K): the count-weighted densities n_k p_k(x) of K techniques at the
same samples x (solid angle), and returns (N, K) weights. A technique with q = inf is a Dirac
delta: it takes weight 1 (shared equally if several are) and the others 0. Weights sum to 1
wherever some q > 0 (eq. 16-17), so the combined estimator stays unbiased; rows that are all 0
get weight 0. No squaring of raw pdfs: ratios keep huge densities from overflowing.
"""
from __future__ import annotations

import torch
from torch import Tensor

HEURISTICS = ("balance", "power", "mean", "maximum", "cutoff")


def _delta_split(q: Tensor):
    inf = torch.isinf(q)
    has = inf.any(-1, keepdim=True)
    w_delta = inf.to(q.dtype) / inf.sum(-1, keepdim=True).clamp_min(1).to(q.dtype)
    return has, w_delta


def _finish(q: Tensor, w: Tensor) -> Tensor:
    has, w_delta = _delta_split(q)
    w = torch.where(has, w_delta, w)
    w = torch.where(torch.isfinite(w), w, torch.zeros_like(w))
    return w


def balance(q: Tensor) -> Tensor:
    """Balance heuristic, eq. (18): w_i = n_i p_i / Σ_k n_k p_k."""
    return power(q, 1.0)


def _power2(q: Tensor, beta: float) -> Tensor:
    """Two techniques (the common case): w_0 = 1 / (1 + (q_1 / q_0)^β), without (N, K, K) ratios."""
    qf = torch.where(torch.isinf(q), torch.zeros_like(q), q)
    q0, q1 = qf[:, 0], qf[:, 1]
    r = q1 / torch.where(q0 > 0, q0, torch.ones_like(q0))
    w0 = torch.where(q0 > 0, 1.0 / (1.0 + r ** beta), torch.zeros_like(q0))
    w1 = torch.where(q1 > 0, torch.where(q0 > 0, 1.0 - w0, torch.ones_like(q0)), torch.zeros_like(q0))
    return _finish(q, torch.stack([w0, w1], -1))


def power(q: Tensor, beta: float = 2.0) -> Tensor:
    """Power heuristic: w_i = (n_i p_i)^β / Σ_k (n_k p_k)^β, as 1 / Σ_k (q_k / q_i)^β."""
    if q.shape[-1] == 2 and q.ndim == 2:
        return _power2(q, beta)
    qf = torch.where(torch.isinf(q), torch.zeros_like(q), q)
    qi = qf.unsqueeze(-1)  # (N, K, 1)
    ratio = qf.unsqueeze(-2) / torch.where(qi > 0, qi, torch.ones_like(qi))  # (N, K, K): q_k / q_i
    w = 1.0 / (ratio ** beta).sum(-1)
    w = torch.where(qf > 0, w, torch.zeros_like(w))
    return _finish(q, w)


def mean(q: Tensor) -> Tensor:
    """Arithmetic mean w_i = 1/n (the notes' poor choice), over the techniques that can produce x."""
    pos = (q > 0).to(q.dtype)
    return _finish(q, pos / pos.sum(-1, keepdim=True).clamp_min(1))


def maximum(q: Tensor) -> Tensor:
    """Maximum heuristic: the technique with the largest density takes all (ties: lowest index)."""
    qf = torch.where(torch.isinf(q), torch.zeros_like(q), q)
    best = qf.argmax(-1, keepdim=True)
    w = torch.zeros_like(q).scatter_(-1, best, 1.0)
    w = torch.where((qf > 0).any(-1, keepdim=True), w, torch.zeros_like(w))
    return _finish(q, w)


def cutoff(q: Tensor, alpha: float = 0.1) -> Tensor:
    """Cutoff heuristic (Veach): techniques below α · max are dropped, the rest balanced."""
    qf = torch.where(torch.isinf(q), torch.zeros_like(q), q)
    qmax = qf.amax(-1, keepdim=True)
    keep = qf >= alpha * qmax
    qn = qf / torch.where(qmax > 0, qmax, torch.ones_like(qmax))  # in [0, 1]: sums cannot overflow
    qk = torch.where(keep, qn, torch.zeros_like(qn))
    s = qk.sum(-1, keepdim=True)
    w = torch.where(s > 0, qk / torch.where(s > 0, s, torch.ones_like(s)), torch.zeros_like(qk))
    return _finish(q, w)


def mis_weights(q: Tensor, heuristic: str = "power", beta: float = 2.0, cutoff_alpha: float = 0.1) -> Tensor:
    """Dispatch by name; q: (N, K) count-weighted densities -> (N, K) weights."""
    if heuristic == "balance":
        return balance(q)
    if heuristic == "power":
        return power(q, beta)
    if heuristic == "mean":
        return mean(q)
    if heuristic == "maximum":
        return maximum(q)
    if heuristic == "cutoff":
        return cutoff(q, cutoff_alpha)
    raise ValueError(f"unknown MIS heuristic {heuristic!r}; choose one of {HEURISTICS}")


def weight_of_first(q_self: Tensor, q_other: Tensor, heuristic: str = "power", beta: float = 2.0,
                    cutoff_alpha: float = 0.1) -> Tensor:
    """Two-technique shorthand: weight of the technique that drew the sample, (N,)."""
    return mis_weights(torch.stack([q_self, q_other], -1), heuristic, beta, cutoff_alpha)[:, 0]

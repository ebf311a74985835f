"""Multiple importance sampling weights (eq. 15-18) as pure functions of pdf tensors.

`HEURISTICS` (mcrender.registry) is the name -> function table. Every heuristic takes
q = (N, K): the count-weighted densities n_k p_k(x) of K techniques at the same samples x (solid
angle), plus keyword options it declares (`beta`, `cutoff_alpha`, ...), and returns (N, K)
weights. A technique with q = inf is a Dirac delta: it takes weight 1 (shared equally if several
are) and the others 0. Weights sum to 1 wherever some q > 0 (eq. 16-17), so the combined
estimator stays unbiased; rows that are all 0 get weight 0. No squaring of raw pdfs: ratios keep
huge densities from overflowing.

`mis_weight` is the one place where a technique's weight is formed from its own and the other
techniques' densities and counts; every estimator and integrator calls it.

A research heuristic registers like the built-in ones and is then a valid `heuristic` in
estimator configs, YAML, studies and on the command line:

    >>> @HEURISTICS.register(name="sqrt")
    ... def sqrt_heuristic(q):
    ...     return mis_weights(q.sqrt(), "balance")
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from ..errors import InputError
from ..registry import HEURISTICS, keyword_options


def _delta_split(q: Tensor):
    inf = torch.isinf(q)
    has = inf.any(-1, keepdim=True)
    w_delta = inf.to(q.dtype) / inf.sum(-1, keepdim=True).clamp_min(1).to(q.dtype)
    return has, w_delta


def finish(q: Tensor, w: Tensor) -> Tensor:
    """Deltas (q = inf) take all the weight; non-finite weights become 0."""
    has, w_delta = _delta_split(q)
    w = torch.where(has, w_delta, w)
    return torch.where(torch.isfinite(w), w, torch.zeros_like(w))


def _finite(q: Tensor) -> Tensor:
    return torch.where(torch.isinf(q), torch.zeros_like(q), q)


@HEURISTICS.register(name="balance")
def balance(q: Tensor) -> Tensor:
    """Balance heuristic, eq. (18): w_i = n_i p_i / Σ_k n_k p_k."""
    return power(q, beta=1.0)


def _power2(q: Tensor, beta: float) -> Tensor:
    """Two techniques (the common case): w_0 = 1 / (1 + (q_1 / q_0)^β), without (N, K, K) ratios."""
    qf = _finite(q)
    q0, q1 = qf[:, 0], qf[:, 1]
    r = q1 / torch.where(q0 > 0, q0, torch.ones_like(q0))
    w0 = torch.where(q0 > 0, 1.0 / (1.0 + r ** beta), torch.zeros_like(q0))
    w1 = torch.where(q1 > 0, torch.where(q0 > 0, 1.0 - w0, torch.ones_like(q0)), torch.zeros_like(q0))
    return finish(q, torch.stack([w0, w1], -1))


@HEURISTICS.register(name="power")
def power(q: Tensor, beta: float = 2.0) -> Tensor:
    """Power heuristic: w_i = (n_i p_i)^β / Σ_k (n_k p_k)^β, as 1 / Σ_k (q_k / q_i)^β."""
    if q.shape[-1] == 2 and q.ndim == 2:
        return _power2(q, beta)
    qf = _finite(q)
    qi = qf.unsqueeze(-1)  # (N, K, 1)
    ratio = qf.unsqueeze(-2) / torch.where(qi > 0, qi, torch.ones_like(qi))  # (N, K, K): q_k / q_i
    w = 1.0 / (ratio ** beta).sum(-1)
    w = torch.where(qf > 0, w, torch.zeros_like(w))
    return finish(q, w)


@HEURISTICS.register(name="mean")
def mean(q: Tensor) -> Tensor:
    """Arithmetic mean w_i = 1/n (the notes' poor choice), over the techniques that can produce x."""
    pos = (q > 0).to(q.dtype)
    return finish(q, pos / pos.sum(-1, keepdim=True).clamp_min(1))


@HEURISTICS.register(name="maximum")
def maximum(q: Tensor) -> Tensor:
    """Maximum heuristic: the technique with the largest density takes all (ties: lowest index)."""
    qf = _finite(q)
    best = qf.argmax(-1, keepdim=True)
    w = torch.zeros_like(q).scatter_(-1, best, 1.0)
    w = torch.where((qf > 0).any(-1, keepdim=True), w, torch.zeros_like(w))
    return finish(q, w)


@HEURISTICS.register(name="cutoff")
def cutoff(q: Tensor, cutoff_alpha: float = 0.1) -> Tensor:
    """Cutoff heuristic (Veach): techniques below α · max are dropped, the rest balanced."""
    qf = _finite(q)
    qmax = qf.amax(-1, keepdim=True)
    keep = qf >= cutoff_alpha * qmax
    qn = qf / torch.where(qmax > 0, qmax, torch.ones_like(qmax))  # in [0, 1]: sums cannot overflow
    qk = torch.where(keep, qn, torch.zeros_like(qn))
    s = qk.sum(-1, keepdim=True)
    w = torch.where(s > 0, qk / torch.where(s > 0, s, torch.ones_like(s)), torch.zeros_like(qk))
    return finish(q, w)


def mis_weights(q: Tensor, heuristic: str = "power", **options) -> Tensor:
    """Weights of all K techniques by heuristic name; q: (N, K) -> (N, K).

    options: keyword options (beta, cutoff_alpha, ...); each heuristic receives those it declares.
    """
    fn = HEURISTICS.get(heuristic)
    accepted = keyword_options(fn)
    return fn(q, **{k: v for k, v in options.items() if k in accepted})


def mis_weight(*, pdf: Tensor, count: float = 1.0, other_pdfs: Sequence[Tensor] = (),
               other_counts: Sequence[float] = (), is_delta: Tensor | None = None,
               heuristic: str = "power", **options) -> Tensor:
    """The MIS weight of the technique that drew each sample, (N,), detached.

    pdf: (N,) its solid-angle density at the sample; count: its sample count n (or its selection
    probability c for one-sample MIS); other_pdfs / other_counts: the densities the competing
    techniques assign to the same samples and their counts; is_delta: (N,) samples drawn from a
    Dirac delta (no other technique can produce them: weight 1).
    """
    if len(other_pdfs) != len(other_counts):
        raise InputError("mis_weight: other_pdfs and other_counts differ in length")
    q = count * pdf.detach()
    if is_delta is not None:
        q = torch.where(is_delta, torch.full_like(q, float("inf")), q)
    qs = torch.stack([q] + [c * p.detach() for p, c in zip(other_pdfs, other_counts)], -1)
    w = mis_weights(qs, heuristic, **options)[:, 0]
    # a NaN density must not vanish as a zero weight: it propagates to the contribution, where
    # the integrator counts it (LiStats.check)
    return torch.where(torch.isnan(qs).any(-1), torch.full_like(w, float("nan")), w)

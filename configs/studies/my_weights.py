"""A user-defined MIS heuristic, named from a study config as `heuristic: my_weights:cubic`."""
import torch

from mcrender.estimators.heuristics import finish


def cubic(q):
    """w_i = q_i³ / Σ_k q_k³ (q_i = n_i p_i; the power heuristic with β = 3)."""
    q3 = torch.where(torch.isinf(q), torch.zeros_like(q), q) ** 3
    s = q3.sum(-1, keepdim=True)
    return finish(q, q3 / torch.where(s > 0, s, torch.ones_like(s)))  # deltas take all the weight

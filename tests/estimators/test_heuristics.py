import pytest
import torch

from mcrender.errors import ConfigError
from mcrender.estimators.heuristics import HEURISTICS, mis_weights


def random_q(n=20000, k=3):
    g = torch.Generator().manual_seed(0)
    q = torch.rand(n, k, generator=g) * 10 ** (torch.randint(-30, 30, (n, k), generator=g).float())
    r = torch.rand(n, k, generator=g)
    q = torch.where(r < 0.1, torch.zeros_like(q), q)
    q = torch.where((r > 0.1) & (r < 0.13), torch.full_like(q, 3e38), q)  # near float32 max
    q = torch.where(r > 0.97, torch.full_like(q, float("inf")), q)  # deltas
    return q


@pytest.mark.parametrize("h", HEURISTICS)
@pytest.mark.parametrize("k", [2, 3])
def test_weights_sum_to_one_and_are_finite(h, k):
    q = random_q(k=k)
    w = mis_weights(q, h, beta=2.0)
    assert torch.isfinite(w).all() and (w >= 0).all() and (w <= 1 + 1e-6).all()
    s = w.sum(-1)
    some = (q > 0).any(-1)
    assert torch.allclose(s[some], torch.ones_like(s[some]), atol=1e-5)
    assert (s[~some] == 0).all()
    # a technique that cannot produce x gets no weight; a delta takes it all
    assert (w[q == 0] == 0).all()
    has_inf = torch.isinf(q).any(-1)
    assert (w[has_inf][~torch.isinf(q[has_inf])] == 0).all()


def test_known_values():
    q = torch.tensor([[1.0, 3.0]])
    assert torch.allclose(mis_weights(q, "balance"), torch.tensor([[0.25, 0.75]]))
    assert torch.allclose(mis_weights(q, "power"), torch.tensor([[0.1, 0.9]]))
    assert torch.allclose(mis_weights(q, "power", beta=3.0), torch.tensor([[1 / 28, 27 / 28]]))
    assert torch.allclose(mis_weights(q, "mean"), torch.tensor([[0.5, 0.5]]))
    assert torch.allclose(mis_weights(q, "maximum"), torch.tensor([[0.0, 1.0]]))
    assert torch.allclose(mis_weights(torch.tensor([[1.0, 3.0, 0.2]]), "cutoff", cutoff_alpha=0.1),
                          torch.tensor([[0.25, 0.75, 0.0]]))
    # huge densities: squares would overflow float32, ratios do not
    assert torch.allclose(mis_weights(torch.tensor([[1e30, 3e30]]), "power"), torch.tensor([[0.1, 0.9]]))
    with pytest.raises(ConfigError):
        mis_weights(q, "median")


def test_gradcheck_heuristics():
    q = torch.tensor([[0.3, 1.2, 0.7], [2.0, 0.1, 5.0]], dtype=torch.float64, requires_grad=True)
    for h in ("balance", "power"):
        assert torch.autograd.gradcheck(lambda x: mis_weights(x, h), (q,))

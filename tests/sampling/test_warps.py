"""χ² goodness-of-fit of every warp against its pdf (Šidák-corrected over this module)."""
import math

import pytest
import torch

from mcrender.sampling import DiscreteDistribution
from mcrender.sampling import warps as W
from mcrender.sampling.ggx import (
    ggx_pdf_normal,
    ggx_pdf_visible,
    ggx_sample_normal,
    ggx_sample_visible,
)
from mcrender.testing import chi2_sphere_test

N_TESTS = 20
N = 1_000_000


def check(sample, pdf, **kw):
    r = chi2_sphere_test(sample, pdf, n=N, n_tests=N_TESTS, **kw)
    assert r.passed, str(r)
    return r


def test_uniform_hemisphere():
    r = check(lambda n: (W.sample_uniform_hemisphere(torch.rand(n, 2)), None), W.pdf_uniform_hemisphere)
    assert abs(r.integral - 1) < 1e-3


def test_cosine_hemisphere():
    r = check(lambda n: (W.sample_cosine_hemisphere(torch.rand(n, 2)), None), W.pdf_cosine_hemisphere)
    assert abs(r.integral - 1) < 1e-3


def test_uniform_sphere():
    r = check(lambda n: (W.sample_uniform_sphere(torch.rand(n, 2)), None), W.pdf_uniform_sphere)
    assert abs(r.integral - 1) < 1e-3


@pytest.mark.parametrize("cos_max", [0.0, 0.9, 0.999])
def test_uniform_cone(cos_max):
    tm = min(math.pi, 2 * math.acos(cos_max))  # the cone edge on a cell boundary
    r = check(lambda n: (W.sample_uniform_cone(torch.rand(n, 2), cos_max), None),
              lambda w: W.pdf_uniform_cone(w, cos_max), theta_max=tm, res_theta=32, res_phi=64)
    assert abs(r.integral - 1) < 2e-3


@pytest.mark.parametrize("n_exp", [1.0, 10.0, 100.0, 1000.0])
def test_power_cosine(n_exp):
    tm = min(math.pi / 2, 6.0 / math.sqrt(n_exp + 1))
    r = check(lambda n: (W.sample_power_cosine(torch.rand(n, 2), n_exp), None),
              lambda w: W.pdf_power_cosine(w, n_exp), theta_max=tm)
    assert abs(r.integral - 1) < 2e-3


@pytest.mark.parametrize("alpha", [0.01, 0.1, 0.5, 1.0])
def test_ggx_normal_sampling(alpha):
    a = torch.tensor(alpha)
    tm = min(math.pi / 2, 12 * alpha)
    check(lambda n: (ggx_sample_normal(torch.rand(n, 2), a), None), lambda m: ggx_pdf_normal(m, a),
          theta_max=tm)


@pytest.mark.parametrize("alpha,theta", [(0.01, 0.5), (0.1, 1.2), (0.5, 0.3), (1.0, 1.5)])
def test_ggx_visible_normals(alpha, theta):
    a = torch.tensor(alpha)
    v = torch.tensor([[math.sin(theta), 0.0, math.cos(theta)]])
    tm = min(math.pi / 2, 12 * alpha)
    r = check(lambda n: (ggx_sample_visible(v.expand(n, 3), torch.rand(n, 2), a), None),
              lambda m: ggx_pdf_visible(v.expand(m.shape[0], 3), m, a), theta_max=tm)
    if tm == math.pi / 2:
        assert abs(r.integral - 1) < 5e-3


def test_uniform_triangle_is_uniform():
    """Counts in the k² congruent sub-triangles of a regular subdivision are multinomial."""
    from scipy.stats import chisquare
    k, n = 16, 400_000
    b = W.sample_uniform_triangle(torch.rand(n, 2)).double()
    assert (b >= 0).all() and (b.sum(-1) <= 1 + 1e-6).all()
    x, y = b[:, 0] * k, b[:, 1] * k
    i, j = x.floor().clamp_max(k - 1), y.floor().clamp_max(k - 1)
    upper = ((x - i) + (y - j)) > 1
    cell = (i * k + j) * 2 + upper.long()
    counts = torch.bincount(cell.long(), minlength=2 * k * k).double()
    # cells with i + j >= k (outside the simplex) must be empty; the rest are k² cells
    ii, jj = torch.meshgrid(torch.arange(k), torch.arange(k), indexing="ij")
    lower_ok = (ii + jj <= k - 1).reshape(-1)
    upper_ok = (ii + jj <= k - 2).reshape(-1)
    valid = torch.stack([lower_ok, upper_ok], -1).reshape(-1)
    assert counts[~valid].sum() == 0
    obs = counts[valid]
    assert obs.numel() == k * k
    p = chisquare(obs.numpy()).pvalue
    assert p > 1 - (1 - 0.01) ** (1 / N_TESTS)


def test_discrete_distribution():
    from scipy.stats import chisquare
    w = torch.tensor([0.0, 1.0, 3.0, 0.0, 6.0, 0.5])
    d = DiscreteDistribution(w)
    i = d.sample(torch.rand(200_000))
    counts = torch.bincount(i, minlength=6).double()
    assert counts[0] == 0 and counts[3] == 0
    nz = w > 0
    wd = w[nz].double()
    exp = wd / wd.sum() * counts[nz].sum()
    assert chisquare(counts[nz].numpy(), exp.numpy()).pvalue > 1 - (1 - 0.01) ** (1 / N_TESTS)
    assert torch.allclose(d.pmf(torch.arange(6)), w / w.sum())
    # O(log n): works for a million weights
    big = DiscreteDistribution(torch.rand(1_000_000))
    assert big.sample(torch.rand(1000)).max() < 1_000_000


@pytest.mark.parametrize("n", [1, 2, 5, 8, 9, 40])
def test_small_tables_are_searched_as_searchsorted_does(n):
    """search_right (comparisons up to SMALL_TABLE entries, binary search above) returns
    torch.searchsorted(right=True)'s indices: ties, repeated entries (zero weights), the ends,
    values outside [0, 1] and NaN (above every entry) included; under a trace too."""
    from mcrender.sampling.discrete import search_right
    g = torch.Generator().manual_seed(n)
    cdf = torch.rand(n, generator=g, dtype=torch.float64).sort().values
    cdf[-1] = 1.0
    if n > 2:
        cdf[1] = cdf[0]  # (a zero-weight entry)
    v = torch.cat([torch.rand(5000, generator=g, dtype=torch.float64), cdf,
                   torch.tensor([float("nan"), 0.0, 1.0, -1.0, 2.0], dtype=torch.float64)])
    want = torch.searchsorted(cdf, v, right=True)
    assert torch.equal(search_right(cdf, v), want)
    assert torch.equal(torch.compile(search_right, backend="aot_eager")(cdf, v), want)

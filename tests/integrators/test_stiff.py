"""Stiff cases: furnaces of albedo 0.99 and 0.999 with the notes' roulette (paths of ~100 and
~1000 bounces, no truncation), and float64 film accumulation that does not drift."""
import math

import pytest
import torch

from mcrender.film import Accumulator, ChunkResult
from mcrender.integrators import LiStats
from mcrender.render import render
from tests.helpers import furnace


@pytest.mark.parametrize("albedo,spp", [(0.99, 1024), (0.999, 64)])
def test_high_albedo_furnace_is_exact_without_truncation(albedo, spp):
    """L = Le / (1 - a) = 100 and 1000: unlimited depth ends by roulette alone (no cap, nothing
    discarded); z-test at 4σ (false-failure probability 6e-5 per case)."""
    scene = furnace(albedo, 1.0, res=2)
    res = render(scene, {"type": "path", "estimator": "bsdf", "rr": "albedo", "rr_depth": 0, "max_depth": -1},
                 spp=spp, seed=3, moments=True)
    mean = float(res.image.double().mean())
    se = math.sqrt((float(res.second_moment.double().mean()) - mean ** 2) / res.samples)
    assert abs(mean - 1 / (1 - albedo)) < 4 * se, (mean, se)
    assert res.discarded == {} and res.invalid == 0
    assert len(res.rays_per_depth) > 5 / (1 - albedo)  # the long tail was followed, not cut


def test_float64_film_does_not_drift_over_1e8_samples():
    acc = Accumulator(4, "cpu")
    x = torch.full((1_000_000, 3), 0.1, dtype=torch.float32)
    pix = torch.arange(1_000_000) % 4
    for _ in range(100):
        acc.add(ChunkResult(pix, x, 0, LiStats()))
    img = acc.mean(2, 2).double()
    exact = float(torch.tensor(0.1, dtype=torch.float32))
    assert acc.samples == 10 ** 8
    assert ((acc.sum / acc.count[:, None]) / exact - 1).abs().max() < 1e-6
    assert (img / exact - 1).abs().max() < 1e-6


def test_tail_measures_of_a_flat_and_a_heavy_tailed_stream():
    from mcrender.film import TailStats
    g = torch.Generator().manual_seed(0)
    n = 200_000
    flat = TailStats(n)
    flat.add(torch.rand(n, 3, generator=g) * 0 + 1.0)  # a constant integrand
    s = flat.summary()
    assert s["settled"] and abs(s["top_fraction"] - 1e-3) < 1e-6 and s["max_sample"] == 1.0
    pareto = TailStats(n)  # Pareto(α = 1.1): finite mean, infinite variance
    u = torch.rand(n, generator=g, dtype=torch.float64)
    x = u.pow(-1 / 1.1)
    pareto.add(x[:, None].expand(n, 3).float())
    s = pareto.summary()
    assert not s["settled"] and s["top_fraction"] > 0.1
    uniform = TailStats(n)
    uniform.add(torch.rand(n, 3, generator=g))
    assert uniform.summary()["settled"]


def test_tail_measures_do_not_depend_on_the_chunking():
    """A heavy-tailed stream added in 9 uneven pieces gives the summary of the stream added at
    once, and its top fraction is that of a topk over every sample (the pieces' pre-filter
    against the k-th largest so far drops no sample of the top)."""
    from mcrender.film import TailStats
    g = torch.Generator().manual_seed(4)
    n = 100_000
    x = torch.rand(n, generator=g, dtype=torch.float64).pow(-1 / 1.5)
    L = torch.stack([x, 0.5 * x, 2 * x], -1).float()
    whole, parts = TailStats(n), TailStats(n)
    whole.add(L)
    for piece in torch.tensor_split(L, [500, 510, 20_000, 20_001, 50_000, 61_000, 90_000, 99_990]):
        parts.add(piece)
    a, b = whole.summary(), parts.summary()
    xm = L.double().mean(-1)
    exact = float(torch.topk(xm, whole.k).values.sum() / xm.sum())
    assert abs(a["top_fraction"] - exact) < 1e-12 * exact and abs(b["top_fraction"] - exact) < 1e-12 * exact
    assert a["max_sample"] == b["max_sample"] == float(xm.max())
    assert all(abs(u - v) < 1e-9 * abs(u) for u, v in zip(a["variance_halves"], b["variance_halves"]))


def test_render_reports_its_tails():
    res = render(furnace(0.5, 1.0, res=4), {"type": "path", "estimator": "bsdf", "max_depth": 3, "rr": "none"},
                 spp=1024, seed=0)
    t = res.tails
    assert t["settled"] and abs(t["max_sample"] - 1.75) < 1e-5  # every path: 1 + 0.5 + 0.25
    assert abs(t["top_fraction"] - 17 / 16384) < 1e-6  # the top ceil(0.1%) = 17 of 16384 equal samples

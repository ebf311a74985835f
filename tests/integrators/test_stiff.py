"""Stiff cases: furnaces of albedo 0.99 and 0.999 with the notes' roulette (paths of ~100 and
~1000 bounces, no truncation), and float64 film accumulation that does not drift."""
import math

import pytest
import torch

from mcrender.film import Accumulator, ChunkResult
from mcrender.integrators import LiStats
from mcrender.render import render
from tests.helpers import furnace


@pytest.mark.parametrize("albedo,spp", [(0.99, 1024), (0.999, 96)])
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

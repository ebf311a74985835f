"""The integrator contract, generated from the registry: every registered integrator, built
from its parameter table's defaults, returns (L (N, 3), LiStats) from Li and renders a white
furnace's directly visible part exactly; the scene and sampler satisfy the written protocols."""
import pytest
import torch

from mcrender.integrators import (
    INTEGRATORS,
    LiStats,
    SamplerLike,
    SceneLike,
    make_integrator,
)
from mcrender.sampler import Sampler
from tests.helpers import furnace


def test_scene_and_sampler_satisfy_the_protocols():
    assert isinstance(furnace(), SceneLike)
    assert isinstance(Sampler(0), SamplerLike)


@pytest.mark.parametrize("name", list(INTEGRATORS))
def test_li_returns_radiance_and_stats(name):
    scene = furnace(albedo=0.0, Le=1.5)  # black walls: every estimator sees exactly Le
    integ = make_integrator(name)
    assert {p.name for p in type(integ).parameters} >= {"estimator", "max_depth"}
    rays = scene.camera.sample_rays(torch.arange(16), torch.full((16, 2), 0.5))
    L, stats = integ.Li(scene, rays, Sampler(0))
    assert isinstance(stats, LiStats) and stats.rays_per_depth[0] == 16
    assert L.shape == (16, 3) and torch.allclose(L, torch.full_like(L, 1.5))

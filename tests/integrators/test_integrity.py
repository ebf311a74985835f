"""Every number honest: estimator fields are honoured or refused before any work, and every
non-finite value is counted by cause and depth (or raised in strict mode)."""
import math

import pytest
import torch

from mcrender.bsdf import Lambertian
from mcrender.errors import ConfigError, NumericalError
from mcrender.estimators import EstimatorConfig, estimator_config
from mcrender.integrators import make_integrator
from mcrender.render import render
from tests.helpers import cornell, furnace

A, LE = 0.6, 1.0  # furnace: L = Le / (1 - a) = 2.5


def block_z(a, b, block=2):
    """z-scores of block means of two independent renders (with moments)."""
    H, W, _ = a.image.shape
    blk = lambda x: x.double().reshape(H // block, block, W // block, block, 3).mean((1, 3))  # noqa: E731
    var = (blk(a.variance_of_mean()) + blk(b.variance_of_mean())) / block ** 2
    return (blk(a.image) - blk(b.image)) / var.clamp_min(1e-20).sqrt()


@pytest.mark.parametrize("other", ["mis_onesample", {"preset": "mis", "n_light": 4},
                                   {"preset": "mis_balance", "n_light": 3}])
def test_path_honours_one_sample_and_light_counts(other):
    """Different images from mis_balance / mis (so the fields are read), same expectation."""
    scene = cornell(res=8)
    base = "mis_balance" if other == "mis_onesample" else "mis"
    a = render(scene, {"type": "path", "max_depth": 4, "estimator": base}, spp=256, seed=1, moments=True)
    b = render(scene, {"type": "path", "max_depth": 4, "estimator": other}, spp=256, seed=1, moments=True)
    assert not torch.allclose(a.image, b.image, rtol=1e-3)
    z = block_z(a, b)
    # 48 block-channels, family-wise false alarm < 1e-3 at |z| < 4.3
    assert z.abs().max() < 4.3, z.abs().max()


def test_one_sample_and_light_counts_in_the_furnace():
    scene = furnace(A, LE)
    for est in ("mis_onesample", {"preset": "mis", "n_light": 3}, {"preset": "light", "n_light": 2}):
        res = render(scene, {"type": "path", "estimator": est, "rr": "albedo", "rr_depth": 0}, spp=64,
                     seed=2, moments=True)
        mean = float(res.image.double().mean())
        se = float(res.variance_of_mean().double().sum().sqrt()) / res.image.numel()
        assert abs(mean - LE / (1 - A)) < 4.5 * se, (est, mean, se)


@pytest.mark.parametrize("spec,match", [
    ({"one_sample": True, "heuristic": None}, "one_sample"),
    ({"preset": "bsdf", "heuristic": "power"}, "heuristic"),
    ({"preset": "light", "n_dir": 3}, "n_dir"),
    ({"preset": "bsdf", "n_light": 2}, "n_light"),
    ({"preset": "mis", "light_prob": 0.3}, "light_prob"),
    ({"preset": "mis_balance", "beta": 3.0}, "beta"),
    ({"preset": "mis", "cutoff_alpha": 0.2}, "cutoff_alpha"),
    ({"preset": "mis_onesample", "n_light": 2}, "one_sample"),
])
def test_ignored_fields_are_refused(spec, match):
    with pytest.raises(ConfigError, match=match):
        estimator_config(spec)


def test_integrators_refuse_what_they_cannot_do():
    with pytest.raises(ConfigError, match="distribution"):
        make_integrator({"type": "path", "estimator": {"preset": "mis", "n_dir": 2}})
    with pytest.raises(ConfigError, match="n_dir = 0"):
        make_integrator({"type": "path", "estimator": {"preset": "mis", "n_dir": 0}})
    with pytest.raises(ConfigError, match="n_light = 0"):
        estimator_config({"preset": "mis", "n_light": 0})
    with pytest.raises(ConfigError, match="whole number"):
        estimator_config({"preset": "mis", "n_light": 2.5})
    with pytest.raises(ConfigError, match="never ends"):
        make_integrator({"type": "path", "rr": "none", "max_depth": -1})
    with pytest.raises(ConfigError, match="one bounce"):
        make_integrator({"type": "direct", "max_depth": 5})
    assert EstimatorConfig(one_sample=True, heuristic="balance").one_sample


def test_scene_light_sampling_option_is_refused(tmp_path):
    from mcrender.scene import load_scene
    p = tmp_path / "s.yaml"
    p.write_text("options: {light_sampling: area}\nshapes: [{type: rectangle}]\n")
    with pytest.raises(ConfigError, match="estimator"):
        load_scene(p)


class NaNLambertian(Lambertian):
    """The sample weight is NaN where u1 < 0.3; `injected` counts them."""

    injected = 0

    def sample_local(self, wo, u1, u2):
        s = super().sample_local(wo, u1, u2)
        bad = (u1 < 0.3)[:, None]
        NaNLambertian.injected += int(bad.sum())
        return type(s)(s.wi, torch.where(bad, float("nan"), s.weight), s.pdf, s.is_delta, s.eta)


@pytest.mark.parametrize("est", ["bsdf", "mis"])
def test_injected_nan_is_counted_exactly_by_cause(est):
    scene = furnace(A, LE, res=4)
    scene.bsdfs["wall"] = scene.bsdf_table.bsdfs[0] = NaNLambertian(A)
    integ = {"type": "path", "estimator": est, "max_depth": 3}
    NaNLambertian.injected = 0
    res = render(scene, integ, spp=64, seed=5)
    n_bad = sum(v for k, v in res.discarded.items() if k.startswith("bsdf_weight@"))
    assert n_bad == NaNLambertian.injected > 0  # exactly the injected ones, by cause and depth
    assert set(res.discarded) == {"bsdf_weight@0", "bsdf_weight@1"}
    # every flagged path voids its sample: invalid = samples with a NaN weight at depth 0 or 1
    assert res.invalid == n_bad
    assert torch.isfinite(res.image).all()
    # the expected fraction of NaN weights per vertex is P(u1 < 0.3) = 0.3
    frac0 = res.discarded["bsdf_weight@0"] / res.samples
    assert abs(frac0 - 0.3) < 4 * math.sqrt(0.3 * 0.7 / res.samples)
    with pytest.raises(NumericalError, match="bsdf_weight at depth 0: pixel .*material 'wall'"):
        render(scene, integ, spp=4, seed=5, strict=True)


def test_dropped_samples_count_in_the_pixel_as_zero():
    scene = furnace(0.0, 2.0, res=2)
    from mcrender.integrators import Integrator, LiStats

    class HalfNaN(Integrator):
        name = "half_nan"

        def Li(self, scene, rays, sampler, stats=None):
            L = torch.full((len(rays), 3), 2.0)
            L[: len(rays) // 2] = float("nan")  # the first 4 of each pixel's 8 samples
            return L, LiStats()

    r = render(scene, HalfNaN(), spp=8, seed=0)
    assert r.invalid == 16 and r.discarded == {"radiance@final": 16}
    assert torch.allclose(r.image, torch.full_like(r.image, 1.0))  # (4 × 2 + 4 × 0) / 8

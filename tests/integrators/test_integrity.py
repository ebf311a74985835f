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


def test_depth_cap_of_unlimited_paths_is_counted_not_truncated(monkeypatch):
    """A path that reaches the safety cap is dropped and counted, never silently truncated."""
    import mcrender.integrators.base as base
    monkeypatch.setattr(base, "MAX_BOUNCES", 6)
    scene = furnace(1.0, 1.0, res=2)  # albedo 1 with the albedo rule: no path ever ends
    res = render(scene, {"type": "path", "estimator": "bsdf", "rr": "albedo", "rr_depth": 0}, spp=8, seed=0)
    assert res.discarded == {"depth_cap@5": 32} and res.invalid == 32 and (res.image == 0).all()


NAN_PLUGIN = '''
import torch
from mcrender.bsdf import Lambertian
from mcrender.registry import BSDFS

@BSDFS.register
class NaNDiffuse(Lambertian):
    """A Lambertian whose sample weights are NaN where u1 < 0.5 (a deliberately broken plugin)."""
    name = "nan_diffuse_test"

    def sample_local(self, wo, u1, u2):
        s = super().sample_local(wo, u1, u2)
        return type(s)(s.wi, torch.where((u1 < 0.5)[:, None], float("nan"), s.weight), s.pdf, s.is_delta, s.eta)
'''


def test_strict_cli_and_study_columns_report_discarded_samples(tmp_path):
    import json
    import os

    from mcrender import registry
    from tests.zygote import run_cli
    (tmp_path / "nanplug.py").write_text(NAN_PLUGIN)
    scene = tmp_path / "s.yaml"
    scene.write_text("""
plugins: [nanplug.py]
camera: {fov: 60, width: 12, height: 12, to_world: {look_at: {origin: [0.1, 0.2, 0.3], target: [0.5, -0.3, -1]}}}
integrator: {type: path, max_depth: 3, estimator: bsdf}
materials: {wall: {type: nan_diffuse_test, reflectance: 0.5}}
shapes: [{name: box, type: cube, flip_normals: true, material: wall, emitter: {radiance: 1.0}}]
""")
    try:
        run = lambda *a: run_cli(a, cwd=os.getcwd())  # noqa: E731
        r = run("render", str(scene), "--spp", "2", "--out", str(tmp_path / "o.exr"))
        assert r.returncode == 0 and "bsdf_weight@0" in r.stdout and "non-finite samples were dropped" in r.stdout
        r = run("render", str(scene), "--spp", "2", "--strict", "--out", str(tmp_path / "o.exr"))
        assert r.returncode == 2 and "non-finite bsdf_weight at depth 0: pixel" in r.stderr, r.stderr
        assert "material 'wall'" in r.stderr and "technique bsdf" in r.stderr and len(r.stderr.splitlines()) == 1
        cfg = tmp_path / "study.yaml"
        cfg.write_text(f"""
scene: s.yaml
resolution: [12, 12]
reference: {{spp: 4, integrator: {{type: path, max_depth: 3, estimator: light}}, cache_dir: {tmp_path / 'refs'}}}
seeds: 1
spp: [2]
metrics: [mse]
settings: [{{label: broken, integrator: {{type: path, max_depth: 3, estimator: bsdf}}}}]
out: {tmp_path / 'out'}
""")
        from mcrender.study import run_study
        rows = run_study(cfg, log=lambda *a: None)
        assert rows[0]["invalid"] > 0 and "bsdf_weight@0=" in rows[0]["discarded"]
        data = json.loads((tmp_path / "out" / "results.json").read_text())
        assert data["rows"][0]["discarded"] == rows[0]["discarded"]
        assert "discarded" in (tmp_path / "out" / "results.csv").read_text().splitlines()[0]
    finally:
        registry.BSDFS.unregister("nan_diffuse_test")


@pytest.mark.parametrize("case", ["mis", "one_sample", "albedo_rr", "environment"])
def test_a_paths_radiance_is_the_in_order_sum_of_its_checked_contributions(case, monkeypatch):
    """Each camera sample's radiance from the path tracer equals, bit for bit, the in-order sum
    of the contributions the integrator checked for it (the emission found and the light
    samples, at every depth): none lost, added twice or given to another path across the
    compactions (escaped rays, dropped vertices, roulette, one-sample MIS's subsets; with an
    environment, the escaped rays' vertices are dropped after their emission). Strict, so that
    the contributions the fused stages add and check are handed to the count with their values."""
    from mcrender.integrators.contract import LiStats
    from mcrender.render import render_chunk
    from mcrender.scene import load_mitsuba

    seen = []
    record = LiStats.record

    def recording(self, cause, depth, bad, owner, mat=None, technique="", x=None):
        if cause in ("emission", "light_sample"):
            assert x is not None, cause
            seen.append((x.detach().clone(), owner.clone()))
        return record(self, cause, depth, bad, owner, mat, technique, x)

    monkeypatch.setattr(LiStats, "record", recording)
    from pathlib import Path
    veach = Path(__file__).resolve().parents[1] / "data" / "veach_mis.xml"
    scene = load_mitsuba(str(veach)) if case == "environment" else cornell(res=24)
    integ = {"mis": {"type": "path", "max_depth": 8},
             "one_sample": {"type": "path", "max_depth": 6, "estimator": "mis_onesample"},
             "albedo_rr": {"type": "path", "max_depth": 6, "rr": "albedo", "rr_depth": 1},
             "environment": {"type": "path", "max_depth": 4}}[case]
    c = render_chunk(scene, make_integrator(integ), 4, 7, 1 << 18, 0, strict=True)
    assert c.invalid == 0 and len(seen) > 4
    ref = torch.zeros_like(c.L)
    for x, owner in seen:
        ref.index_add_(0, owner, x)
    assert torch.equal(c.L, ref)
    assert (c.L > 0).any()


@pytest.mark.parametrize("integ", [{"type": "path", "max_depth": 7, "rr_depth": 1},
                                   {"type": "path", "max_depth": -1, "rr_depth": 1}],
                         ids=["roulette", "unlimited-capped"])
def test_ended_paths_leaving_with_the_escaped_rays_change_nothing_but_the_gathers(monkeypatch, integ):
    """Without an environment, the rows of paths that end at a vertex are not gathered out
    before the trace: their rays get an empty interval and their rows leave with the next
    depth's escaped rays. The image, the rays per depth (= continuation rays with a non-empty
    interval handed to the intersector), the discarded counts (the depth cap's included) are
    those of compacting them out at once, with fewer row gathers."""
    import mcrender.integrators.base as base
    import mcrender.integrators.path as path
    from mcrender import vecmath
    if integ["max_depth"] < 0:  # (the unlimited case meets the cap with live paths)
        monkeypatch.setattr(base, "MAX_BOUNCES", 4)
    scene = cornell(res=12)
    traced, gathers = [], [0]
    orig_ho, orig_take = scene.intersect_and_occluded, vecmath.take

    def counting(rays, shadow, distances=True):
        traced.append(int((rays.tmax >= rays.tmin).sum()))
        return orig_ho(rays, shadow, distances)

    def take(x, idx):
        gathers[0] += 1
        return orig_take(x, idx)
    monkeypatch.setattr(scene, "intersect_and_occluded", counting)
    monkeypatch.setattr(path, "take", take)
    out = {}
    for defer in (False, True):
        monkeypatch.setattr(path, "DEFER_ENDED_ROWS", defer)
        traced.clear()
        gathers[0] = 0
        r = render(scene, integ, spp=8, seed=11, chunk_size=1 << 20)
        out[defer] = (r, list(traced), gathers[0])
    (a, ta, ga), (b, tb, gb) = out[False], out[True]
    assert torch.equal(a.image.nan_to_num(-1.0), b.image.nan_to_num(-1.0))
    assert a.rays_per_depth == b.rays_per_depth and a.discarded == b.discarded and a.invalid == b.invalid
    assert b.rays_per_depth[1:len(tb) + 1] == tb == ta  # (the rays traced: live paths only)
    assert gb < ga, (gb, ga)
    if integ["max_depth"] < 0:
        assert b.discarded.get("depth_cap@3", 0) > 0, b.discarded


@pytest.mark.parametrize("integ", [{"type": "path", "max_depth": 7, "rr_depth": 1},
                                   {"type": "path", "max_depth": 6, "rr": "albedo", "rr_depth": 2},
                                   {"type": "path", "max_depth": 5, "estimator": "light"},
                                   {"type": "path", "max_depth": -1, "rr_depth": 1}],
                         ids=["mis-throughput", "mis-albedo", "light", "unlimited-capped"])
def test_vertex_as_one_stage_changes_nothing(monkeypatch, integ):
    """Where each vertex takes one light sample and no environment exists, emission, next-event
    estimation and the continuation run as one stage (path._vertex, eager here): the image bit
    for bit, the rays per depth and the discarded counts of the three stages, with its numbers
    drawn for every row before _arrive (every row is a kept vertex there)."""
    import mcrender.integrators.base as base
    import mcrender.integrators.path as path
    if integ["max_depth"] < 0:
        monkeypatch.setattr(base, "MAX_BOUNCES", 4)
    scene = cornell(res=12)
    calls, orig = [0], path._vertex

    def vertex(*a, **k):
        calls[0] += 1
        return orig(*a, **k)
    monkeypatch.setattr(path, "_vertex", vertex)
    out = {}
    for one in (False, True):
        monkeypatch.setattr(path, "VERTEX_STAGE", one)
        calls[0] = 0
        out[one] = render(scene, integ, spp=8, seed=13, chunk_size=500), calls[0]
    (a, ca), (b, cb) = out[False], out[True]
    assert ca == 0 and cb > 0, (ca, cb)
    assert torch.equal(a.image.nan_to_num(-1.0), b.image.nan_to_num(-1.0))
    assert a.rays_per_depth == b.rays_per_depth and a.discarded == b.discarded and a.invalid == b.invalid


def test_vertex_stage_is_not_taken_where_rows_may_not_be_kept(monkeypatch):
    """A scene that offers `trace` alone (its escaped rows reach the vertex stage, not kept
    there) and a strict render take the three stages: _vertex is never called, and the trace-only
    scene's radiance is the same with VERTEX_STAGE on and off."""
    import mcrender.integrators.path as path
    from mcrender.sampler import Sampler
    scene = cornell(res=8)
    scene.prepare()

    class TraceOnly:  # (SceneLike's required queries only)
        def __init__(self, s):
            self.bsdf_table, self.lights, self._s = s.bsdf_table, s.lights, s

        def trace(self, rays):
            return self._s.trace(rays)

        def occluded(self, rays):
            return self._s.occluded(rays)

        def material(self, si):
            return self._s.material(si)

    calls, orig = [0], path._vertex

    def vertex(*a, **k):
        calls[0] += 1
        return orig(*a, **k)
    monkeypatch.setattr(path, "_vertex", vertex)
    integ = make_integrator({"type": "path", "max_depth": 5, "rr_depth": 1})
    n = 500
    rays = scene.camera.sample_rays(torch.arange(n) % 64, torch.rand(n, 2, generator=torch.Generator().manual_seed(2)))
    out = {}
    for one in (False, True):
        monkeypatch.setattr(path, "VERTEX_STAGE", one)
        out[one] = integ.Li(TraceOnly(scene), rays, Sampler(3))[0]
    assert calls[0] == 0 and torch.equal(out[False].nan_to_num(-1.0), out[True].nan_to_num(-1.0))
    assert (out[True] > 0).any()
    render(scene, {"type": "path", "max_depth": 4}, spp=2, seed=1, strict=True)
    assert calls[0] == 0
    render(scene, {"type": "path", "max_depth": 4}, spp=2, seed=1)
    assert calls[0] > 0


@pytest.mark.parametrize("estimator", ["mis", "light", "bsdf"])
def test_direct_hits_compacted_before_their_vertices_change_nothing(monkeypatch, estimator):
    """The direct integrator builds the vertices of its camera hits only (the escaped rays take
    the environment's radiance apart): the image bit for bit, the counts and rays per depth of
    building every row's vertex first, in a scene whose camera sees the environment."""
    from pathlib import Path

    import mcrender.integrators.direct as direct
    from mcrender.scene import load_mitsuba
    xml = Path(__file__).resolve().parents[1] / "data" / "veach_mis.xml"
    scene = load_mitsuba(str(xml), params={"res_x": "40", "res_y": "24", "spp": "4"})
    rows, orig = {False: [], True: []}, direct._arrive
    out = {}
    for first in (False, True):
        def arrive(scene, rays, *a, **k):
            rows[first].append(len(rays))
            return orig(scene, rays, *a, **k)
        monkeypatch.setattr(direct, "_arrive", arrive)
        monkeypatch.setattr(direct, "COMPACT_BEFORE_ARRIVE", first)
        out[first] = render(scene, {"type": "direct", "estimator": estimator}, spp=4, seed=17, chunk_size=1500)
    a, b = out[False], out[True]
    # (the new path builds the vertices of fewer rows: some rays escape in every chunk)
    assert len(rows[True]) == len(rows[False]) > 1 and all(x < y for x, y in zip(rows[True], rows[False]))
    assert torch.equal(a.image, b.image)
    assert a.rays_per_depth == b.rays_per_depth and a.discarded == b.discarded and a.invalid == b.invalid

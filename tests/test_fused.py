"""mcrender.fused: the switch, the per-render decision, and compiled stages that give the eager
image (same seed, same decisions) in few graphs that are not recompiled per chunk or depth."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mcrender import fused, threads
from mcrender.errors import ConfigError
from mcrender.geometry import embree
from mcrender.integrators import make_integrator
from mcrender.render import render
from mcrender.scene import load_mitsuba
from mcrender.types import Rays

CORNELL = Path(__file__).resolve().parent / "data" / "cornell_box.xml"


@pytest.fixture(scope="module")
def aot_dir(tmp_path_factory):
    """One package directory for this module's compiled renders (built once, then loaded)."""
    return tmp_path_factory.mktemp("aot")


@pytest.mark.parametrize("value, expected", [("", "auto"), ("auto", "auto"), ("1", "on"), ("on", "on"),
                                             ("jit", "jit"), ("0", "off"), ("false", "off")])
def test_mode_from_environment(monkeypatch, value, expected):
    monkeypatch.setenv("MCRENDER_COMPILE", value)
    assert fused.mode() == expected


def test_bad_mode_names_the_variable(monkeypatch):
    monkeypatch.setenv("MCRENDER_COMPILE", "sometimes")
    with pytest.raises(ConfigError, match="MCRENDER_COMPILE"):
        fused.mode()


def test_decision(monkeypatch):
    monkeypatch.setenv("MCRENDER_COMPILE", "on")
    assert fused.decide(10, needs_grad=False) and not fused.decide(10, needs_grad=True)
    monkeypatch.setenv("MCRENDER_COMPILE", "off")
    assert not fused.decide(1 << 30, needs_grad=False)
    monkeypatch.setenv("MCRENDER_COMPILE", "auto")
    assert not fused.decide(fused.AUTO_MIN_SAMPLES - 1, needs_grad=False)
    monkeypatch.setattr(threads, "quiet", lambda: True)
    assert fused.decide(fused.AUTO_MIN_SAMPLES, needs_grad=False)
    monkeypatch.setattr(threads, "quiet", lambda: False)  # a shared machine: the eager path adapts
    assert not fused.decide(fused.AUTO_MIN_SAMPLES, needs_grad=False)
    # packages on disk already: loading them costs milliseconds, so any render compiles
    assert fused.decide(10, needs_grad=False, warm=True) and not fused.decide(10, needs_grad=True, warm=True)


def test_stage_runs_eager_when_inactive_or_with_grad():
    calls = []

    @fused.fused
    def stage(x):
        calls.append(torch.compiler.is_compiling())
        return x + 1

    stage(torch.ones(3))
    with fused.active(True), torch.enable_grad():
        stage(torch.ones(3))
    assert calls == [False, False]


def _cornell_with_sphere(tmp_path, res=20):
    """The Cornell box with a non-emitting analytic sphere: sphere hits have prim >= the triangle
    count, which the compiled (masked) light pdf must not read; its rough metal makes two BSDF
    kinds, which compiled stages evaluate on every lane and select per lane."""
    sphere = ('<shape type="sphere"><point name="center" x="0.3" y="-0.5" z="0.3"/><float name="radius" value="0.25"/>'
              '<bsdf type="roughconductor"><string name="distribution" value="ggx"/><float name="alpha" value="0.3"/>'
              '</bsdf></shape></scene>')
    xml = CORNELL.read_text().replace("</scene>", sphere)
    p = tmp_path / "sphere.xml"
    p.write_text(xml)
    scene = load_mitsuba(str(p))
    scene.camera.set_resolution(res, res)
    return scene


def _compiled(render_call):
    try:
        return render_call()
    except ConfigError as exc:  # no C++ compiler for inductor on this machine
        if "cannot compile here" in str(exc):
            pytest.skip(str(exc))
        raise


INTEG = {"type": "path", "max_depth": 6, "rr_depth": 2}


def shares_cornell_packages(test):
    """Mark a test that builds or loads the Cornell-with-sphere packages in `aot_dir`: parallel
    workers run all of them on one worker (so they are built once), early (they are slow)."""
    return pytest.mark.slow(pytest.mark.xdist_group("cornell_packages")(test))


@shares_cornell_packages
def test_compiled_render_equals_eager(monkeypatch, tmp_path, aot_dir):
    """Path tracing with MIS and roulette from depth 2: the stages, built into four
    ahead-of-time packages (the vertex stage, the last depth's `_arrive`, the light samples'
    accumulation and the camera rays; the sphere queries run inside the Embree loop's pass), give the eager
    image to float tolerance with the same discarded counts; a second render with another
    chunk size, more depths and another spp builds nothing new; another
    process loads the packages (auto then compiles even this small render) and gives the same
    image, on one thread and on two."""
    scene = _cornell_with_sphere(tmp_path)
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(aot_dir))
    monkeypatch.setenv("MCRENDER_COMPILE", "0")
    ref = render(scene, INTEG, spp=3, seed=3, chunk_size=1024)
    assert ref.compile["active"] is False
    monkeypatch.setenv("MCRENDER_COMPILE", "1")
    res = _compiled(lambda: render(scene, INTEG, spp=3, seed=3, chunk_size=1024))
    c = res.compile
    assert c["active"] and c["packages_built"] + c["packages_loaded"] == 4 and c["graphs"] == 0, c
    assert c["aot_calls"] == c["calls"] > 0 and "aot_fallback" not in c, c
    # (a stage runs eager once before its package is built, not before one is loaded)
    assert c.get("eager_warm_ups", 0) == c["packages_built"], c
    np.testing.assert_allclose(res.image.numpy(), ref.image.numpy(), rtol=1e-4, atol=1e-5)
    assert res.discarded == ref.discarded and res.rays_per_depth == ref.rays_per_depth
    again = render(scene, {**INTEG, "max_depth": 8}, spp=2, seed=4, chunk_size=700)
    assert again.compile["active"] and again.compile["packages_built"] == 0 == again.compile["graphs"], again.compile
    np.save(tmp_path / "compiled.npy", res.image.numpy())
    code = (f"import json, numpy as np; from mcrender.render import render; from mcrender.scene import load_mitsuba\n"
            f"s = load_mitsuba({str(tmp_path / 'sphere.xml')!r}); s.camera.set_resolution(20, 20)\n"
            f"r = render(s, {INTEG!r}, spp=3, seed=3, chunk_size=1024)\n"
            f"np.save({str(tmp_path / 'loaded.npy')!r}, r.image.numpy()); print(json.dumps(r.compile))")
    env = {**os.environ, "MCRENDER_COMPILE": "auto", "MCRENDER_AOT_DIR": str(aot_dir), "MCRENDER_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert loaded["active"] and loaded["packages_loaded"] == 4 and loaded["packages_built"] == 0, loaded
    assert "eager_warm_ups" not in loaded and loaded["aot_calls"] == c["aot_calls"], loaded
    assert loaded["compile_s"] < 2.0, loaded  # (loading: milliseconds; a re-trace would take seconds)
    np.testing.assert_array_equal(np.load(tmp_path / "loaded.npy"), np.load(tmp_path / "compiled.npy"))
    # (and on two threads, the same bits: no value depends on where a thread's share of a loop ends)
    (tmp_path / "loaded.npy").unlink()
    subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                   env={**env, "MCRENDER_THREADS": "2"})
    np.testing.assert_array_equal(np.load(tmp_path / "loaded.npy"), np.load(tmp_path / "compiled.npy"))
    # the render's marker lists its packages: with one of them gone, the setting is not warm
    monkeypatch.setenv("MCRENDER_COMPILE", "auto")
    from mcrender import aot
    assert fused.is_warm(scene, make_integrator(INTEG))
    keys = aot.render_key(aot.scene_key(scene), fused._render_what(make_integrator(INTEG))).read_text().split()
    assert len(keys) == 4 and all(aot.exists(k) for k in keys)
    lib = Path(aot_dir) / f"{keys[0]}.pt2"
    lib.rename(lib.with_suffix(".away"))
    try:
        assert not fused.is_warm(scene, make_integrator(INTEG))
    finally:
        lib.with_suffix(".away").rename(lib)


@shares_cornell_packages
def test_stage_that_cannot_be_exported_runs_through_torch_compile(monkeypatch, tmp_path, aot_dir):
    """A stage without a package (here: `_add_light`, made to fail) is reported and runs
    through torch.compile: one graph, the eager image, and no new graph for other chunk sizes
    and depths (it runs at every depth, on each depth's rows). (The light samples' accumulation,
    not the vertex stage: torch.compile traces and compiles a small stage in seconds, the
    vertex stage in about a minute, and the fallback's path is the same for any stage.)"""
    from mcrender import aot
    scene = _cornell_with_sphere(tmp_path, res=12)
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(aot_dir))
    monkeypatch.setenv("MCRENDER_COMPILE", "0")
    ref = render(scene, INTEG, spp=2, seed=5, chunk_size=200)
    orig = aot.obtain

    def obtain(key, call, ctx, spec, leaves, batched):
        if call.__qualname__ == "_add_light":
            raise RuntimeError("cannot export this stage")
        return orig(key, call, ctx, spec, leaves, batched)

    monkeypatch.setattr(aot, "obtain", obtain)
    monkeypatch.setattr(fused, "_packages", {})
    monkeypatch.setattr(fused, "_failed", {})
    monkeypatch.setenv("MCRENDER_COMPILE", "1")
    with pytest.warns(RuntimeWarning, match="no ahead-of-time package"):
        res = _compiled(lambda: render(scene, INTEG, spp=2, seed=5, chunk_size=200))
    c = res.compile
    assert c["graphs"] == 1 and 0 < c["aot_calls"] < c["calls"] and list(c["aot_fallback"]) == ["_add_light"], c
    assert fused.holds_threads()  # (a torch.compile graph guards on the thread count)
    np.testing.assert_allclose(res.image.numpy(), ref.image.numpy(), rtol=1e-4, atol=1e-5)
    assert res.discarded == ref.discarded
    again = render(scene, {**INTEG, "max_depth": 8}, spp=1, seed=6, chunk_size=150)
    assert again.compile["graphs"] == 0, again.compile


def test_package_key_follows_scene_content_and_code(tmp_path):
    """A package bakes in the scene: the key changes with a material's albedo (1%) and with the
    source of a module whose class the scene holds, and not between two loads of one file."""
    from mcrender import aot
    a, b = load_mitsuba(str(CORNELL)), load_mitsuba(str(CORNELL))
    a.prepare(), b.prepare()
    assert aot.scene_key(a) == aot.scene_key(b)
    b.camera.set_resolution(7, 5)  # (the camera is read outside the stages: same packages)
    b.spp = 3
    assert aot.scene_key(a) == aot.scene_key(b)
    name, bsdf = next(iter(b.bsdfs.items()))
    refl = next(v for v in vars(bsdf).values() if torch.is_tensor(v) and v.dtype.is_floating_point)
    with torch.no_grad():
        refl.mul_(1.01)
    assert aot.scene_key(a) != aot.scene_key(b)
    mod = tmp_path / "mcr_plugin_probe.py"
    mod.write_text("class Probe:\n    k = 1\n")
    sys.path.insert(0, str(tmp_path))
    try:
        import mcr_plugin_probe
        a.probe = mcr_plugin_probe.Probe()
        k1 = aot.scene_key(a)
        mod.write_text("class Probe:\n    k = 2  # edited\n")
        assert aot.scene_key(a) != k1
    finally:
        sys.path.remove(str(tmp_path))


def test_compiled_render_holds_every_core_then_gives_them_back(monkeypatch):
    monkeypatch.setenv("MCRENDER_THREADS", "auto")
    threads._state["enabled"] = None
    before = torch.get_num_threads()
    threads.adapt()
    if not threads._state["enabled"]:
        pytest.skip("no /proc/loadavg: the thread count is never adapted here")
    torch.set_num_threads(1)
    try:
        threads.hold(True)
        assert torch.get_num_threads() == threads._state["cores"]
        assert threads.adapt(force=True) == threads._state["cores"]  # no adapting while held
        threads.hold(False)
        assert torch.get_num_threads() == 1  # the count from before the hold
    finally:
        threads.hold(False)
        torch.set_num_threads(before)


@pytest.mark.skipif(not embree.available(), reason="embreex not installed")
@pytest.mark.parametrize("native", [True, False])
def test_embree_skips_empty_shadow_rays(monkeypatch, native):
    """Rays with an empty interval are not sent to Embree, and are not occluded (both query
    paths: the native loop counts its queries; embreex's is watched at `_run`)."""
    from mcrender.geometry import embree_native
    if native and embree_native.load() is None:
        pytest.skip(f"native Embree loop: {embree_native.reason()}")
    v0, v1, v2 = torch.tensor([[-1., -1, 1]]), torch.tensor([[1., -1, 1]]), torch.tensor([[0., 1, 1]])
    be = embree.EmbreeBackend(v0, v1, v2, native=native)
    sent = []
    orig = embree._run
    monkeypatch.setattr(embree, "_run", lambda s, o, d, far, **kw: sent.append(len(o)) or orig(s, o, d, far, **kw))
    o = torch.zeros(4, 3)
    d = torch.tensor([[0., 0, 1]]).expand(4, 3)
    rays = Rays.make(o, d, tmax=torch.tensor([5.0, -1.0, 5.0, -1.0]))
    assert be.occluded(rays).tolist() == [True, False, True, False]
    if native:
        assert be._native.queries == 2 and sent == []
    else:
        assert sent == [2]


def test_without_a_compiler_auto_falls_back_to_eager_and_says_so(monkeypatch):
    """torch.compile failing for want of a compiler: auto warns once, runs eager and reports why;
    MCRENDER_COMPILE=1 is an error naming the variable."""
    from torch._dynamo.exc import BackendCompilerFailed

    def broken_compile(fn, **kw):
        def run(*a, **k):
            raise BackendCompilerFailed(lambda *x: None, RuntimeError("no C++ compiler"), None)
        return run

    from mcrender import aot

    def no_package(*a, **k):
        raise RuntimeError("no C++ compiler")

    monkeypatch.setattr(torch, "compile", broken_compile)
    monkeypatch.setattr(aot, "obtain", no_package)  # (ahead-of-time packages need the compiler too)
    monkeypatch.setitem(fused._state, "unavailable", None)
    monkeypatch.setattr(fused, "_failed", {})

    @fused.fused
    def stage(x):
        return x * 2

    monkeypatch.setattr(fused, "_warmed", set())
    monkeypatch.setenv("MCRENDER_COMPILE", "1")
    with fused.active(True), torch.no_grad(), pytest.raises(ConfigError, match="MCRENDER_COMPILE=1"):
        stage(torch.ones(2))
    monkeypatch.setenv("MCRENDER_COMPILE", "auto")
    monkeypatch.setattr(fused, "_failed", {})
    with fused.active(True), torch.no_grad(), pytest.warns(RuntimeWarning, match="unavailable"):
        assert stage(torch.ones(2)).tolist() == [2.0, 2.0]
    assert "BackendCompilerFailed" in fused.report()["unavailable"]
    monkeypatch.setattr(threads, "quiet", lambda: True)
    assert not fused.decide(1 << 40, needs_grad=False)  # auto stays eager from then on


def test_batches_of_one_row_run_eager(monkeypatch):
    """dynamo specializes sizes 0 and 1: such batches (a late chunk's last live path) stay eager
    instead of compiling a graph of their own."""
    monkeypatch.setattr(torch, "compile", lambda *a, **k: pytest.fail("compiled a one-row batch"))

    @fused.fused
    def stage(x):
        return x.o + 1 if isinstance(x, Rays) else x + 1

    with fused.active(True), torch.no_grad():
        assert stage(torch.ones(1, 3)).shape == (1, 3) and stage(torch.ones(0, 3)).shape == (0, 3)
        assert stage(Rays.make(torch.zeros(1, 3), torch.ones(1, 3))).shape == (1, 3)


def test_stage_inside_another_stages_trace_asks_its_arguments_nothing(monkeypatch):
    """A stage called while another one is traced runs as part of that trace, before its
    arguments are looked at: the len() of a batched dataclass (a ShadingPoint) would turn the
    traced batch size into a constant, and the outer stage's export would fail (its batch size
    is dynamic)."""
    @dataclasses.dataclass
    class Batch:
        rows: int = 4

        def __len__(self):
            raise AssertionError("the nested stage asked its batch for its length")

    @fused.fused
    def inner(b, x):
        return x + 1

    monkeypatch.setattr(torch.compiler, "is_compiling", lambda: True)
    with fused.active(True), torch.no_grad():
        out = inner(Batch(), torch.ones(4, 3))
    assert torch.equal(out, torch.full((4, 3), 2.0))


class _Context:
    """A stage context (not data: baked into the package) holding one tensor value."""

    def __init__(self, k: float):
        self.k = torch.tensor(k)


@fused.fused
def _scaled(ctx, x):
    return x * ctx.k + 1


def test_changed_context_values_get_no_stale_package(monkeypatch, tmp_path):
    """A package bakes its context's tensors in: after a change of value the stage must see the
    new value. Within a process whose package of that structure was built already (a parameter
    sweep), the stage runs through torch.compile instead of a build per value; a package on disk
    for the new value is loaded."""
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(tmp_path))
    monkeypatch.setenv("MCRENDER_COMPILE", "1")
    for name, v in (("_packages", {}), ("_failed", {}), ("_built_shapes", set()), ("_warmed", set())):
        monkeypatch.setattr(fused, name, v)
    ctx, x = _Context(2.0), torch.arange(6.0).reshape(3, 2)
    fused.reset_report()
    with fused.active(True), torch.no_grad():
        # (the first call runs the stage eager once, then builds and runs its package)
        assert torch.equal(_compiled(lambda: _scaled(ctx, x)), x * 2 + 1)
        assert fused.report()["packages_built"] == 1 and fused.report()["aot_calls"] == 1
        assert torch.equal(_scaled(ctx, x), x * 2 + 1)
    assert fused.report()["packages_built"] == 1 and fused.report()["aot_calls"] == 2
    ctx.k.fill_(3.0)
    with fused.active(True), torch.no_grad():
        assert torch.equal(_scaled(ctx, x), x * 3 + 1)
    r = fused.report()
    assert r["packages_built"] == 1 and r["aot_swept"] == 1 and r["graphs"] == 1, r
    monkeypatch.setattr(fused, "_packages", {})  # (another process: the k = 2 package loads)
    monkeypatch.setattr(fused, "_built_shapes", set())
    ctx.k.fill_(2.0)
    fused.reset_report()
    with fused.active(True), torch.no_grad():
        assert torch.equal(_scaled(ctx, x + 1), (x + 1) * 2 + 1)
    assert fused.report()["packages_loaded"] == 1


def test_study_renders_all_run_eager_under_auto(monkeypatch):
    """A study compares run times: under auto its renders must not run partly compiled (a warm
    setting) and partly eager, so they all run eager; outside a study auto compiles warm ones."""
    from mcrender import study
    monkeypatch.setenv("MCRENDER_COMPILE", "auto")
    monkeypatch.setattr(fused, "is_warm", lambda scene, integ: True)
    seen = []
    monkeypatch.setattr(study, "render", lambda *a, **k: seen.append(fused.decide(10, False, warm=True)) or _Res())
    study._render_timed(None, None, 1, 0, 1)
    assert seen == [False] and fused.mode() == "auto" and fused.decide(10, False, warm=True)


class _Res:
    rays_per_depth = [1]


VEACH = CORNELL.parent / "veach_mis.xml"


@pytest.mark.slow
def test_mixed_light_kinds_get_a_package(monkeypatch, aot_dir):
    """The Veach scene: sphere lights and an environment (two light kinds: their split by kind
    is data-dependent eager) and several materials. Compiled, the direct integrator's light
    stage samples every kind on every lane and keeps each lane's own: it gets a package and
    gives the eager image, with the same discarded counts. Its six materials are two evaluation
    units (the diffuse ones merged, the four Beckmann metals merged), so the light stage fuses;
    direction sampling stays grouped (Beckmann visible-normal sampling iterates:
    `BSDFTable.sampling_fuses_well`), each unit's points sampled by a stage of its own. The
    camera rays, the first hits, the direction rays' spawn, the emission found and the splatted
    film fuse too (the sphere queries run in their native loop)."""
    scene = load_mitsuba(str(VEACH), params={"res_x": "24", "res_y": "16"})
    t = scene.bsdf_table
    assert t.masked_evaluations == 2 and t.fuses_well and not t.sampling_fuses_well
    integ = {"type": "direct", "estimator": "mis"}
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(aot_dir))
    monkeypatch.setenv("MCRENDER_COMPILE", "0")
    ref = render(scene, integ, spp=4, seed=7, chunk_size=500)
    monkeypatch.setenv("MCRENDER_COMPILE", "1")
    res = _compiled(lambda: render(scene, integ, spp=4, seed=7, chunk_size=500))
    c = res.compile
    assert c["aot_calls"] == c["calls"] > 0 and "aot_fallback" not in c and c["graphs"] == 0, c
    assert c["packages_built"] + c["packages_loaded"] == 8, c
    np.testing.assert_allclose(res.image.numpy(), ref.image.numpy(), rtol=1e-4, atol=1e-5)
    # (the fused film rows feed the tent film's variance layer too)
    np.testing.assert_allclose(res.variance_of_mean().numpy(), ref.variance_of_mean().numpy(), rtol=1e-3, atol=1e-7)
    assert res.discarded == ref.discarded


@shares_cornell_packages
def test_albedo_roulette_builds_its_lazy_tables_before_export(monkeypatch, tmp_path, aot_dir):
    """Albedo roulette reads the rough metal's albedo table, built lazily at its first use: a
    stage runs eager once before its package is built, so the table exists as real values before export traces the
    stage (a table built inside the trace would be a fake tensor). Same image as eager. (Roulette
    from depth 0: every vertex takes the albedo rule, one vertex package, the one this test adds
    to the other tests' packages: with roulette from depth 1, depth 0 would need a package of its
    own, without the rule, ~70 s more of building.)"""
    scene = _cornell_with_sphere(tmp_path, res=12)
    integ = {"type": "path", "max_depth": 5, "rr": "albedo", "rr_depth": 0}
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(aot_dir))
    monkeypatch.setenv("MCRENDER_COMPILE", "1")
    res = _compiled(lambda: render(scene, integ, spp=2, seed=8, chunk_size=300))
    c = res.compile
    assert c["aot_calls"] == c["calls"] > 0 and "aot_fallback" not in c, c
    assert sum(c["aot_variants"].values()) == 4 and c["packages_built"] >= 1, c  # (packages run)
    monkeypatch.setenv("MCRENDER_COMPILE", "0")
    ref = render(scene, integ, spp=2, seed=8, chunk_size=300)
    np.testing.assert_allclose(res.image.numpy(), ref.image.numpy(), rtol=1e-4, atol=1e-5)
    assert res.discarded == ref.discarded


def test_prune_removes_the_least_recently_used_packages(monkeypatch, tmp_path):
    """The package directory stays under its limit: least recently used first (a load marks a
    package used), never a kept one, a killed build's day-old leftovers too; `mcrender cache`
    reports and prunes it."""
    from mcrender import aot
    from mcrender.cli import main
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(tmp_path))
    for i, key in enumerate(["a" * 32, "b" * 32, "c" * 32, "d" * 32]):
        (tmp_path / f"{key}.pt2").write_bytes(b"x" * 1000)
        (tmp_path / f"{key}.out").write_bytes(b"y" * 24)
        os.utime(tmp_path / f"{key}.out", (1e9 + i, 1e9 + i))  # a used first, d last
    aot.touch(["b" * 32])  # b: used now
    old = tmp_path / "tmpk3j.pt2"
    old.write_bytes(b"z")
    os.utime(old, (1e9, 1e9))
    fresh = tmp_path / "tmpq7.pt2"  # (a build in progress elsewhere)
    fresh.write_bytes(b"z")
    assert [k for k, _, _ in aot.packages()] == ["a" * 32, "c" * 32, "d" * 32, "b" * 32]
    removed = aot.prune(limit=2100, keep={"a" * 32})
    assert removed == ["c" * 32, "d" * 32]
    assert sorted(k for k, _, _ in aot.packages()) == ["a" * 32, "b" * 32]
    assert not old.exists() and fresh.exists()
    assert aot.exists("a" * 32) and not aot.exists("c" * 32)
    for bad in ("lots", "nan", "-1"):
        monkeypatch.setenv("MCRENDER_AOT_MAX_MB", bad)
        with pytest.raises(ConfigError, match="MCRENDER_AOT_MAX_MB"):
            aot.max_bytes()
    monkeypatch.setenv("MCRENDER_COMPILE", "1")  # (refused before a render that may build)
    with pytest.raises(ConfigError, match="MCRENDER_AOT_MAX_MB"):
        fused.decide(10, needs_grad=False)
    (tmp_path / f"{'e' * 32}.out").write_bytes(b"y")  # (a killed build's .out without its library)
    os.utime(tmp_path / f"{'e' * 32}.out", (1e9, 1e9))
    monkeypatch.setenv("MCRENDER_AOT_MAX_MB", "1")
    assert main(["cache", "--max-mb", "0.001"]) == 0  # 1048 bytes: one package stays
    assert len(aot.packages()) == 1
    assert not (tmp_path / f"{'e' * 32}.out").exists()
    assert main(["cache", "--clear"]) == 0 and aot.packages() == [] and not list(tmp_path.glob("*.out"))
    assert main(["cache", "--max-mb", "nan"]) == 2

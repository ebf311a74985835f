"""mcrender.components: a stage's (N, K) rows split into (N,) components compute what the
unsplit graph computes, on toy graphs that use every rule and on the renderer's own stages."""
import re
import shutil
import warnings
import zipfile
from pathlib import Path

import pytest
import torch

from mcrender import aot, components, fused
from mcrender.errors import ConfigError
from mcrender.render import render
from mcrender.scene import load_mitsuba

DATA = Path(__file__).resolve().parent / "data"
aten = torch.ops.aten


def _export(f, *example):
    n = torch.export.Dim("n", min=2)
    dyn = tuple({0: n} if t.ndim and t.shape[0] == example[0].shape[0] else None for t in example)

    class M(torch.nn.Module):
        def forward(self, *ts):
            return f(*ts)

    return torch.export.export(M(), example, dynamic_shapes=(dyn,), strict=False)


def _same(a, b, where="", atol=0.0):
    """Equal values (NaN where NaN; -0 equals 0; floats to a few units of float32 rounding of
    their row's largest entry, plus `atol`), same dtype and shape."""
    assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype, a.shape, b.shape)
    if a.dtype.is_floating_point:
        assert torch.equal(a.isnan(), b.isnan()), where
        scale = a.abs().nan_to_num(0.0, posinf=0.0)
        if a.ndim == 2:
            scale = scale.amax(-1, keepdim=True)
        ok = ((a - b).abs() <= 1e-5 * scale + atol) | (a == b) | (a.isnan() & b.isnan())
        assert bool(ok.all()), (where, (a - b).abs()[~ok][:5], a[~ok][:5], b[~ok][:5])
    else:
        assert torch.equal(a, b), where


def _nodes(prog, target):
    return [n for n in prog.graph_module.graph.nodes if n.target is target]


def _rows_input(n=64, k=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, k, generator=g)
    x[3 % n, 1 % k], x[5 % n, 0], x[6 % n, 2 % k] = float("nan"), float("inf"), -0.0
    return x


def toy(a, b, w, uv, idx, table, c3):
    """The common rules (with toy_dtypes: all of them): broadcast against (3,), (N, 1) and
    numbers, where, slices, cat, unsqueeze, gathers from a table, selects and reductions with
    and without keepdim, a reader the pass does not know (cumsum)."""
    n = a / a.norm(dim=-1, keepdim=True)                         # norm keepdim
    s = (n * b).sum(-1)                                          # sum
    t = torch.where(s[:, None] > 0, n * c3 + w, -b)              # where, (3,), (N, 1)
    t = t.clamp(min=-2.0, max=2.0).abs() * 0.5 - 1
    u0 = uv[:, :1] * 2 - 1                                       # slice of the row
    v = torch.cat([u0, uv[:, 1:], torch.ones_like(u0)], -1)      # cat of (N,1) pieces
    v = v + torch.stack([s, s * 2, s * 3], -1)                   # stack (unsqueeze + cat)
    g = table[idx] * w.expand(-1, 3)                             # gather, expand
    h = torch.index_select(table, 0, idx) + torch.full_like(a, 0.25)
    m = (torch.maximum(g, h) + b).amax(-1)                       # amax
    bad = (~torch.isfinite(t)).any(-1)                           # any
    mean = v.mean(-1, keepdim=True)                              # mean keepdim
    z = t[:, 2] + v[:, 0] - g[:, 1]                              # selects
    cum = torch.cumsum(t, -1)                                    # not a rule: reads the row tensor
    cr = (torch.cross(a, b, dim=-1) * c3 * w).sum(-1)            # cross: columns at constant indices
    d = (a * 2).to(torch.float64)[:, 0] + (uv[:, 1:] * 3).squeeze(-1)   # a dtype conversion, squeeze
    return t, v, m, bad, mean, z, cum, (a > 0).sum(-1), uv[:, 0], cr, d


def toy_dtypes(a, m, i2, c64, z0, r1k, idx):
    """Promotion and the rules' edges: a float64 (3,) constant promotes, a 0-d one does not; a
    cat of bool and float pieces promotes; integer rows; (1, K) rows, negative slice bounds,
    clamp by tensors, expand and full_like of computed rows, a half-precision sum (ATen
    accumulates it in float32), rows gathered from a computed (N, 3) node."""
    x = a * c64
    y = a + z0
    v = torch.cat([m[:, None], a[:, 1:]], -1)
    w = v + v
    q = i2 + torch.tensor([1, 2], dtype=torch.int64) * i2[:, :1]
    s = a[:, -2:] * r1k[:, :2] - a[:, :-1]
    cl = a.clamp(min=r1k, max=r1k + 1)
    e = (a * 2).sum(-1)[:, None].expand(-1, 3) * a
    f = torch.full_like(a * 2, 3.0) + a
    hs = (a * 2).half().sum(-1)
    g = (a * 3)[idx] - a
    return x, y, w, q, s, cl, e, f, hs, g


def test_split_graph_keeps_dtypes_and_edges():
    N = 50
    ex = (_rows_input(N, seed=7), torch.rand(N) > 0.5, torch.randint(-9, 9, (N, 2), dtype=torch.int32),
          torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64), torch.tensor(0.25, dtype=torch.float64),
          torch.randn(1, 3), torch.randperm(N))
    ep = _export(toy_dtypes, *ex)
    prog, counts = components.split_program(ep)
    assert counts["split"] > 15, counts
    for n in (9, 50, 333):
        xs = (_rows_input(n, seed=8), torch.rand(n) > 0.5, torch.randint(-9, 9, (n, 2), dtype=torch.int32),
              ex[3], ex[4], torch.randn(1, 3), torch.randperm(n))
        for i, (x, y) in enumerate(zip(ep.module()(*xs), prog.module()(*xs))):
            _same(x, y, f"output {i}, n={n}")


def test_split_graph_computes_what_the_graph_computes():
    torch.manual_seed(0)
    N = 64
    a, b = _rows_input(N, seed=1), _rows_input(N, seed=2)
    w = torch.rand(N, 1)
    uv = torch.rand(N, 2)
    idx = torch.randint(0, 5, (N,))
    table = torch.randn(5, 3)
    c3 = torch.tensor([0.5, -1.0, 2.0])
    ex = (a, b, w, uv, idx, table, c3)
    ep = _export(toy, *ex)
    prog, counts = components.split_program(ep)
    # reduced: the norm, the float sums (two), amax, any, the four selects, the count of a > 0
    # and the squeeze
    assert counts["split"] > 20 and counts["reduced"] == 11, counts
    # the row tensors rebuilt: the outputs t (also cumsum's input), v and mean (N, 1)
    assert counts["stacked"] == 3, counts
    assert not _nodes(prog, aten.linalg_vector_norm.default) and not _nodes(prog, aten.amax.default)
    assert not [n for n in _nodes(prog, aten.index_select.default) if n.args[1] != 0]   # (cross's gathers)
    for n in (7, 64, 1000):   # (the batch size stays dynamic)
        xs = (_rows_input(n, seed=3), _rows_input(n, seed=4), torch.rand(n, 1), torch.rand(n, 2),
              torch.randint(0, 5, (n,)), table, c3)
        want, got = ep.module()(*xs), prog.module()(*xs)
        assert len(want) == len(got)
        for i, (x, y) in enumerate(zip(want, got)):
            # (the mean of v's row sums its terms in another order: its rounding is relative to
            # the terms, not to a mean that cancels)
            atol = 1e-5 * want[1].abs().nan_to_num(0.0, posinf=0.0).amax(-1, keepdim=True) if i == 4 else 0.0
            if i == 9:  # (the cross product's differences cancel: rounding relative to its products)
                atol = 2e-5 * (xs[0].abs().amax(-1) * xs[1].abs().amax(-1) * xs[2][:, 0].abs()).nan_to_num(0.0, posinf=0.0)
            _same(x, y, f"output {i}, n={n}", atol=atol)


def _swap(out):
    return [out[1], out[0]] + list(out[2:])


# (each mutation breaks one rule: the checks above must fail)
MUTATIONS = {
    "slice": ("rows", aten.slice.Tensor, lambda s, out: out[::-1]),
    "cat": ("rows", aten.cat.default, lambda s, out: _swap(out)),
    "where": ("rows", aten.where.self, lambda s, out: _swap(out)),
    "gather": ("rows", aten.index.Tensor, lambda s, out: _swap(out)),
    "expand": ("rows", aten.expand.default, lambda s, out: [s.op(aten.mul.Tensor, (out[0], 1.01))] + out[1:]),
    "sum": ("chain", aten.add.Tensor, lambda parts: parts[:-1] or parts),
    "amax": ("chain", aten.maximum.default, lambda parts: parts[1:] or parts),
    "select": ("reduce", aten.select.int, None),
    "mean": ("reduce", aten.mean.dim, None),
    "columns": ("rows", aten.index_select.default, lambda s, out: _swap(out), lambda n: n.args[1] != 0),
    "to_copy": ("rows", aten._to_copy.default, lambda s, out: [s.op(aten.mul.Tensor, (out[0], 1.01))] + out[1:]),
    "squeeze": ("reduce", aten.squeeze.dims, None),
}


def test_constant_indices():
    """The index vectors the pass evaluates: an arange and integer arithmetic on it (remainder
    with the divisor's sign, as torch.remainder), nothing computed from an input."""
    g = torch.fx.Graph()
    x = g.placeholder("x")
    r = g.call_function(aten.arange.start_step, (0, 3))
    shifted = g.call_function(aten.remainder.Scalar, (g.call_function(aten.add.Tensor, (r, 2)), 3))
    neg = g.call_function(aten.remainder.Scalar, (g.call_function(aten.sub.Tensor, (r, 4)), 3))
    assert components._const_ints(shifted) == [2, 0, 1]
    assert components._const_ints(neg) == [2, 0, 1] == [int(v) for v in torch.remainder(torch.arange(3) - 4, 3)]
    assert components._const_ints(g.call_function(aten.add.Tensor, (r, x))) is None
    assert components._const_ints(g.call_function(aten.remainder.Scalar, (r, 0))) is None
    assert components._const_ints(g.call_function(aten.add.Tensor, (2, 3))) is None   # (not a vector)
    assert components._const_ints(g.call_function(aten.add.Tensor, (r, 1), {"alpha": 2})) is None


def _mutate(monkeypatch, mutation):
    S = components._Splitter
    where, target, change, *cond = MUTATIONS[mutation]   # (cond: which nodes of the target, e.g. columns only)
    if where == "rows":
        orig = S.rows

        def rows(self, n, k):
            out = orig(self, n, k)
            if n.target is target and out is not None and len(out) > 1 and (not cond or cond[0](n)):
                out = change(self, out)
            return out
        monkeypatch.setattr(S, "rows", rows)
    elif where == "chain":
        orig_chain = S.chain
        monkeypatch.setattr(S, "chain", lambda self, t, parts: orig_chain(self, t, change(parts) if t is target
                                                                          else parts))
    else:
        orig_reduce = S.reduce

        def reduce(self, n):
            r = orig_reduce(self, n)
            if r is not None and n.target is target:
                r = self.op(aten.mul.Tensor, (r, 1.01))
            return r
        monkeypatch.setattr(S, "reduce", reduce)


@pytest.mark.parametrize("mutation", sorted(MUTATIONS))
def test_split_graph_checks_catch_a_wrong_rule(monkeypatch, mutation):
    _mutate(monkeypatch, mutation)
    with pytest.raises(AssertionError):
        test_split_graph_computes_what_the_graph_computes()
        test_split_graph_keeps_dtypes_and_edges()


def test_variants_setting(monkeypatch):
    from mcrender import clang_simd
    monkeypatch.delenv("MCRENDER_AOT_VARIANTS", raising=False)
    monkeypatch.setattr(clang_simd, "compiler", lambda: None)
    assert aot.variants() == aot.variants(torch.device("cpu")) == ["split-scalar"]   # (the CPU's default)
    monkeypatch.setattr(clang_simd, "compiler", lambda: "clang++")
    assert aot.variants() == aot.variants(torch.device("cpu")) == ["split-clang"]    # (... where clang is)
    assert aot.variants(torch.device("meta")) == ["plain"]   # (other devices: the unrewritten graph)
    monkeypatch.setenv("MCRENDER_AOT_VARIANTS", "all")
    assert aot.variants() == list(aot.VARIANTS)
    assert aot.variants(torch.device("meta")) == ["plain"]   # (other devices: the first)
    monkeypatch.setenv("MCRENDER_AOT_VARIANTS", "split-vec,plain")
    assert aot.variants(torch.device("meta")) == ["split-vec"]
    monkeypatch.setenv("MCRENDER_AOT_VARIANTS", "split-vec, split")
    assert aot.variants() == ["split-vec", "split"]
    for bad in ("split,fast", "split,split"):
        monkeypatch.setenv("MCRENDER_AOT_VARIANTS", bad)
        with pytest.raises(ConfigError, match="MCRENDER_AOT_VARIANTS"):
            aot.variants()


def _captured_stages(monkeypatch, scene, **kw):
    """Each fused stage of a render once: (name, stage, scene, spec, leaves, batched), captured
    where a package would be obtained (the stages then run eager: no build)."""
    seen: dict = {}

    def obtain(key, call, ctx, spec, leaves, batched):
        seen.setdefault(call.__qualname__, (call, ctx, spec, [t.clone() for t in leaves], batched))

        def run(ls):
            out: list = []
            aot.flatten(call(ctx, *aot.unflatten(spec, iter(ls))), out)
            return out
        res: list = []
        out_spec = aot.flatten(call(ctx, *aot.unflatten(spec, iter(leaves))), res)
        return aot.Package(run, out_spec, key), False

    monkeypatch.setenv("MCRENDER_COMPILE", "1")
    monkeypatch.setattr(aot, "obtain", obtain)
    # (this process's package tables for this render alone: the eager stand-ins must not be
    # found by a later test's render of the same scene content)
    for name, empty in (("_packages", {}), ("_failed", {}), ("_warmed", set()), ("_built_shapes", set())):
        monkeypatch.setattr(fused, name, empty)
    render(scene, progress=False, **kw)
    return seen


SPHERE = ('<shape type="sphere"><point name="center" x="0.3" y="-0.5" z="0.3"/><float name="radius" value="0.25"/>'
          '<bsdf type="roughconductor"><string name="distribution" value="ggx"/><float name="alpha" value="0.3"/>'
          '</bsdf></shape></scene>')


@pytest.mark.slow
@pytest.mark.parametrize("case", ["cornell_sphere", "veach_mis"])
def test_split_stages_compute_what_the_stages_compute(monkeypatch, tmp_path, case):
    """The renderer's own stages, exported as a build exports them: the Cornell box (path
    tracing, with a rough-metal sphere: two BSDF kinds, analytic hits) and the Veach scene
    (direct MIS, sphere lights, glossy metals). Split, each output equals the unsplit graph's
    on the stage's real inputs."""
    if case == "cornell_sphere":
        p = tmp_path / "sphere.xml"
        p.write_text((DATA / "cornell_box.xml").read_text().replace("</scene>", SPHERE))
        scene = load_mitsuba(str(p))
    else:
        scene = load_mitsuba(str(DATA / "veach_mis.xml"))
    scene.camera.set_resolution(16, 12)
    stages = _captured_stages(monkeypatch, scene, spp=4, seed=3)
    assert len(stages) >= 3, sorted(stages)
    total = 0
    for name, (fn, ctx, spec, leaves, batched) in sorted(stages.items()):
        ep, example, _ = aot.export_stage(fn, ctx, spec, leaves, batched)
        prog, counts = components.split_program(ep)
        total += counts["split"]
        want, got = ep.module()(*example), prog.module()(*example)
        assert len(want) == len(got)
        for i, (x, y) in enumerate(zip(want, got)):
            # (sums and norms of 3 entries round differently from ATen's kernels by an ulp;
            # frames built by cancellation turn that into ~1e-9 where 0 is exact, a sphere's
            # hit point into a few ulps of the scene's coordinates)
            _same(x, y, f"{case} {name} output {i}", atol=1e-6)
    assert total > 50, total


def _toy_stage(_scene, rest, kwargs):
    return toy(*rest, **kwargs)


N_TOY = 4096
_TOY_ARGS = [(_rows_input(N_TOY, seed=5), _rows_input(N_TOY, seed=6), torch.rand(N_TOY, 1),
              torch.rand(N_TOY, 2), torch.randint(0, 5, (N_TOY,)), torch.randn(5, 3),
              torch.tensor([0.5, -1.0, 2.0]))]


def _toy_build(monkeypatch, tmp_path, names: str):
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(tmp_path))
    monkeypatch.setenv("MCRENDER_AOT_VARIANTS", names)
    N = N_TOY
    args = _TOY_ARGS[0]
    _, spec, leaves, batched = aot.args_key((args, {}), N)
    return aot.build("toy" + names.replace(",", "_"), _toy_stage, None, spec, leaves, batched), args


@pytest.mark.slow
def test_the_split_variant_builds_and_computes_the_stage(monkeypatch, tmp_path):
    """AOTInductor compiles the split graph: the package computes what the stage computes, at
    the build's batch size and another."""
    if not any(shutil.which(c) for c in ("g++", "c++", "clang++")):
        pytest.skip("no C++ compiler for AOTInductor")
    pkg, args = _toy_build(monkeypatch, tmp_path, "split-scalar")   # (the CPU's default)
    assert pkg.variant == "split-scalar"
    assert not list(tmp_path.glob("tmp*")), list(tmp_path.iterdir())
    for n in (N_TOY, 300):
        xs = tuple(x[:n] if x.shape[0] == N_TOY else x for x in args)
        _, _, leaves, _ = aot.args_key((xs, {}), n)
        for i, (x, y) in enumerate(zip(toy(*xs), pkg(leaves))):
            _same(x, y, f"output {i}, n={n}", atol=1e-6)


class _FakeLoader:
    """(a library stand-in: runs the toy stage eager, `delay` seconds per call, `scale` on its
    first output)"""
    plan: dict = {}

    def __init__(self, path, device):
        self.delay, self.scale = self.plan[len(self.plan.setdefault("_seen", []))]
        self.plan["_seen"].append(path)

    def boxed_run(self, leaves):
        import time
        _, spec, _, _ = aot.args_key((_TOY_ARGS[0], {}), leaves[0].shape[0])
        out: list = []
        aot.flatten(_toy_stage(None, *aot.unflatten(spec, iter(leaves))), out)
        time.sleep(self.delay)
        out[0] = out[0] * self.scale
        return out


def _fake_variants(monkeypatch, plan):
    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", _fake_compile)
    monkeypatch.setattr(aot, "load", lambda key, device: key)
    monkeypatch.setattr(_FakeLoader, "plan", dict(enumerate(plan)))
    monkeypatch.setattr(aot, "_loader", _FakeLoader)


def _stored(d, name: str) -> dict:
    """What a (fake) build stored with its package `name` in directory d."""
    with open(d / f"{name}.out", "rb") as f:
        return aot.pickle.load(f)


def test_build_times_its_variants_and_keeps_the_fastest(monkeypatch, tmp_path):
    """Each variant timed on the build's inputs (alternated; the minimum counts), the fastest
    stored with every variant's time, the others' libraries removed."""
    # plain, split, split-vec, split-256, split-scalar, split-clang (20 ms apart: a loaded
    # machine's noise on the toy's own few ms of eager work once reordered 0 and 5 ms; the
    # clang variant's compiler is named, its build is faked like the others')
    _fake_variants(monkeypatch, [(0.08, 1.0), (0.0, 1.0), (0.04, 1.0), (0.06, 1.0), (0.02, 1.0), (0.10, 1.0)])
    from mcrender import clang_simd
    monkeypatch.setattr(clang_simd, "compiler", lambda: "clang++")
    _toy_build(monkeypatch, tmp_path, "all")
    info = _stored(tmp_path, "toyall")
    t = info["ns_per_row"]
    assert info["variant"] == "split" and set(t) == set(aot.VARIANTS) and not info["failed"], info
    assert t["split"] < t["split-scalar"] < t["split-vec"] < t["split-256"] < t["plain"] < t["split-clang"], t
    assert sorted(p.name for p in tmp_path.iterdir()) == ["toyall.out", "toyall.pt2"]


def test_a_variant_that_does_not_build_is_said_and_the_others_kept(monkeypatch, tmp_path):
    def broken(ep):
        raise RuntimeError("split: no")
    monkeypatch.setattr(components, "split_program", broken)
    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", _fake_compile)
    monkeypatch.setattr(aot, "load", lambda key, device: key)
    with pytest.warns(RuntimeWarning, match="'split' variant .* not kept.*split: no"):
        assert _toy_build(monkeypatch, tmp_path, "split,plain")[0] == "toysplit_plain"
    info = _stored(tmp_path, "toysplit_plain")
    assert info["variant"] == "plain" and "split: no" in info["failed"]["split"]
    # (none of those asked for built: plain instead, said)
    with pytest.warns(RuntimeWarning, match="'split' variant .* not kept \\('plain' is\\).*split: no"):
        assert _toy_build(monkeypatch, tmp_path, "split")[0] == "toysplit"
    info = _stored(tmp_path, "toysplit")
    assert info["variant"] == "plain" and "split: no" in info["failed"]["split"]

    def nothing(prog, package_path, inductor_configs):
        raise RuntimeError("no compiler")
    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", nothing)
    with pytest.raises(RuntimeError, match="split: no"):  # (plain neither: the first one's error)
        _toy_build(monkeypatch, tmp_path, "split-vec")
    assert not list(tmp_path.glob("tmp*")), list(tmp_path.iterdir())


def _fake_compile(prog, package_path, inductor_configs):
    """(stands in for AOTInductor where a test checks only what build does around it)"""
    Path(package_path).write_bytes(b"library")
    return package_path


def test_builds_compile_the_wrapper_fast_and_the_kernels_as_the_variant_says(monkeypatch, tmp_path):
    """Every build passes inductor the run-time thread count and a -O0 wrapper without line
    tables (where this torch has those options), with the variant's own options on top."""
    seen = []

    def record(prog, package_path, inductor_configs):
        seen.append(dict(inductor_configs))
        return _fake_compile(prog, package_path, inductor_configs)
    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", record)
    monkeypatch.setattr(aot, "load", lambda key, device: key)
    _toy_build(monkeypatch, tmp_path, "plain")
    (opts,) = seen
    assert opts["cpp.dynamic_threads"] is True and "cpp.simdlen" not in opts, opts
    aoti = torch._inductor.config.aot_inductor
    if hasattr(aoti, "compile_wrapper_opt_level"):
        assert opts["aot_inductor.compile_wrapper_opt_level"] == "O0", opts
    if hasattr(aoti, "enable_line_tables"):
        assert opts["aot_inductor.enable_line_tables"] is False, opts
    seen.clear()
    monkeypatch.setattr(aot, "_fastest", lambda libs, *a: (next(iter(libs)), {}))
    _toy_build(monkeypatch, tmp_path, "split-scalar")
    assert seen[0]["cpp.simdlen"] == 1 and seen[0]["cpp.dynamic_threads"] is True, seen
    assert seen[0]["max_fusion_size"] == aot.FUSION_SIZE > 64, seen
    # (split-clang the same, with clang's vector loops not interleaved: its build is tested where
    # clang++ is found, below)
    from mcrender import clang_simd
    assert aot.VARIANTS["split-clang"][1]["max_fusion_size"] == aot.FUSION_SIZE
    assert clang_simd.OPENMP_PASSTHROUGH[-2:] == ["-mllvm", "-force-vector-interleave=1"]


def _chain_stage(x, y):
    """100 values a row, each from the one before (all returned: each one a buffer of its own)"""
    out = [x]
    for _ in range(100):
        out.append(out[-1] * 0.75 + y)
    return tuple(out[1:])


def _row_loops(src: str) -> int:
    """The loops of a kernel's source over the batch's rows (bound ks0, not a constant)."""
    return len(re.findall(r"for\(int64_t x0=static_cast<int64_t>\(0L\); x0<static_cast<int64_t>\(ks0\)", src))


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["split-scalar", "split-clang"])
def test_a_split_stage_of_more_than_64_operations_is_one_loop(monkeypatch, tmp_path, variant):
    """A split variant's package of a chain of 100 values a row is one loop over the rows, with
    the eager stage's values (inductor's default fuses at most 64 operations into a loop, and
    wrote two: aot.FUSION_SIZE). split-clang where clang++ is found."""
    from mcrender import clang_simd
    if variant in aot.CLANG and clang_simd.compiler() is None:
        pytest.skip(f"no clang for the split-clang variant: {clang_simd.why_not()}")
    if not any(shutil.which(c) for c in ("g++", "c++", "clang++")):
        pytest.skip("no C++ compiler for AOTInductor")
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(tmp_path))
    monkeypatch.setenv("MCRENDER_AOT_VARIANTS", variant)
    g = torch.Generator().manual_seed(5)
    n = 2048
    x, y = torch.randn(n, generator=g), torch.randn(n, generator=g)
    _, spec, leaves, batched = aot.args_key(((x, y), {}), n)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # (no fallback: the variant itself built)
        pkg = aot.build("toyfuse", lambda _, a, k: _chain_stage(*a, **k), None, spec, leaves, batched)
    assert pkg.variant == variant
    for got, want in zip(pkg(leaves), _chain_stage(x, y)):
        assert torch.equal(got, want)
    with zipfile.ZipFile(next(tmp_path.glob("toyfuse*.pt2"))) as z:
        src = "".join(z.read(k).decode() for k in z.namelist() if k.endswith("kernel.cpp"))
    assert _row_loops(src) == 1, _row_loops(src)


def test_a_variant_that_disagrees_with_the_eager_stage_is_dropped(monkeypatch, tmp_path):
    """Each variant's outputs on the build's inputs are checked against the eager stage before
    it is timed: one 1% off is dropped (and said), however fast."""
    _fake_variants(monkeypatch, [(0.01, 1.0), (0.0, 1.01)])   # plain; split: fast and wrong
    with pytest.warns(RuntimeWarning, match="'split' variant .* not kept.*differ from the eager stage"):
        _toy_build(monkeypatch, tmp_path, "plain,split")
    info = _stored(tmp_path, "toyplain_split")
    assert info["variant"] == "plain" and set(info["ns_per_row"]) == {"plain"}, info
    assert "differ" in info["failed"]["split"]
    assert not list(tmp_path.glob("tmp*"))


def test_the_default_variant_falls_back_to_plain_where_it_disagrees(monkeypatch, tmp_path):
    """The CPU's default builds split-scalar alone; where its outputs are off, the unrewritten
    graph is built instead, with a warning and the reason stored."""
    from mcrender import clang_simd
    monkeypatch.setattr(clang_simd, "compiler", lambda: None)
    _fake_variants(monkeypatch, [(0.0, 1.01), (0.0, 1.0)])   # split-scalar: wrong; then plain
    with pytest.warns(RuntimeWarning, match="'split-scalar' variant .* not kept \\('plain' is\\).*differ"):
        _toy_build(monkeypatch, tmp_path, "")
    info = _stored(tmp_path, "toy")
    assert info["variant"] == "plain" and set(info["failed"]) == {"split-scalar"}, info
    assert sorted(p.name for p in tmp_path.iterdir()) == ["toy.out", "toy.pt2"]


def test_the_default_clang_variant_falls_back_to_split_scalar_then_plain(monkeypatch, tmp_path):
    """Where clang is there, the default builds split-clang alone; where it is off, split-scalar
    is built instead (and where that is off too, plain), each said with a warning."""
    from mcrender import clang_simd
    monkeypatch.setattr(clang_simd, "compiler", lambda: "clang++")
    _fake_variants(monkeypatch, [(0.0, 1.01), (0.0, 1.0)])   # split-clang: wrong; then split-scalar
    with pytest.warns(RuntimeWarning, match="'split-clang' variant .* not kept \\('split-scalar' is\\).*differ"):
        _toy_build(monkeypatch, tmp_path, "")
    info = _stored(tmp_path, "toy")
    assert info["variant"] == "split-scalar" and set(info["failed"]) == {"split-clang"}, info
    assert sorted(p.name for p in tmp_path.iterdir()) == ["toy.out", "toy.pt2"]
    _fake_variants(monkeypatch, [(0.0, 1.01), (0.0, 1.01), (0.0, 1.0)])   # both wrong; then plain
    with pytest.warns(RuntimeWarning, match="not kept \\('plain' is\\)"):
        _toy_build(monkeypatch, tmp_path / "b", "")
    info = _stored(tmp_path / "b", "toy")
    assert info["variant"] == "plain" and set(info["failed"]) == {"split-clang", "split-scalar"}, info


def test_agreement_check():
    x = torch.randn(1000, 3)
    ref = [x, x > 0, torch.arange(1000)]
    aot._agrees([x.clone(), x > 0, torch.arange(1000)], ref)
    flipped = (x > 0).clone()
    flipped[:3, 0] = ~flipped[:3, 0]             # (3 of 3000 entries: a rounding-level flip)
    aot._agrees([x * (1 + 1e-6), flipped, torch.arange(1000)], ref)
    for bad in ([x * 1.01, x > 0, torch.arange(1000)], [x.double(), x > 0, torch.arange(1000)],
                [x, x > 0], [x, x < 0, torch.arange(1000)]):
        with pytest.raises(ValueError):
            aot._agrees(bad, ref)
    # a small batch: up to AGREE_ROWS whole rows may round the other way (one in AGREE_ROWS_PER
    # rows at most), not more; an output of a few rows or a number is checked entry by entry
    for rows, wrong, ok in ((200, 4, True), (200, 5, False), (100, 2, True), (100, 3, False),
                            (1000, 4, True), (1000, 5, False), (49, 1, False)):
        y = torch.randn(rows, 3)
        got = y.clone()
        got[:wrong] = -got[:wrong] - 1
        if ok:
            aot._agrees([got], [y])
        else:
            with pytest.raises(ValueError, match=f"output 0: {3 * wrong} of {3 * rows}"):
                aot._agrees([got], [y])
    # (rows, not entries: 12 single entries spread over 12 of 200 rows are dropped, though
    # they are no more than 4 rows' worth of entries)
    y = torch.randn(200, 3)
    got = y.clone()
    got[torch.arange(12) * 16, torch.arange(12) % 3] += 10
    with pytest.raises(ValueError, match="output 0: 12 of 600"):
        aot._agrees([got], [y])
    aot._agrees([torch.empty(0, 3)], [torch.empty(0, 3)])
    with pytest.raises(ValueError):
        aot._agrees([torch.tensor(2.0), torch.ones(3)], [torch.tensor(1.0), torch.ones(3)])
    with pytest.raises(ValueError):
        aot._agrees([torch.tensor([1.0, 2.0, 3.0])], [torch.tensor([1.0, 2.0, 4.0])])


def test_the_variant_setting_is_in_the_keys(monkeypatch, tmp_path):
    """A package or a warm marker built under one variant setting is not taken for another
    (that would ignore the setting); the default and `split-scalar` are one setting (without clang)."""
    from mcrender import clang_simd
    monkeypatch.setattr(clang_simd, "compiler", lambda: None)
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(tmp_path))
    keys = {}
    for v in ("", "split-scalar", "plain", "all", "split"):
        monkeypatch.setenv("MCRENDER_AOT_VARIANTS", v)
        keys[v] = (aot.stage_key(toy, "scene", "args", torch.device("cpu")), aot.render_key("scene", "path"),
                   fused._stage_key(toy, "scene", "args", torch.device("cpu")))
    assert keys[""] == keys["split-scalar"]
    assert len({k[0] for k in keys.values()}) == len({k[1] for k in keys.values()}) == 4
    assert all(k[0] == k[2] for k in keys.values())   # (the process's cache follows the setting)


def test_info_says_how_packages_are_built(monkeypatch):
    scene = load_mitsuba(str(DATA / "cornell_box.xml"))
    monkeypatch.setenv("MCRENDER_COMPILE", "1")
    monkeypatch.setenv("MCRENDER_AOT_VARIANTS", "all")
    assert "built as plain, split, split-vec, split-256, split-scalar, split-clang" in scene.summary()["shading_stages"]
    monkeypatch.delenv("MCRENDER_AOT_VARIANTS")
    from mcrender import clang_simd
    monkeypatch.setattr(clang_simd, "compiler", lambda: None)
    assert "built as split-scalar;" in scene.summary()["shading_stages"]
    monkeypatch.setattr(clang_simd, "compiler", lambda: "clang++")
    assert "built as split-clang;" in scene.summary()["shading_stages"]
    monkeypatch.setenv("MCRENDER_AOT_VARIANTS", "fastest")
    with pytest.raises(ConfigError, match="MCRENDER_AOT_VARIANTS"):
        scene.summary()

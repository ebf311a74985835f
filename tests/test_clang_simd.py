"""mcrender.clang_simd: the split-clang build variant's nextafter, loop marking and compiler."""
from __future__ import annotations

import shutil
import struct
import subprocess
import warnings
import zipfile

import pytest
import torch

from mcrender import aot, clang_simd

# float32 / float64 values where nextafter has a case of its own: signed zeros, the smallest
# subnormals, the largest finite values, infinities, NaN, ordinary numbers of both signs
F32 = [0.0, -0.0, 1e-45, -1e-45, 1.1754942e-38, 1.0, -1.0, 3.4028235e38, -3.4028235e38,
       float("inf"), float("-inf"), float("nan"), 0.3, -2.5e-7]
F64 = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1.0, -1.0, 1.7976931348623157e308,
       -1.7976931348623157e308, float("inf"), float("-inf"), float("nan"), 0.3, -2.5e-7]


def _cxx():
    return shutil.which("g++") or shutil.which("c++") or clang_simd.compiler()


def _run_nextafter(tmp_path, expr: str, kind: str, values: list) -> list:
    """nextafter(a, b) by the C++ expression `expr`, for every pair of `values` (bits as ints)."""
    ctype, fmt, utype = {"f": ("float", "<f", "uint32_t"), "d": ("double", "<d", "uint64_t")}[kind]
    lits = ", ".join(f"{ctype}({v!r})" if v == v and abs(v) != float("inf")
                     else ("NAN" if v != v else ("INFINITY" if v > 0 else "-INFINITY")) for v in values)
    src = f"""#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <type_traits>
int main() {{
  {ctype} v[] = {{{lits}}};
  int n = sizeof(v) / sizeof(v[0]);
  for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {{
    volatile {ctype} a = v[i], b = v[j];
    {ctype} r = {expr}(({ctype})a, ({ctype})b);
    {utype} u; std::memcpy(&u, &r, sizeof(r));
    std::printf("%llu\\n", (unsigned long long)u);
  }}
}}
"""
    f = tmp_path / f"t{kind}.cpp"
    f.write_text(src)
    exe = tmp_path / f"t{kind}"
    subprocess.run([_cxx(), "-std=c++17", "-O2", str(f), "-o", str(exe)], check=True, capture_output=True)
    return [int(x) for x in subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.split()]


def _torch_bits(values: list, dtype) -> list:
    a = torch.tensor(values, dtype=dtype)
    x, y = a.repeat_interleave(len(values)), a.repeat(len(values))
    r = torch.nextafter(x, y)
    fmt, ufmt = ("<f", "<I") if dtype == torch.float32 else ("<d", "<Q")
    return [struct.unpack(ufmt, struct.pack(fmt, float(v)))[0] for v in r.tolist()]


def _same_bits(got: list, want: list, dtype) -> None:
    nan = (lambda u: (u & 0x7FFFFFFF) > 0x7F800000) if dtype == torch.float32 else \
        (lambda u: (u & 0x7FFFFFFFFFFFFFFF) > 0x7FF0000000000000)
    bad = [(i, g, w) for i, (g, w) in enumerate(zip(got, want)) if g != w and not (nan(g) and nan(w))]
    assert len(got) == len(want) and not bad, bad[:5]


@pytest.mark.parametrize("kind,dtype,values", [("f", torch.float32, F32), ("d", torch.float64, F64)])
def test_nextafter_as_bits_is_torch_nextafter_for_every_special_pair(tmp_path, kind, dtype, values):
    """The split-clang variant's nextafter expression gives torch.nextafter's bits for every pair
    of signed zeros, subnormals, largest finite values, infinities, NaN and ordinary numbers."""
    if _cxx() is None:
        pytest.skip("no C++ compiler")
    _same_bits(_run_nextafter(tmp_path, clang_simd.NEXTAFTER, kind, values), _torch_bits(values, dtype), dtype)


def test_a_wrong_nextafter_expression_fails_the_comparison(tmp_path):
    """(the check above catches a step in the wrong direction and a lost zero case)"""
    if _cxx() is None:
        pytest.skip("no C++ compiler")
    want = _torch_bits(F32, torch.float32)
    for wrong in (clang_simd.NEXTAFTER.replace("I(i + 1) : I(i - 1)", "I(i - 1) : I(i + 1)"),
                  clang_simd.NEXTAFTER.replace("(a == T(0)) ?", "(a == T(1e30)) ?")):
        assert wrong != clang_simd.NEXTAFTER
        with pytest.raises(AssertionError):
            _same_bits(_run_nextafter(tmp_path, wrong, "f", F32), want, torch.float32)


def _loop(parallel: int, reduction: bool):
    import sympy
    from torch._inductor.codegen import cpp as icpp
    loop = icpp.LoopLevel(var=sympy.Symbol("x0"), size=sympy.Symbol("ks0"))
    loop.parallel, loop.is_reduction = parallel, reduction
    return loop


def test_codegen_marks_parallel_loops_simd_and_leaves_reductions_and_restores():
    """Inside codegen(): a parallel loop's pragma becomes `omp for simd`; a parallel reduction
    loop and a serial loop keep theirs; nextafter is the bit expression. After it, inductor's
    own code generation is back."""
    from torch._inductor.codegen import cpp as icpp
    before = [_loop(1, False).lines(), _loop(1, True).lines(), _loop(0, False).lines()]
    nx = icpp.CppOverrides.nextafter("a", "b")
    with clang_simd.codegen():
        par, red, ser = _loop(1, False).lines(), _loop(1, True).lines(), _loop(0, False).lines()
        assert icpp.CppOverrides.nextafter("a", "b") == f"{clang_simd.NEXTAFTER}(a, b)"
    assert par[0] == "#pragma omp for simd" and par[1:] == before[0][1:], par
    assert red == before[1] and ser == before[2], (red, ser)
    assert [_loop(1, False).lines(), _loop(1, True).lines(), _loop(0, False).lines()] == before
    assert icpp.CppOverrides.nextafter("a", "b") == nx == "std::nextafter(a, b)"


def test_without_clang_the_variant_says_why(monkeypatch):
    """MCRENDER_CLANG naming no compiler: compiler() is None with the reason, and a build of the
    variant raises it (the build reports it and builds the fallback; see mcrender.aot)."""
    monkeypatch.setenv("MCRENDER_CLANG", "no-such-clang++")
    monkeypatch.setattr(clang_simd, "_found", {})
    assert clang_simd.compiler() is None
    assert "no-such-clang++" in clang_simd.why_not()
    with pytest.raises(RuntimeError, match="split-clang.*needs clang\\+\\+ with OpenMP.*no-such-clang"):
        with aot._codegen("split-clang"):
            pass
    with aot._codegen("split-scalar") as more:
        assert more == {}


def test_set_threads_does_nothing_before_a_clang_package_loads_and_says_when_it_cannot(monkeypatch):
    """No libomp lookup before a split-clang package loads; after, a libomp that cannot be found
    is said once (the kernels would not take the thread count), not skipped silently."""
    monkeypatch.setattr(clang_simd, "_state", {"loaded": False, "lib": None, "warned": False})
    clang_simd.set_threads(1)
    assert clang_simd._state["lib"] is None and not clang_simd._state["warned"]
    clang_simd._state["loaded"] = True
    monkeypatch.setattr(clang_simd.ctypes, "CDLL", lambda *a, **k: (_ for _ in ()).throw(OSError("none")))
    with pytest.warns(RuntimeWarning, match="libomp is not loaded"):
        clang_simd.set_threads(1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        clang_simd.set_threads(2)   # (once)


def _nx_stage(x, y):
    d = torch.nextafter(x, y)
    return d, (x * y).sum(-1, keepdim=True) + d


@pytest.mark.slow
def test_a_split_clang_package_computes_the_stage_with_vector_loops(monkeypatch, tmp_path):
    """Where clang++ with OpenMP is there: a split-clang package of a stage with nextafter and a
    row sum gives the eager stage's bits (nextafter exact, special values included), at the
    build's batch size and another, and its kernels' parallel loops are `omp for simd`."""
    if clang_simd.compiler() is None:
        pytest.skip(f"no clang for the split-clang variant: {clang_simd.why_not()}")
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(tmp_path))
    monkeypatch.setenv("MCRENDER_AOT_VARIANTS", "split-clang")
    g = torch.Generator().manual_seed(3)
    n = 4096
    x = torch.randn(n, 3, generator=g)
    y = torch.randn(n, 3, generator=g)
    sp = torch.tensor(F32, dtype=torch.float32)
    x[:len(F32) ** 2] = sp.repeat_interleave(len(F32))[:, None]
    y[:len(F32) ** 2] = sp.repeat(len(F32))[:, None]
    _, spec, leaves, batched = aot.args_key(((x, y), {}), n)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # (no fallback: the variant itself built)
        pkg = aot.build("toyclang", lambda _, a, k: _nx_stage(*a, **k), None, spec, leaves, batched)
    assert pkg.variant == "split-clang"
    for m in (n, 300):
        _, _, lv, _ = aot.args_key(((x[:m], y[:m]), {}), m)
        got, want = pkg(lv), _nx_stage(x[:m], y[:m])
        same_bits = (got[0].view(torch.int32) == want[0].view(torch.int32)) | (got[0].isnan() & want[0].isnan())
        assert bool(same_bits.all()), int((~same_bits).sum())   # (signed zeros told apart)
        torch.testing.assert_close(got[1], want[1], rtol=1e-6, atol=1e-6, equal_nan=True)
    with zipfile.ZipFile(next(tmp_path.glob("toyclang*.pt2"))) as z:
        src = "".join(z.read(k).decode() for k in z.namelist() if k.endswith("kernel.cpp"))
    assert "#pragma omp for simd" in src and "std::nextafter" not in src.replace(clang_simd.NEXTAFTER, "")

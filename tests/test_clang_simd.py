"""mcrender.clang_simd: the split-clang build variant's nextafter, loop marking and compiler."""
from __future__ import annotations

import math
import re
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
    own code generation is back (the math functions too)."""
    from torch._inductor.codegen import cpp as icpp
    before = [_loop(1, False).lines(), _loop(1, True).lines(), _loop(0, False).lines()]
    nx = icpp.CppOverrides.nextafter("a", "b")
    with clang_simd.codegen():
        par, red, ser = _loop(1, False).lines(), _loop(1, True).lines(), _loop(0, False).lines()
        assert icpp.CppOverrides.nextafter("a", "b") == f"{clang_simd.NEXTAFTER}(a, b)"
        assert icpp.CppOverrides.atan2("a", "b") == "mcrender_math::atan2(a, b)"
        assert icpp.CppOverrides.erfinv("a") == "mcrender_math::erfinv(a)"
    assert par[0] == "#pragma omp for simd" + clang_simd.SCHEDULE and par[1:] == before[0][1:], par
    assert red == before[1] and ser == before[2], (red, ser)
    assert [_loop(1, False).lines(), _loop(1, True).lines(), _loop(0, False).lines()] == before
    assert icpp.CppOverrides.nextafter("a", "b") == nx == "std::nextafter(a, b)"
    assert icpp.CppOverrides.atan2("a", "b") == "std::atan2(a, b)" and icpp.CppOverrides.erfinv("a") == "calc_erfinv(a)"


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


def test_a_compiler_that_passed_the_probe_is_not_probed_again(monkeypatch, tmp_path):
    """The probe (an OpenMP program built and run, ~0.3 s) runs once per compiler binary: a pass
    is remembered in the package directory, so a later process finds the compiler without
    running anything; a binary changed since is probed again, and a failing one every time."""
    if clang_simd.compiler() is None:
        pytest.skip(f"no clang: {clang_simd.why_not()}")
    real = clang_simd.compiler()
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(tmp_path / "aot"))
    wrapper = tmp_path / "clang++-wrapped"
    wrapper.write_text(f'#!/bin/sh\nexec {real} "$@"\n')
    wrapper.chmod(0o755)
    monkeypatch.setenv("MCRENDER_CLANG", str(wrapper))
    runs = []
    real_run = subprocess.run

    def counted(*a, **k):
        runs.append(a[0][0])
        return real_run(*a, **k)
    monkeypatch.setattr(clang_simd.subprocess, "run", counted)

    def fresh():  # (a new process: nothing found yet)
        monkeypatch.setattr(clang_simd, "_found", {})
        runs.clear()
        return clang_simd.compiler()
    assert fresh() == str(wrapper) and len(runs) == 2  # (built, run)
    assert fresh() == str(wrapper) and runs == []
    st = wrapper.stat()
    import os
    os.utime(wrapper, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # (the binary changed)
    assert fresh() == str(wrapper) and len(runs) == 2
    assert fresh() == str(wrapper) and runs == []
    wrapper.write_text("#!/bin/sh\nexit 1\n")  # (a compiler that fails: probed each time)
    for _ in range(2):
        assert fresh() is None and len(runs) == 1 and "does not build" in clang_simd.why_not()


def _split_clang_builds(monkeypatch, tmp_path):
    """Builds of this test go to tmp_path as split-clang (skipped where there is no clang)."""
    if clang_simd.compiler() is None:
        pytest.skip(f"no clang for the split-clang variant: {clang_simd.why_not()}")
    monkeypatch.setenv("MCRENDER_AOT_DIR", str(tmp_path))
    monkeypatch.setenv("MCRENDER_AOT_VARIANTS", "split-clang")


def _nx_stage(x, y):
    d = torch.nextafter(x, y)
    return d, (x * y).sum(-1, keepdim=True) + d


@pytest.mark.slow
def test_a_split_clang_package_computes_the_stage_with_vector_loops(monkeypatch, tmp_path):
    """Where clang++ with OpenMP is there: a split-clang package of a stage with nextafter and a
    row sum gives the eager stage's bits (nextafter exact, special values included), at the
    build's batch size and another, and its kernels' parallel loops are `omp for simd`."""
    _split_clang_builds(monkeypatch, tmp_path)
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


# ---- the LLVM OpenMP entry points on libgomp (KMP_GOMP), driven directly from a g++ OpenMP
# program the way clang's code calls them ----

_KMP_PROGRAM = r"""
#include "HEADER"
#include <atomic>
#include <cstdio>
#include <vector>
static int failures = 0;
static void fail(const char* what, long a, long b, long c, long d) {
  if (failures++ < 5) std::printf("FAIL %s %ld %ld %ld %ld\n", what, a, b, c, d);
}
// clang's loop over a thread's share: chunks of `st` apart until past the global bound
static void share(int sched, long lo0, long up0, long incr, long chunk, int nt) {
  long trip = incr > 0 ? (up0 >= lo0 ? (up0 - lo0) / incr + 1 : 0) : (lo0 >= up0 ? (lo0 - up0) / -incr + 1 : 0);
  std::vector<std::atomic<int>> seen(trip + 1);
  std::atomic<int> lasts{0}, last_did_last{0};
  #pragma omp parallel num_threads(nt)
  {
    int32_t last = 0;
    int64_t lo = lo0, up = up0, st = 0;
    __kmpc_for_static_init_8(nullptr, omp_get_thread_num(), sched, &last, &lo, &up, &st, incr, chunk);
    bool did_last = false;
    for (int rounds = 0; rounds < 100000; rounds++) {
      if (incr > 0 ? lo > up0 : lo < up0) break;
      long ub = incr > 0 ? (up < up0 ? up : up0) : (up > up0 ? up : up0);
      for (long i = lo; incr > 0 ? i <= ub : i >= ub; i += incr) {
        long k = (i - lo0) / incr;
        if (k < 0 || k >= trip || (i - lo0) % incr) fail("outside", sched, lo0, up0, i); else seen[k]++;
        if (k == trip - 1) did_last = true;
      }
      if (sched != 33) break;
      lo += st; up += st;
    }
    if (last) { lasts++; if (did_last) last_did_last++; }
  }
  for (long k = 0; k < trip; k++) if (seen[k] != 1) fail("count", sched, nt, k, seen[k]);
  if (trip > 0 && (lasts != 1 || last_did_last != 1)) fail("last", sched, nt, lasts, last_did_last);
}
// clang's loop over a dynamic schedule's chunks: dispatch_next until it says none are left
static void dyn_share(long lo0, long up0, long incr, long chunk, int nt) {
  long trip = incr > 0 ? (up0 >= lo0 ? (up0 - lo0) / incr + 1 : 0) : (lo0 >= up0 ? (lo0 - up0) / -incr + 1 : 0);
  std::vector<std::atomic<int>> seen(trip + 1);
  std::atomic<int> lasts{0}, last_did_last{0};
  #pragma omp parallel num_threads(nt)
  {
    const int g = omp_get_thread_num();
    __kmpc_dispatch_init_8(nullptr, g, 35 | (1 << 30), lo0, up0, incr, chunk);
    int32_t last = 0;
    int64_t lo = 0, up = 0, st = 0;
    bool did_last = false;
    int told = 0;
    for (int rounds = 0; rounds < 100000 && __kmpc_dispatch_next_8(nullptr, g, &last, &lo, &up, &st); rounds++) {
      if (st != incr) fail("stride", lo0, up0, incr, st);
      for (long i = lo; incr > 0 ? i <= up : i >= up; i += st) {
        long k = (i - lo0) / incr;
        if (k < 0 || k >= trip || (i - lo0) % incr) fail("dyn outside", lo0, up0, incr, i); else seen[k]++;
        if (k == trip - 1) did_last = true;
      }
      told += last != 0;
      last = 0;
    }
    __kmpc_dispatch_deinit(nullptr, g);
    if (told) { lasts += told; if (did_last) last_did_last++; }
  }
  for (long k = 0; k < trip; k++) if (seen[k] != 1) fail("dyn count", lo0, nt, k, seen[k]);
  if (trip > 0 && (lasts != 1 || last_did_last != 1)) fail("dyn last", lo0, nt, lasts, last_did_last);
}
// the unsigned entry points (clang's collapsed loops): 0..n-1 in chunks, every iteration once
static void dyn_share_u(uint64_t n, int64_t chunk, int nt) {
  std::vector<std::atomic<int>> seen(n + 1);
  #pragma omp parallel num_threads(nt)
  {
    const int g = omp_get_thread_num();
    __kmpc_dispatch_init_8u(nullptr, g, 35, 0, n - 1, 1, chunk);
    int32_t last = 0;
    uint64_t lo = 0, up = 0;
    int64_t st = 0;
    while (__kmpc_dispatch_next_8u(nullptr, g, &last, &lo, &up, &st))
      for (uint64_t i = lo; i <= up; i += st) { if (i >= n) fail("dyn u outside", (long)n, (long)i, 0, 0); else seen[i]++; }
  }
  for (uint64_t k = 0; k < n; k++) if (seen[k] != 1) fail("dyn u count", (long)n, nt, (long)k, seen[k]);
}
static std::atomic<int> ran[8], args_ok{0};
static int64_t total = 0;
static void micro(int32_t* g, int32_t* b, void* a0, void* a1, void* a2) {
  ran[*g]++;
  if (*g != omp_get_thread_num() || *b != *g) fail("gtid", *g, *b, omp_get_thread_num(), 0);
  if (*(int*)a0 == 7 && *(long*)a1 == 8 && a2 == nullptr) args_ok++;
  int64_t mine = 0;
  int32_t last = 0; int64_t lo = 0, up = 999, st = 0;
  __kmpc_for_static_init_8(nullptr, *g, 34, &last, &lo, &up, &st, 1, 1);
  for (int64_t i = lo; i <= (up < 999 ? up : 999); i++) mine += i;
  __kmpc_for_static_fini(nullptr, *g);
  if (__kmpc_reduce_nowait(nullptr, *g, 1, 8, &mine, nullptr, nullptr) == 1) {
    total += mine;
    __kmpc_end_reduce_nowait(nullptr, *g, nullptr);
  }
  __kmpc_barrier(nullptr, *g);
}
int main() {
  long cases[][3] = {{0, 99, 1}, {5, 5, 1}, {0, -1, 1}, {10, 0, -3}, {-7, 40, 4}, {0, 2, 1}, {3, 1000, 7}};
  int threads[] = {1, 2, 3, 5};
  for (auto& c : cases) for (int nt : threads) {
    share(34, c[0], c[1], c[2], 0, nt);
    for (long ch : {1L, 3L, 7L}) share(33, c[0], c[1], c[2], ch, nt);
    for (long ch : {1L, 3L, 64L}) dyn_share(c[0], c[1], c[2], ch, nt);
  }
  for (int nt : threads) for (uint64_t n : {1ULL, 2ULL, 1000ULL}) dyn_share_u(n, 7, nt);
  for (int nt : {1, 2, 3}) {
    for (auto& r : ran) r = 0;
    args_ok = 0; total = 0;
    int a0 = 7; long a1 = 8;
    __kmpc_push_num_threads(nullptr, 0, nt);
    __kmpc_fork_call(nullptr, 3, (void*)&micro, &a0, &a1, (void*)nullptr);
    int n = 0;
    for (auto& r : ran) { if (r > 1) fail("twice", nt, r, 0, 0); n += r; }
    if (n != nt || args_ok != nt || total != 499500) fail("fork", nt, n, args_ok, total);
  }
  std::printf(failures ? "failed\n" : "ok\n");
}
"""


def _gxx():
    return shutil.which("g++") or shutil.which("c++")


def _run(tmp_path, name: str, src: str, header_text: str, stdin: bytes = b"", clang: bool = False) -> bytes:
    """Compile src (HEADER: header_text) with g++ -O2 -fopenmp, or with clang and the kernels'
    flags (inductor's -O3 -march=native -fno-trapping-math -ffp-contract=off, then
    `clang_simd.OPENMP_PASSTHROUGH`: libmvec's vector functions in vectorized loops),
    run it on stdin and return its output."""
    h = tmp_path / f"{name}.h"
    h.write_text(header_text)
    f = tmp_path / f"{name}.cpp"
    f.write_text(src.replace("HEADER", str(h)))
    exe = tmp_path / name
    if clang:
        cmd = [clang_simd.compiler(), "-std=c++17", "-O3", "-march=native", "-fno-trapping-math", "-ffp-contract=off",
               *clang_simd.OPENMP_PASSTHROUGH, str(f),
               "-o", str(exe), *(f"-l{lib}" for lib in clang_simd.OPENMP_LIBS)]
    else:
        cmd = [_gxx(), "-std=c++17", "-O2", "-fopenmp", str(f), "-o", str(exe)]
    subprocess.run(cmd, check=True, capture_output=True)
    return subprocess.run([str(exe)], check=True, capture_output=True, input=stdin).stdout


def test_kmp_entry_points_on_libgomp_share_every_loop_out_once(tmp_path):
    """KMP_GOMP's static loop shares (libomp's schedules 34 and 33, chunks 1/3/7) and dynamic
    ones (schedule 35, chunks 1/3/64: the kernels' `schedule(dynamic, ...)`), on 1, 2, 3 and 5
    threads, for loops up, down, empty, of one iteration and of strides 1, 3, 4, 7: every
    iteration once, nothing outside, exactly one thread told it has the last (and it ran it).
    __kmpc_fork_call runs the microtask once on each of the pushed number of threads, with
    gtid = the thread's number and the arguments passed; a critical reduction sums right."""
    if _gxx() is None:
        pytest.skip("no C++ compiler")
    out = _run(tmp_path, "kmp", _KMP_PROGRAM, clang_simd.KMP_GOMP).decode()
    assert out.strip().endswith("ok"), out


@pytest.mark.parametrize("mutant", [("(tid < extras ? tid : extras)", "tid"),
                                    ("*stride = span * U(nth);", "*stride = span;"),
                                    ("if (last) *last = tid == nth - 1;", "if (last) *last = 1;"),
                                    ("i32 g = omp_get_thread_num(), b = g;", "i32 g = 0, b = g;"),
                                    ("*lo = T(s); *up = T(e - dispatch.st);", "*lo = T(s); *up = T(e);"),
                                    ("long(up) + long(st)", "long(up)"),
                                    ("if (last) *last = e == dispatch.end;", "if (last) *last = 1;")])
def test_a_wrong_kmp_entry_point_fails_the_check(tmp_path, mutant):
    """(a lost remainder of the balanced shares, a chunk stride of one thread, every thread told
    it has the last iteration, gtid 0 on every thread; a dynamic chunk one past its end, the
    last iteration lost, every chunk the last: each fails the program above)"""
    if _gxx() is None:
        pytest.skip("no C++ compiler")
    wrong = clang_simd.KMP_GOMP.replace(*mutant)
    assert wrong != clang_simd.KMP_GOMP
    out = _run(tmp_path, "kmpwrong", _KMP_PROGRAM, wrong).decode()
    assert "failed" in out, out


def _scores(refs: dict, got) -> dict:
    """name -> (worst error in ulps of got's dtype against the float64 reference, its NaN and
    infinity mismatches, its sign mismatches) for each function's row of got."""
    res = {}
    for k, (name, ref) in enumerate(refs.items()):
        r, x = ref.to(got.dtype), got[k]  # (the correctly rounded value in got's precision)
        ok = ~r.isnan() & ~x.isnan()
        fin = ok & r.isfinite()
        step = (torch.nextafter(r[fin].abs(), torch.tensor(float("inf"), dtype=r.dtype)) - r[fin].abs()).double()
        ulp = (x[fin].double() - ref[fin]).abs() / step
        wrong = int((r.isnan() != x.isnan()).sum()) + int((ok & r.isinf() & (x != r)).sum())
        res[name] = (float(ulp.max()), wrong, int((r[ok].signbit() != x[ok].signbit()).sum()))
    return res


_MATH64_PROGRAM = r"""
#include "HEADER"
#include <cstdio>
#include <vector>
int main() {
  int n; if (std::fread(&n, 4, 1, stdin) != 1) return 1;
  std::vector<double> a(n), b(n), out(10 * size_t(n));
  if (std::fread(a.data(), 8, n, stdin) != size_t(n) || std::fread(b.data(), 8, n, stdin) != size_t(n)) return 1;
  for (int i = 0; i < n; i++) {
    out[i] = mcrender_math::atan2(a[i], b[i]);
    out[n + i] = mcrender_math::atan(a[i]);
    out[2 * n + i] = mcrender_math::erf(a[i]);
    out[3 * n + i] = mcrender_math::log1p(b[i]);
    out[4 * n + i] = mcrender_math::erfinv(b[i]);
    out[5 * n + i] = mcrender_math::exp(a[i] * 107.0);
    out[6 * n + i] = mcrender_math::log(std::fabs(b[i]) * (i % 5 == 0 ? -1.0 : 1.0));
    out[7 * n + i] = mcrender_math::log(std::fabs(a[i]) * 1e-300);
    out[8 * n + i] = mcrender_math::asin(b[i]);
    out[9 * n + i] = mcrender_math::acos(b[i]);
  }
  std::fwrite(out.data(), 8, out.size(), stdout);
}
"""
SPECIAL64 = [0.0, -0.0, float("inf"), float("-inf"), float("nan"), 1.0, -1.0, 5e-324, -5e-324, 0.5, -0.5,
             1.0000000000000002, -0.9999999999999999, 1.7976931348623157e308, 6.0, -6.0, 1 - 2.0 ** -53]


def _math64_errors(tmp_path, header_text: str, clang: bool = False) -> dict:
    """Each double MATH function's worst error in float64 ulps against torch's float64 (itself
    within 1 ulp), its NaN and infinity mismatches and its sign mismatches, on 2^20 + 17^2
    arguments: wide magnitudes, [-7, 7] (erf's three ranges), [-1, 1] and tails 1 - 10^-k
    (erfinv's), every pair of special values."""
    g = torch.Generator().manual_seed(6)
    n = 1 << 18
    f64 = dict(dtype=torch.float64)
    wide = lambda: torch.randn(n, generator=g, **f64) * torch.exp(torch.empty(n, **f64).uniform_(-300, 300, generator=g))
    sp = torch.tensor(SPECIAL64, **f64)
    tails = (1 - 10 ** torch.empty(n, **f64).uniform_(-15.5, -0.3, generator=g)) * torch.where(
        torch.rand(n, generator=g) < 0.5, -1.0, 1.0).double()
    a = torch.cat([wide(), torch.empty(n, **f64).uniform_(-7, 7, generator=g), torch.empty(n, **f64).uniform_(-1.5, 1.5, generator=g),
                   torch.empty(n, **f64).uniform_(-1, 1, generator=g), sp.repeat_interleave(len(sp))])
    b = torch.cat([wide(), torch.empty(n, **f64).uniform_(-1, 1, generator=g), tails,
                   torch.empty(n, **f64).uniform_(-1e-3, 1e-3, generator=g), sp.repeat(len(sp))])
    m = a.numel()
    sign = torch.where(torch.arange(m) % 5 == 0, -1.0, 1.0).double()
    raw = _run(tmp_path, "math64", _MATH64_PROGRAM, "#pragma once\n" + header_text,
               struct.pack("<i", m) + a.numpy().tobytes() + b.numpy().tobytes(), clang)
    got = torch.frombuffer(bytearray(raw), **f64).reshape(10, m)
    # (torch's float64 log1p flushes a subnormal argument to +0: log1p(x) = x there)
    refs = {"atan2": torch.atan2(a, b), "atan": torch.atan(a), "erf": torch.erf(a),
            "log1p": torch.where(b.abs() < 1e-300, b, torch.log1p(b)), "erfinv": torch.erfinv(b),
            "exp": torch.exp(a * 107.0),  # (107 a: [-749, 749] from [-7, 7], both ends included)
            "log": torch.log(b.abs() * sign),  # (negative, zero, subnormal, huge arguments among them)
            "log_small": torch.log(a.abs() * 1e-300),  # (down to subnormals)
            "asin": torch.asin(b), "acos": torch.acos(b)}  # (b: [-1, 1], its tails, |b| > 1, specials)
    return _scores(refs, got)


def test_double_vector_math_functions_are_within_four_ulps_with_the_special_values_of_std(tmp_path):
    """MATH's float64 atan2, atan, erf, erfinv, log1p, exp, log, asin and acos (the Beckmann
    sampler's and the spherical triangle's float64 math: std::'s and ATen's keep their loops
    scalar): at most 4 ulps of double from torch's everywhere tested (measured with g++: atan2 3,
    atan 2, erf 2, log1p 2, erfinv 4, exp 1, log 1, asin 3, acos 3), erfinv's
    tails, exp's subnormal and overflowing results and log's subnormal, zero and negative arguments
    included, NaN exactly where torch gives NaN, the
    signs as torch's."""
    if _gxx() is None:
        pytest.skip("no C++ compiler")
    for name, (ulp, nans, signs) in _math64_errors(tmp_path, clang_simd.MATH).items():
        assert ulp <= 4.0 and nans == 0 and signs == 0, (name, ulp, nans, signs)


def test_double_vector_math_functions_compiled_as_the_kernels_are_within_four_ulps(tmp_path):
    """The same check, the program compiled by clang with the kernels' flags: its loop
    vectorized, exp and log libmvec's vector functions where clang maps the loop's vector width
    to them (up to 4 ulps themselves)."""
    if clang_simd.compiler() is None:
        pytest.skip(f"no clang: {clang_simd.why_not()}")
    for name, (ulp, nans, signs) in _math64_errors(tmp_path, clang_simd.MATH, clang=True).items():
        assert ulp <= 4.0 and nans == 0 and signs == 0, (name, ulp, nans, signs)


@pytest.mark.parametrize("mutant", [("-0.37612638903183754", "-0.37988765292215591"),
                                    ("-0.0018109803028142997", "-0.0018290901058424427"),
                                    ("(a >= 6.0 ? 0.0", "(a >= 5.0 ? 0.0"),
                                    ("k < 3; k++) {  // Halley", "k < 2; k++) {  // Halley"), ("(a <= 0.5 ? lo - a", "(a <= 1.0 ? lo - a"),
                                    ("x -= d / (1.0 + x * d)", "x -= d"),
                                    ("0.4636476090008061", "0.4636476090008066"), ("z * (1.0 / 9", "z * (1.0 / 8.91"),
                                    ("log(u) * (x / (u - 1.0))", "log(u)"),
                                    ("std::signbit(x) ? T(3.141592653589793) - r : r", "x < T(0) ? T(3.141592653589793) - r : r"),
                                    ("1.90821492927058770002e-10", "1.90821492927058770002e-9"),
                                    ("2.505210838544172e-08", "2.530262946928614e-08"),
                                    ("std::fmax(x, -746.0)", "std::fmax(x, -740.0)"),
                                    ("k1 = std::floor(0.5 * k), k2 = k - k1", "k1 = k, k2 = 0.0"),
                                    ("z * (0.4 + z", "z * (0.404 + z"), ("e += half ? 1 : 0;", "e += 0;"),
                                    ("- (sub ? 54 : 0)", "- (sub ? 53 : 0)"),
                                    ("(f - (hf - (s * (hf + R)", "(f - (hf * 1.01 - (s * (hf + R)"),
                                    ("(x == 0.0 ? -INFINITY", "(x == 0.0 ? INFINITY"),
                                    ("std::fma(-x, x, 1.0)", "1.0 - x * x"),
                                    ("return atan2_of(acos_c(x), x); }", "return 1.5707963267948966 - atan2_of(x, acos_c(x)); }")])
def test_a_wrong_double_math_function_fails_the_check(tmp_path, mutant):
    """(erf's Taylor and Chebyshev coefficients 1% off, erf taken as 1 from 5 on, erfinv with
    two Halley steps, Newton steps or on erf where erfc is needed, atan(1/2) 9 ulps off, atan's t^9
    coefficient 1% off, log1p without its correction, atan2 of -0 taken as positive; exp with the
    low part of ln2 10x off, its r^11 coefficient 1% off, clamped at -740 (the subnormal results
    lost), 2^k as one power (out of range below 2^-1022); log with its z^2 coefficient 1% off,
    1 + f halved above sqrt(2) without its exponent's step, subnormals scaled wrongly,
    f^2/2 1% off, log(0) = +inf; asin's and acos's 1 - x^2 rounded twice, acos as pi/2 - asin:
    each fails the check above)"""
    if _gxx() is None:
        pytest.skip("no C++ compiler")
    wrong = clang_simd.MATH.replace(*mutant)
    assert wrong != clang_simd.MATH
    errs = _math64_errors(tmp_path, wrong)
    assert any(ulp > 4.0 or nans or signs for ulp, nans, signs in errs.values()), errs


_MATH_PROGRAM = r"""
#include "HEADER"
#include <cstdio>
#include <vector>
int main() {
  int n; if (std::fread(&n, 4, 1, stdin) != 1) return 1;
  std::vector<float> a(n), b(n), out(7 * size_t(n));
  if (std::fread(a.data(), 4, n, stdin) != size_t(n) || std::fread(b.data(), 4, n, stdin) != size_t(n)) return 1;
  for (int i = 0; i < n; i++) {
    out[i] = mcrender_math::atan2(a[i], b[i]);
    out[n + i] = mcrender_math::atan(a[i]);
    out[2 * n + i] = mcrender_math::asin(b[i]);
    out[3 * n + i] = mcrender_math::acos(b[i]);
    out[4 * n + i] = mcrender_math::erf(a[i]);
    out[5 * n + i] = mcrender_math::log1p(b[i] * 2.0f - 0.5f + (i % 3 == 0 ? a[i] : 0.0f));
    out[6 * n + i] = mcrender_math::erfinv(b[i]);
  }
  std::fwrite(out.data(), 4, out.size(), stdout);
}
"""
SPECIAL = [0.0, -0.0, float("inf"), float("-inf"), float("nan"), 1.0, -1.0, 1e-45, -1e-45, 0.5, -0.5,
           1.0000001, -0.99999994, 3.4028235e38]


def _erfinv64(y):
    """erfinv in float64 to its last bits: torch's, refined by two Newton steps on erf."""
    x = torch.erfinv(y)
    for _ in range(2):
        x = torch.where(x.isfinite(), x - (torch.erf(x) - y) / (2 / math.sqrt(math.pi) * torch.exp(-x * x)), x)
    return x


def _math_errors(tmp_path, header_text: str) -> dict:
    """Each MATH function's worst error in float32 ulps (against float64 torch), its NaN and
    infinity mismatches and its sign mismatches, on 2^20 + 14^2 arguments: wide magnitudes, [-3, 3] and [-1.05, 1.05], every
    pair of special values."""
    g = torch.Generator().manual_seed(5)
    n = 1 << 19
    wide = lambda: torch.randn(n, generator=g, dtype=torch.float64) * torch.exp(torch.empty(n, dtype=torch.float64).uniform_(-30, 30, generator=g))
    sp = torch.tensor(SPECIAL, dtype=torch.float64)
    a = torch.cat([wide(), torch.empty(n, dtype=torch.float64).uniform_(-3, 3, generator=g), sp.repeat_interleave(len(sp))]).float()
    b = torch.cat([wide(), torch.empty(n, dtype=torch.float64).uniform_(-1.05, 1.05, generator=g), sp.repeat(len(sp))]).float()
    m = a.numel()
    raw = _run(tmp_path, "math", _MATH_PROGRAM, "#pragma once\n" + header_text,
               struct.pack("<i", m) + a.numpy().tobytes() + b.numpy().tobytes())
    got = torch.frombuffer(bytearray(raw), dtype=torch.float32).reshape(7, m)
    a64, b64 = a.double(), b.double()
    lp = (b * 2.0 - 0.5 + torch.where(torch.arange(m) % 3 == 0, a, torch.zeros(()))).double()  # (float32, as the program)
    refs = {"atan2": torch.atan2(a64, b64), "atan": torch.atan(a64), "asin": torch.asin(b64), "acos": torch.acos(b64),
            "erf": torch.erf(a64), "log1p": torch.log1p(lp), "erfinv": _erfinv64(b64)}
    return _scores(refs, got)


def test_vector_math_functions_are_within_three_ulps_with_the_special_values_of_std(tmp_path):
    """MATH's float32 atan2, atan, asin, acos, erf, erfinv and log1p (they vectorize, std::'s and
    ATen's do not): at most 3 ulps
    from the correctly rounded value everywhere tested, NaN exactly where torch gives NaN, and
    the sign of every result (signed zeros, ±pi) as torch's."""
    if _gxx() is None:
        pytest.skip("no C++ compiler")
    for name, (ulp, nans, signs) in _math_errors(tmp_path, clang_simd.MATH).items():
        assert ulp <= 3.0 and nans == 0 and signs == 0, (name, ulp, nans, signs)


@pytest.mark.parametrize("mutant", [("0.1999849f", "0.2019849f"), ("0.045462735f", "0.045917362f"),
                                    ("0.1666675f", "0.1683342f"), ("std::signbit(x) ? T(3.141592653589793) - r : r", "x < T(0) ? T(3.141592653589793) - r : r"),
                                    ("1.5707964f - std::copysign(p, x)", "1.5707964f - p"),
                                    ("0.11283580864720075", "0.11396416673367276"), ("- 0.03664651319554402", "- 0.03701297832749946"),
                                    ("u == 1.0 ? x :", "u == 2.0 ? x :"), ("x / (u - 1.0)", "x / u"),
                                    ("k < 3; k++) x -=", "k < 1; k++) x -="), ("a == 1.0 ? std::copysign(INFINITY, yf) : r", "r")])
def test_a_wrong_math_function_fails_the_check(tmp_path, mutant):
    """(a coefficient 1% off in atan, two in asin and two in erf's two ranges, atan2 of -0 taken
    as positive, acos losing the sign of small arguments, log1p without its small-argument case
    or its correction, erfinv with one Newton step or without its infinities: each fails the
    check above)"""
    if _gxx() is None:
        pytest.skip("no C++ compiler")
    wrong = clang_simd.MATH.replace(*mutant)
    assert wrong != clang_simd.MATH
    errs = _math_errors(tmp_path, wrong)
    assert any(ulp > 3.0 or nans or signs for ulp, nans, signs in errs.values()), errs


_SINCOS_PROGRAM = r"""
#include "HEADER"
#include <cstdio>
#include <vector>
int main() {
  int n; if (std::fread(&n, 4, 1, stdin) != 1) return 1;
  std::vector<float> a(n), out(4 * size_t(n));
  if (std::fread(a.data(), 4, n, stdin) != size_t(n)) return 1;
  // the same functions in a vector loop and in a loop kept scalar (as a vector loop's remainder)
#pragma omp simd
  for (int i = 0; i < n; i++) { out[i] = mcrender_math::sin(a[i]); out[n + i] = mcrender_math::cos(a[i]); }
#pragma clang loop vectorize(disable)
  for (int i = 0; i < n; i++) { out[2 * n + i] = mcrender_math::sin(a[i]); out[3 * n + i] = mcrender_math::cos(a[i]); }
  std::fwrite(out.data(), 4, out.size(), stdout);
}
"""


def _sincos_args():
    """2^19 float arguments: [-8, 8], wide magnitudes up to 3e38, the floats nearest to k pi/2
    and their neighbours towards 0 (random k up to 10^7) and the special values."""
    g = torch.Generator().manual_seed(9)
    n = 1 << 17
    f64 = dict(dtype=torch.float64)
    wide = torch.where(torch.rand(n, generator=g) < 0.5, -1.0, 1.0).double() * torch.exp2(
        torch.empty(n, **f64).uniform_(-40, 127.9, generator=g))
    k = torch.randint(1, 10 ** 7, (n,), generator=g).double()
    near = torch.cat([(k * math.pi / 2).float(), torch.nextafter((k[: n // 2] * math.pi / 2).float(),
                                                                torch.tensor(0.0))]).double()
    sp = torch.tensor(SPECIAL + [1e30, -1e30, 2.0 ** 30, 2.0 ** 30 - 64, 2.0 ** 24, 16777215.0], **f64)
    return torch.cat([torch.empty(n, **f64).uniform_(-8, 8, generator=g), wide, near[: n + n // 2], sp]).float()


def _sincos(tmp_path, header_text: str, clang: bool):
    a = _sincos_args()
    raw = _run(tmp_path, "sincos", _SINCOS_PROGRAM, "#pragma once\n" + header_text,
               struct.pack("<i", a.numel()) + a.numpy().tobytes(), clang)
    return a, torch.frombuffer(bytearray(raw), dtype=torch.float32).reshape(4, -1)


def _check_sincos(tmp_path, header_text: str) -> None:
    a, got = _sincos(tmp_path, header_text, clang=True)
    a64 = a.double()
    for name, (ulp, nans, signs) in _scores({"sin": torch.sin(a64), "cos": torch.cos(a64)}, got[:2]).items():
        assert ulp <= 1.0 and nans == 0 and signs == 0, (name, ulp, nans, signs)
    assert torch.equal(got[:2].view(torch.int32), got[2:].view(torch.int32)), "vector and scalar loops differ"


def test_float_sin_and_cos_are_within_one_ulp_and_the_same_in_vector_lanes_and_remainders(tmp_path):
    """MATH's float32 sin and cos: within 1 ulp of the correctly rounded value (torch's float64 of
    the argument as reference) on arguments up to 3e38, near multiples of pi/2 included, NaN
    exactly where torch gives NaN, the signs as torch's (sin(-0) = -0); compiled by clang with
    the kernels' flags, a vector loop gives the bits of a scalar loop (libmvec's vector sinf
    against libm's scalar one did not: a stage's values changed with the rows its threads' loops
    ended on)."""
    if clang_simd.compiler() is None:
        pytest.skip(f"no clang: {clang_simd.why_not()}")
    _check_sincos(tmp_path, clang_simd.MATH)


def test_the_sin_reductions_four_parts_of_one_over_two_pi_are_its_last_bits():
    """MATH's 1/(2 pi) in four doubles: each the nearest double to what the parts before it leave
    (against mpmath at 400 bits). A last part one ulp off changes a huge argument's result by
    ~1e-30 only, and the third part's ulp by ~1e-10, which the ulp check above cannot see."""
    mp = pytest.importorskip("mpmath")
    mp.mp.prec = 400
    rest = 1 / (2 * mp.pi)
    for j in range(4):
        text = clang_simd.MATH.split(f"INV_2PI_{j} = ", 1)[1].split(",", 1)[0].split(";", 1)[0]
        part = float.fromhex(text.strip())
        assert part == float(rest), (j, text)
        rest -= part
    assert abs(rest) < mp.mpf(2) ** -215


@pytest.mark.parametrize("mutant", [("1.0 / 5040", "1.0 / 4990"), ("1.0 / 40320", "1.0 / 39920"),
                                    ("r = std::fma(-k, 6.123233995736766e-17, r);", ""),
                                    ("af >= 1073741824.0f", "af >= 3.4e38f"),
                                    ("-0x1.6b01ec5417056p-57", "-0x1.6b01ec5417059p-57"),
                                    ("  err += e2;\n  two_sum", "  two_sum"),
                                    ("(q & 2) ? -s : s", "(q & 1) ? -s : s"),
                                    ("(float)(std::signbit(x) ? -s : s)", "(float)s"),
                                    ("float sin(float x) {", "float sin_unused(float x) {")])
def test_a_wrong_float_sin_or_cos_fails_the_check(tmp_path, mutant):
    """(a coefficient 1% off in sin and in cos, the reduction without its second part of pi/2 or
    without its reduction mod 2 pi, 1/(2 pi)'s second part 3 ulps off, a rounding error of the
    sum of its parts dropped, a quadrant's sign wrong, sin of negative arguments positive, sin
    left to std::sin (libmvec in the vector loop): each fails the check above)"""
    if clang_simd.compiler() is None:
        pytest.skip(f"no clang: {clang_simd.why_not()}")
    wrong = clang_simd.MATH.replace(*mutant)
    assert wrong != clang_simd.MATH
    with pytest.raises(AssertionError):
        _check_sincos(tmp_path, wrong)


def _vector_remarks(tmp_path, header_text: str, ops) -> dict:
    """Compile, with the kernels' flags, one `omp simd` loop per (function, type) that also
    gathers through an index array (as the stages' loops do), and return clang's vectorizer
    verdict per loop: True where it reports the loop vectorized."""
    loops, where = [], {}
    for op in ops:
        for ctype in ("float", "double"):
            call = f"mcrender_math::{op}(x, x)" if op == "atan2" else f"mcrender_math::{op}(x)"
            loops.append(f"#pragma omp simd\nfor (long i = 0; i < n; i++) {{ {ctype} x = ({ctype})a[i] + "
                         f"({ctype})t[3 * j[i] + 2]; o_{ctype}[i] = {call}; }}")
            where[len(loops)] = (op, ctype)
    body = "\n".join(loops)
    src = ('#include "HEADER"\nextern "C" void k(const float* a, const long* j, const float* t, float* o_float, '
           f'double* o_double, long n) {{\n{body}\n}}\n')
    h = tmp_path / "vec.h"
    h.write_text("#pragma once\n#include <cmath>\ntemplate <class T> T calc_erfinv(T x) { return x; }\n" + header_text)
    f = tmp_path / "vec.cpp"
    f.write_text(src.replace("HEADER", str(h)))
    out = subprocess.run([clang_simd.compiler(), "-std=c++17", "-O3", "-march=native", "-fno-trapping-math",
                          "-ffp-contract=off", *clang_simd.OPENMP_PASSTHROUGH, "-c", str(f), "-o",
                          str(tmp_path / "vec.o"), "-Rpass=loop-vectorize", "-Rpass-missed=loop-vectorize"],
                         check=True, capture_output=True, text=True).stderr
    lines = [int(m.group(1)) for m in re.finditer(r"vec\.cpp:(\d+):\d+: remark: vectorized loop", out)]
    # clang names a loop by its pragma's line: 3, 5, 7, ... (line 1: the include, 2: the signature)
    return {key: 3 + 2 * (i - 1) in lines for i, key in where.items()}


def test_every_math_function_vectorizes_in_a_loop_that_gathers(tmp_path):
    """Each of MATH's functions, float and double, in an `omp simd` loop that also gathers through
    an index: clang vectorizes the loop. (A function that loads from a table (as float sin and cos
    once did) carries no mark of the loop's parallel accesses; clang then must prove the loop's
    pointers apart, cannot for the gather, and leaves the whole loop scalar: the Veach scene's
    light stage ran scalar so.)"""
    if clang_simd.compiler() is None:
        pytest.skip(f"no clang: {clang_simd.why_not()}")
    verdict = _vector_remarks(tmp_path, clang_simd.MATH, clang_simd.MATH_OPS)
    assert all(verdict.values()), [k for k, v in verdict.items() if not v]


def test_a_table_in_a_math_function_fails_the_vectorization_check(tmp_path):
    """(sin of float reading 2^e mod 2 pi from a table of 98 entries, as it did: its loops stay scalar)"""
    if clang_simd.compiler() is None:
        pytest.skip(f"no clang: {clang_simd.why_not()}")
    table = "static constexpr double TABLE[98] = {" + ", ".join(str(float(i)) for i in range(98)) + "};\n"
    wrong = clang_simd.MATH.replace("MCRENDER_MATH_INLINE void two_e_mod_2pi(int e, double& th, double& tl) {",
                                    table + "MCRENDER_MATH_INLINE void two_e_mod_2pi(int e, double& th, double& tl) {"
                                    "\n  th = TABLE[e - 7]; tl = 0.0; return;")
    assert wrong != clang_simd.MATH
    verdict = _vector_remarks(tmp_path, wrong, ["sin", "cos", "exp"])
    assert not verdict[("sin", "float")] and not verdict[("cos", "float")]
    assert verdict[("exp", "float")] and verdict[("exp", "double")]


# ---- index checks after the loop ----

_KERNEL = """#include <torch/csrc/inductor/cpp_prefix.h>
extern "C"  void  kernel(const float* in_ptr0, const int64_t* in_ptr1, float* out_ptr0, const int64_t ks0)
{
    std::atomic<int> inductor_cpu_integer_div_error{0};
    inductor_cpu_integer_div_error_flag = &inductor_cpu_integer_div_error;
    #pragma omp parallel
    {
        int tid = omp_get_thread_num();
        {
            #pragma omp for simd
            for(int64_t x0=static_cast<int64_t>(0L); x0<static_cast<int64_t>(ks0); x0+=static_cast<int64_t>(1L))
            {
                {
                    {
                        auto tmp7 = in_ptr1[static_cast<int64_t>(x0)];
                        auto tmp8 = tmp7;
                        auto tmp0 = c10::convert<int64_t>(tmp8);
                        AOTI_TORCH_CHECK((0 <= tmp0) & (tmp0 < 36L), "index out of bounds: 0 <= tmp0 < 36L");
                        auto tmp1 = in_ptr0[static_cast<int64_t>(tmp7 + 36L*x0)];
                        out_ptr0[static_cast<int64_t>(x0)] = tmp1;
                    }
                }
            }
        }
        {
            #pragma omp for
            for(int64_t x0=static_cast<int64_t>(0L); x0<static_cast<int64_t>(ks0); x0+=static_cast<int64_t>(1L))
            {
                auto tmp2 = in_ptr1[static_cast<int64_t>(x0)];
                AOTI_TORCH_CHECK(tmp2 < 36L, "index out of bounds: tmp2 < 36L");
                out_ptr0[static_cast<int64_t>(x0)] += in_ptr0[static_cast<int64_t>(tmp2)];
            }
        }
    }
    inductor_cpu_integer_div_error_flag = nullptr;
    inductor_cpu_throw_if_integer_div_error(inductor_cpu_integer_div_error);
}
"""


def test_index_checks_of_simd_loops_move_after_the_loops():
    """In an `omp for simd` loop the check becomes the loop's OR reduction and a read of index 0
    where it fails; after the kernel's loops one check raises, naming the bounds; a check in a
    loop that is not `omp for simd` stays where it was, and so do the checks of a loop that loads
    with a checked value before its check, whose bound is not a literal >= 1, that checks an
    index of the loop's variables alone which no load names, or that defines a name twice in
    one nest (two nests of a
    loop, with names of their own, are each deferred); text not in inductor's layout is kept."""
    out = clang_simd.defer_index_checks(_KERNEL)
    flag = clang_simd.FLAG
    lines = [ln.strip() for ln in out.splitlines()]
    assert f"#pragma omp for simd reduction(|:{flag})" in lines
    # (the load reads tmp7, of which the checked tmp0 is a conversion: every alias is clamped)
    assert (f"{{ const bool mcrender_in = (0 <= tmp0) & (tmp0 < 36L); {flag} |= !mcrender_in; "
            f"tmp7 = mcrender_in ? tmp7 : decltype(tmp7)(0); tmp8 = mcrender_in ? tmp8 : decltype(tmp8)(0); "
            f"tmp0 = mcrender_in ? tmp0 : decltype(tmp0)(0); }}") in lines
    assert 'AOTI_TORCH_CHECK(tmp2 < 36L, "index out of bounds: tmp2 < 36L");' in lines  # (not simd: kept)
    assert "#pragma omp for" in lines and lines.count(f"int {flag} = 0;") == 1
    k = lines.index(f'AOTI_TORCH_CHECK(!{flag}, "index out of bounds (checked after the loops): 0 <= tmp0 < 36L");')
    assert lines[k - 1] == "inductor_cpu_integer_div_error_flag = nullptr;"
    assert lines.index(f"int {flag} = 0;") < lines.index("#pragma omp parallel") < k
    assert clang_simd.defer_index_checks(_KERNEL.replace("std::atomic<int> inductor_cpu_integer_div_error{0};", "")) \
        == _KERNEL.replace("std::atomic<int> inductor_cpu_integer_div_error{0};", "")
    no_checks = _KERNEL.replace('AOTI_TORCH_CHECK((0 <= tmp0) & (tmp0 < 36L), "index out of bounds: 0 <= tmp0 < 36L");', "")
    assert clang_simd.defer_index_checks(no_checks) == no_checks
    early = _KERNEL.replace("auto tmp8 = tmp7;", "auto tmp8 = tmp7; auto tmp9 = in_ptr0[static_cast<int64_t>(tmp8)];")
    assert "AOTI_TORCH_CHECK((0 <= tmp0)" in clang_simd.defer_index_checks(early)  # (a load before its check: kept)
    kept = {  # (each keeps the loop's checks)
        "a bound not known at build time": _KERNEL.replace("(tmp0 < 36L), \"index out of bounds: 0 <= tmp0 < 36L\"",
                                                           "(tmp0 < ks1), \"index out of bounds: 0 <= tmp0 < ks1\""),
        "a bound of 0": _KERNEL.replace("36L", "0L"),
        "a direct index that no load names": _KERNEL.replace(
            "auto tmp7 = in_ptr1[static_cast<int64_t>(x0)];", "auto tmp7 = x0 + 5L;").replace(
            "in_ptr0[static_cast<int64_t>(tmp7 + 36L*x0)]", "in_ptr0[static_cast<int64_t>(5L + x0)]"),
        "a name defined twice": _KERNEL.replace("                        out_ptr0[static_cast<int64_t>(x0)] = tmp1;",
                                                "                        auto tmp7 = tmp1;\n"
                                                "                        out_ptr0[static_cast<int64_t>(x0)] = tmp7;"),
    }
    for why, text in kept.items():
        assert text != _KERNEL, why
        assert "mcrender_in" not in clang_simd.defer_index_checks(text), why
    # (a data-dependent index that no load names: inductor folded its load; deferred)
    folded = clang_simd.defer_index_checks(_KERNEL.replace("in_ptr0[static_cast<int64_t>(tmp7 + 36L*x0)]",
                                                           "in_ptr0[static_cast<int64_t>(36L*x0)]"))
    assert "mcrender_in" in folded and "AOTI_TORCH_CHECK((0 <= tmp0)" not in folded
    # two nests in one loop (an outer-loop fusion), each with its own names from tmp0: each
    # nest's check deferred with its own clamp
    lines0 = _KERNEL.split("\n")
    a = lines0.index("                {")
    b = a + lines0[a:].index("                }")
    two = "\n".join(lines0[:b + 1] + lines0[a:b + 1] + lines0[b + 1:])
    out2 = clang_simd.defer_index_checks(two)
    assert out2.count("tmp7 = mcrender_in ? tmp7 : decltype(tmp7)(0);") == 2 and "AOTI_TORCH_CHECK((0 <=" not in out2
    src = clang_simd.kernel_source(_KERNEL)
    assert src.splitlines()[1] == f'#include "{clang_simd.header()}"'


def _gather_stage(table, idx, x):
    return table[idx] * x + x.sin()


@pytest.mark.slow
def test_a_split_clang_gather_checks_its_indices_after_the_loop_and_runs_on_torchs_threads(monkeypatch, tmp_path):
    """Where clang++ is there: a split-clang package of a gather gives the eager values; an index
    out of bounds still raises (checked after the loop, not inside it); its library needs no
    libomp (the kernels run on libgomp, torch's OpenMP), and its loop is the OR reduction."""
    _split_clang_builds(monkeypatch, tmp_path)
    g = torch.Generator().manual_seed(4)
    n = 4096
    table = torch.randn(36, generator=g)
    idx = torch.randint(0, 36, (n,), generator=g)
    x = torch.randn(n, generator=g)
    _, spec, leaves, batched = aot.args_key(((table, idx, x), {}), n)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        pkg = aot.build("toygather", lambda _, a, k: _gather_stage(*a, **k), None, spec, leaves, batched)
    assert pkg.variant == "split-clang"
    for m in (n, 333):
        _, _, lv, _ = aot.args_key(((table, idx[:m], x[:m]), {}), m)
        torch.testing.assert_close(pkg(lv), _gather_stage(table, idx[:m], x[:m]), rtol=1e-5, atol=1e-6)
    bad = idx.clone()
    bad[1234] = 36
    _, _, lv, _ = aot.args_key(((table, bad, x), {}), n)
    with pytest.raises(Exception, match="index out of bounds"):
        pkg(lv)
    with zipfile.ZipFile(next(tmp_path.glob("toygather*.pt2"))) as z:
        names = z.namelist()
        src = "".join(z.read(k).decode() for k in names if k.endswith("kernel.cpp"))
        lib = b"".join(z.read(k) for k in names if k.endswith(".so"))
    assert f"reduction(|:{clang_simd.FLAG})" in src and "AOTI_TORCH_CHECK((0 <=" not in src
    assert b"libgomp.so" in lib and b"libomp.so" not in lib

"""Vector code for the fused stages on the CPU: inductor's scalar C++ compiled by clang, its
parallel loops marked `omp for simd` (the `split-clang` build variant of mcrender.aot).

Why: inductor's own vector code for the stages spends its time on masks (bool tensors are
converted and stored lane by lane) and its scalar code passes g++ `-fno-tree-loop-vectorize`.
Left to the C compiler, the stages' loops still stay scalar: g++ finds no vector type for bool
loads; clang cannot prove the loop's pointers apart ("cannot identify array bounds") and cannot
vectorize the calls to `nextafterf` (the robust ray offsets call it ~11 times a row). So a
`split-clang` build

- marks each parallel loop of a kernel `#pragma omp for simd`: its iterations are independent
  already (`omp for` shares them out between threads in any order), now also within a thread's
  lanes; reduction loops are left as they are;
- writes nextafter as integer arithmetic on the float's bits (the same value as
  `std::nextafter` for every input: NaN, ±0, subnormals, ±inf; tested against torch.nextafter);
- compiles the kernels with clang (`MCRENDER_CLANG`, else `clang++` or the newest `clang++-N` on
  the PATH), found once per process together with its OpenMP (a test program is compiled).

Not the default: measured on the 2-core AVX2 CPU (README, Speed), the Cornell box's light stage
alone (2^17 rows, the same outputs) takes 31.6 ns per row against 107.7 for `split-scalar`
(g++), 54.5 against 207.6 on one thread; but in a render 89 against 117 (one thread: 105
against 208). clang leaves the other stages' loops scalar (inductor's index bounds checks,
which may throw, are inside them; deleted, the loops vectorize) and runs them slower than g++:
Cornell's vertex stage 123 against 84, the continuation 110 against 73, the Veach scene's
stages 39 / 156 / 326 against 35 / 121 / 266 (the builds' own timing).
`MCRENDER_AOT_VARIANTS=split-scalar,split-clang` builds both and keeps the faster per stage.

clang's OpenMP runtime is LLVM's libomp, beside torch's libgomp in one process: its threads
would spin for 200 ms after each kernel while torch's threads compute, so KMP_BLOCKTIME
defaults to 0 here (they sleep at once; a user's setting is kept), and `set_threads` passes
torch's thread count on to it (mcrender.threads).
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import subprocess
import tempfile
from typing import Optional

# nextafter(a, b) of float and double as integer arithmetic on the bits, branch-free: the value
# of std::nextafter (NaN in: NaN out; a == b: b; from ±0 the smallest subnormal toward b; else
# one ulp toward b, which the bits' integer order gives on each side of zero); other types
# (half precision) keep std::nextafter
NEXTAFTER = (
    "[](auto a, auto b) {"
    " using T = decltype(a);"
    " if constexpr (sizeof(T) != 4 && sizeof(T) != 8) { return std::nextafter(a, b); } else {"
    " using I = std::conditional_t<sizeof(T) == 4, int32_t, int64_t>;"
    " I i; std::memcpy(&i, &a, sizeof(T));"
    " I j = (a == T(0)) ? ((b > a) ? I(1) : I(I(1) | (I(1) << (8 * sizeof(T) - 1))))"
    " : (((b > a) == (a > T(0))) ? I(i + 1) : I(i - 1));"
    " T r; std::memcpy(&r, &j, sizeof(T));"
    " return (a != a || b != b) ? T(a + b) : ((a == b) ? b : r); } }")

_found: dict = {}  # "cxx": the clang++ found (or None), "why": why none


def compiler() -> Optional[str]:
    """The clang++ that builds `split-clang` packages, or None (see `why_not`). Looked up once per
    process: MCRENDER_CLANG, else clang++, else the newest clang++-N on the PATH, kept if it
    compiles and links an OpenMP program."""
    if "cxx" not in _found:
        _found["cxx"], _found["why"] = _find()
    return _found["cxx"]


def why_not() -> str:
    """Why `compiler()` is None ('' when there is one)."""
    compiler()
    return _found["why"]


def _find() -> tuple:
    named = os.environ.get("MCRENDER_CLANG", "").strip()
    if named:
        names = [named]
    else:
        names = ["clang++"] + [f"clang++-{v}" for v in range(30, 13, -1)]
    cands = [p for p in (shutil.which(n) for n in names) if p]
    if not cands:
        return None, (f"MCRENDER_CLANG={named!r} is not on the PATH" if named
                      else "no clang++ on the PATH")
    cxx = cands[0]
    src = "#include <omp.h>\nint main() { int n = 0;\n#pragma omp parallel reduction(+:n)\n n += 1;\n return n > 0 ? 0 : 1; }\n"
    with tempfile.TemporaryDirectory(prefix="mcrender-clang") as d:
        f = os.path.join(d, "t.cpp")
        with open(f, "w") as fh:
            fh.write(src)
        try:
            r = subprocess.run([cxx, "-fopenmp", f, "-o", os.path.join(d, "t")], capture_output=True,
                               text=True, timeout=60)
        except (OSError, subprocess.SubprocessError) as exc:
            return None, f"{cxx} did not run: {exc}"
        if r.returncode != 0:
            first = (r.stderr.strip().splitlines() or [""])[0][:200]
            return None, f"{cxx} -fopenmp does not build an OpenMP program (libomp's headers missing?): {first}"
    return cxx, ""


@contextlib.contextmanager
def codegen():
    """While in it, inductor's C++ code generation marks parallel loops `omp for simd` and writes
    nextafter as bit arithmetic (module docstring). Raises RuntimeError where this torch's
    inductor lacks the hooks (LoopLevel.lines, CppOverrides.nextafter)."""
    try:
        from torch._inductor.codegen import cpp as icpp
        lines, nextafter = icpp.LoopLevel.lines, icpp.CppOverrides.__dict__["nextafter"]
    except (ImportError, AttributeError, KeyError) as exc:
        raise RuntimeError(f"this torch's inductor has no hook for the split-clang variant: {exc}") from None

    def simd_lines(self):
        out = lines(self)
        if out and self.parallel and not self.is_reduction and not getattr(self, "simd_vec", False) \
                and isinstance(out[0], str) and out[0].startswith("#pragma omp for") and "simd" not in out[0]:
            out = [out[0].replace("#pragma omp for", "#pragma omp for simd", 1), *out[1:]]
        return out

    icpp.LoopLevel.lines = simd_lines
    icpp.CppOverrides.nextafter = staticmethod(lambda x, y: f"{NEXTAFTER}({x}, {y})")
    try:
        yield
    finally:
        icpp.LoopLevel.lines = lines
        icpp.CppOverrides.nextafter = nextafter


_state: dict = {"loaded": False, "lib": None, "warned": False}


def before_load() -> None:
    """Call before the first split-clang package runs: libomp's threads sleep at once after a
    kernel (KMP_BLOCKTIME=0) unless the user set otherwise; libomp reads it when it starts."""
    os.environ.setdefault("KMP_BLOCKTIME", "0")
    _state["loaded"] = True


def set_threads(n: int) -> None:
    """Give libomp (where a split-clang package has loaded it) torch's thread count n, for the
    kernels this thread calls."""
    if not _state["loaded"]:
        return
    lib = _state["lib"]
    if lib is None:
        for name in ("libomp.so.5", "libomp.so"):
            try:
                lib = ctypes.CDLL(name, mode=getattr(os, "RTLD_NOLOAD", 4) | ctypes.RTLD_GLOBAL)
                break
            except OSError:
                continue
        if lib is None:  # (said once: the kernels then take libomp's own count, every core)
            if not _state["warned"]:
                _state["warned"] = True
                import warnings
                warnings.warn(f"mcrender: libomp is not loaded, so split-clang kernels do not take "
                              f"torch's thread count ({n}); they use every core", RuntimeWarning)
            return
        _state["lib"] = lib
    lib.omp_set_num_threads(ctypes.c_int(int(n)))

"""Small C loops built once per machine with the system C compiler and called through ctypes
on torch's own CPU buffers: the Embree query loop (`mcrender.geometry.embree_native`, with its
all-pairs kernel for small meshes, `mcrender.geometry.allpairs_native`), the
splatting film's accumulation (`mcrender.splat_native`), the independent sampler's numbers
(`mcrender.samplers.splitmix`), `take`'s row gather (`mcrender.gather_native`), the heavy-tail
statistics of each chunk's samples (`mcrender.tail_native`) and the analytic spheres' ray queries
(`mcrender.geometry.sphere_native`).

A loop is compiled with `-fopenmp` where the compiler has OpenMP: its `libgomp.so.1` resolves
to the copy torch has loaded (same soname), so its parallel regions run on torch's own OpenMP
threads, which spin-wait after torch's kernels (threads of a second pool would compete with
those spinners for the cores). A compiler without OpenMP builds the loop without it (the Embree
loop's `mc_openmp()` says which: it then shares its work over mcrender's pool; the film's loop
runs on one thread). The libraries are cached next to the fused stages' packages
(`mcrender.aot.cache_dir() / native`), named by a hash of source, compiler, flags and machine.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shlex
import subprocess
import tempfile
from pathlib import Path
from typing import Optional

# what a loop's build or load can raise where it is unavailable (no compiler, a hung one, no
# library, a missing symbol): the caller falls back to its torch path and reports `failure`
UNAVAILABLE = (OSError, subprocess.SubprocessError, AttributeError, ImportError)


def switched_off(var: str) -> bool:
    """Whether the environment variable `var` turns a native loop off (0 / off / false / no)."""
    return os.environ.get(var, "1").strip().lower() in ("0", "off", "false", "no")


def failure(exc: BaseException) -> str:
    """The one-line reason a loop is not used, from what its build or load raised."""
    first = str(exc).splitlines()[0] if str(exc) else ""
    return f"not built ({type(exc).__name__}: {first})"


def build(src: str, name: str) -> str:
    """Path of the shared library of C source `src` (built on first use; `name` prefixes its
    file). Raises OSError naming the compiler's first complaint where it does not build."""
    from .aot import cache_dir
    cc = shlex.split(os.environ.get("CC", "cc")) or ["cc"]
    flags = ["-O2", "-shared", "-fPIC", "-fopenmp"]
    # (the architecture in the name: a home directory shared by machines of several kinds)
    tag = hashlib.blake2b((src + " ".join(cc + flags) + platform.machine()).encode(), digest_size=8).hexdigest()
    d = cache_dir() / "native"
    d.mkdir(parents=True, exist_ok=True)
    out = d / f"{name}_{tag}.so"
    if not out.exists():
        with tempfile.TemporaryDirectory(dir=d) as tmp:
            c, so = Path(tmp) / f"{name}.c", Path(tmp) / f"{name}.so"
            c.write_text(src)
            r = subprocess.run([*cc, *flags, str(c), "-o", str(so)], capture_output=True, text=True, timeout=120)
            if r.returncode != 0:  # (a compiler without OpenMP: the loop runs on one thread)
                r = subprocess.run([*cc, *flags[:-1], str(c), "-o", str(so)], capture_output=True, text=True,
                                   timeout=120)
            if r.returncode != 0:
                first = (r.stderr or r.stdout or "").strip().splitlines()
                raise OSError(f"{' '.join(cc)} failed: {first[0] if first else f'exit status {r.returncode}'}")
            os.replace(so, out)  # (atomic: a concurrent process sees the whole file or none)
    return str(out)


def load_loop(state: dict, src: str, name: str, switch: str, declare) -> "Optional[ctypes.CDLL]":
    """The library of loop `src` (built by `build` under `name`, its functions typed by
    declare(lib)), or None where the environment variable `switch` turns it off or it does not
    build or load; cached in `state` with the reason it is not used (`state["reason"]`, None when
    it is). A test empties `state` to load again."""
    if "lib" in state:
        return state["lib"]
    lib, why = None, None
    if switched_off(switch):
        why = f"off ({switch}=0)"
    else:
        try:
            lib = ctypes.CDLL(build(src, name))
            declare(lib)
        except UNAVAILABLE as exc:
            lib, why = None, failure(exc)
    state["lib"], state["reason"] = lib, why
    return lib

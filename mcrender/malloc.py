"""Freed memory kept for reuse: glibc's malloc thresholds, set once per process for renders.

Why: every stage call allocates its outputs anew, tens of arrays of 1-6 MB per bounce (a chunk
of 2^18 rows, as measured below; 4-24 MB at the 2^20 of render.DEFAULT_CHUNK, below the 32 MB
threshold: a Veach render at 2^20 faulted ~10^4 pages, 12 ms of system time, re-measured).
glibc serves a block of 128 KB or more with mmap at first and raises that threshold as such
blocks are freed, but it gives the top of its heap back to the kernel whenever more than
twice the threshold is free there. So each bounce's arrays are mapped
anew, and every page of them faults in on its first write: `perf` put ~8% of a Cornell render
in the kernel's page-fault paths. With blocks up to 32 MB taken from the heap (glibc's largest
mmap threshold on 64-bit) and the heap trimmed only above 1 GB free, a stage's arrays reuse
the pages the last bounce freed. Measured on a 2-core AVX-512 EPYC, 16 spp, split-clang,
alternated processes: the Cornell box 0.58-0.69 s against 0.72-0.82 s per render (packages
0.21-0.23 against 0.29-0.31 s), the Veach scene 0.62-0.72 against 0.72-0.83 s. The cost: up to
1 GB of freed memory the process keeps (peak use is unchanged).

    MCRENDER_MALLOC=0    leave malloc as it is

Nothing is changed where the environment sets glibc's own tunables (MALLOC_MMAP_THRESHOLD_,
MALLOC_TRIM_THRESHOLD_, MALLOC_TOP_PAD_, MALLOC_MMAP_MAX_, GLIBC_TUNABLES): the user's choice
stands. `report()` says what was done, and `mcrender info` prints it.
"""
from __future__ import annotations

import ctypes
import os

from .native import switched_off

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # (glibc's malloc.h)
MMAP_THRESHOLD = 32 << 20  # blocks below this come from the heap (glibc's largest on 64-bit)
TRIM_THRESHOLD = 1 << 30   # the heap's free top is given back above this
GLIBC_VARIABLES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_", "MALLOC_MMAP_MAX_",
                   "GLIBC_TUNABLES")

_state: dict = {}


def _glibc() -> bool:
    try:
        return os.confstr("CS_GNU_LIBC_VERSION").split()[0] == "glibc"
    except (ValueError, OSError, AttributeError, IndexError):
        return False


def _decision() -> tuple:
    """(whether to set the thresholds, why not or None)."""
    if switched_off("MCRENDER_MALLOC"):
        return False, "malloc as it is (MCRENDER_MALLOC=0)"
    named = [v for v in GLIBC_VARIABLES if v in os.environ]
    if named:
        return False, f"glibc malloc as the environment sets it ({', '.join(named)})"
    if not _glibc():
        return False, "malloc as it is (not glibc)"
    return True, None


DONE = f"glibc malloc: blocks up to {MMAP_THRESHOLD >> 20} MB from the heap, trimmed above {TRIM_THRESHOLD >> 20} MB free"


def keep_freed_memory() -> str:
    """Set the thresholds (once per process; later calls return the first call's outcome):
    returns `report()`."""
    if "report" in _state:
        return _state["report"]
    apply, why = _decision()
    if apply:
        try:
            mallopt = ctypes.CDLL(None).mallopt
            mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
            ok = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1 and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
            why = DONE if ok else "glibc malloc as it is (mallopt refused the thresholds)"
        except (OSError, AttributeError) as exc:
            why = f"malloc as it is (no mallopt: {type(exc).__name__}: {exc})"
    _state["report"] = why
    return why


def report() -> str:
    """What `keep_freed_memory` did in this process, or will do at the first render."""
    if "report" in _state:
        return _state["report"]
    apply, why = _decision()
    return f"at the first render, {DONE}" if apply else why

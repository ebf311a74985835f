"""mcrender.malloc: freed memory kept for reuse (glibc's malloc thresholds, once per process)."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from mcrender import malloc

# (a stage's outputs: 30 blocks of 3 MB, written, then freed together, five times after two
# warm-up rounds; libc's own malloc, so that no small allocation of torch's lands between them)
_BOUNCES = r"""
import ctypes, resource
libc = ctypes.CDLL(None)
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes, libc.memset.argtypes = [ctypes.c_void_p], [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t]
def bounce():
    ps = [libc.malloc(3 << 20) for _ in range(30)]
    for p in ps:
        libc.memset(p, 1, 3 << 20)
    for p in ps:
        libc.free(p)
def faults():
    bounce(); bounce()
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(5):
        bounce()
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
"""


def _clean_env(monkeypatch):
    monkeypatch.delenv("MCRENDER_MALLOC", raising=False)
    for v in malloc.GLIBC_VARIABLES:
        monkeypatch.delenv(v, raising=False)
    monkeypatch.setattr(malloc, "_state", {})


@pytest.mark.skipif(not malloc._glibc(), reason="glibc's malloc only")
def test_freed_blocks_are_reused_without_page_faults(monkeypatch):
    """With the thresholds set (here, in this process) five bounces' blocks reuse the pages the
    last bounce freed: no minor page fault (0 measured). glibc's own settings, in a fresh process,
    give the heap's top back each time and fault every page in again (115040 measured): what the
    setting exists to avoid."""
    _clean_env(monkeypatch)
    assert malloc.report() == f"at the first render, {malloc.DONE}"
    assert malloc.keep_freed_memory() == malloc.DONE == malloc.report()
    ns: dict = {}
    exec(_BOUNCES, ns)
    assert ns["faults"]() < 1000
    env = {k: v for k, v in os.environ.items() if k not in malloc.GLIBC_VARIABLES}
    out = subprocess.run([sys.executable, "-c", _BOUNCES + "\nprint(faults())"], capture_output=True, text=True,
                         env=env, check=True)
    assert int(out.stdout.strip().splitlines()[-1]) > 50000


def test_the_switch_and_the_environment_leave_malloc_alone(monkeypatch):
    """MCRENDER_MALLOC=0 leaves malloc as it is; so does any glibc tunable in the environment (the
    user's choice stands), and the report names it; the first call's outcome holds for the process."""
    _clean_env(monkeypatch)
    monkeypatch.setenv("MCRENDER_MALLOC", "0")
    assert malloc.report() == "malloc as it is (MCRENDER_MALLOC=0)"
    assert malloc.keep_freed_memory() == "malloc as it is (MCRENDER_MALLOC=0)"
    monkeypatch.delenv("MCRENDER_MALLOC")
    assert malloc.keep_freed_memory() == "malloc as it is (MCRENDER_MALLOC=0)"  # (once per process)
    monkeypatch.setattr(malloc, "_state", {})
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    monkeypatch.setattr(malloc, "_glibc", lambda: True)
    assert malloc.keep_freed_memory() == "glibc malloc as the environment sets it (MALLOC_TRIM_THRESHOLD_)"

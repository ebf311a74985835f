"""CPU threads on a shared machine: use every core when alone, step aside when others compute.

torch's OpenMP threads spin while they wait for each other; two renders with two threads each
on two cores spend most of their time waiting for a descheduled partner (measured: each takes
19x its time alone). A single thread per process has no partner to wait for. So while a render
runs, `adapt()` (called at every batch of ray queries, at most every CHECK_S seconds) counts the
runnable threads of *other* processes (/proc/loadavg minus this process's own running threads)
and sets torch's thread count to the cores they leave free, at least 1 (a step down only where
they are still there RECHECK_S later); when they stop, it goes back up. `MCRENDER_THREADS=N`
fixes the count (no adapting); `MCRENDER_THREADS=auto` is the default. Linux only (elsewhere
the count is left as torch set it).

    >>> from mcrender import threads
    >>> threads.adapt()          # cheap: a clock read, and a /proc read every CHECK_S seconds
    >>> threads.report()         # {'policy': 'auto', 'max': 2, 'min': 1, 'changes': 3}
"""
from __future__ import annotations

import os
import time

import torch

CHECK_S = 0.05
# A step down is taken only if the other threads are still there this much later: read once, a
# quiet 2-core machine showed one at ~3% of a render's checks (nearly every render's first), gone
# a millisecond later (no other process's thread was runnable then), and each cost the render
# ~50 ms on one thread (the next check); a real competitor is still there. (In the machine's slow
# phases 1-2 checks a render still saw one both times, while a scan of every thread right after
# found this process's own only: a kernel thread's work, most likely; those steps remain.)
RECHECK_S = 0.002
_state = {"last": 0.0, "max": None, "min": None, "changes": 0, "cores": None, "enabled": None}


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _policy():
    v = os.environ.get("MCRENDER_THREADS", "auto").strip().lower()
    if v in ("", "auto"):
        return "auto"
    try:
        n = int(v)
    except ValueError:
        from .errors import ConfigError
        raise ConfigError(f"MCRENDER_THREADS must be 'auto' or a whole number >= 1, got {v!r}") from None
    if n < 1:
        from .errors import ConfigError
        raise ConfigError(f"MCRENDER_THREADS must be 'auto' or a whole number >= 1, got {v!r}")
    return n


def others_running() -> int:
    """Runnable threads of other processes right now (0 when it cannot be read)."""
    try:
        with open("/proc/loadavg") as f:
            running = int(f.read().split()[3].split("/")[0])
        mine = 0
        for t in os.listdir("/proc/self/task"):
            try:
                with open(f"/proc/self/task/{t}/stat") as f:
                    if f.read().rsplit(")", 1)[1].split()[0] == "R":
                        mine += 1
            except OSError:
                continue
        return max(0, running - max(mine, 1))
    except (OSError, ValueError, IndexError):
        return 0


def _set_threads(n: int) -> None:
    """torch's CPU thread count (the fused stages' kernels, clang's too, run on torch's threads)."""
    torch.set_num_threads(n)


def adapt(force: bool = False) -> int:
    """Set torch's CPU thread count for the load right now; returns it."""
    st = _state
    if st["enabled"] is None:
        pol = _policy()
        st["cores"] = pol if pol != "auto" else _cores()
        st["enabled"] = pol == "auto" and os.path.exists("/proc/loadavg")
        if pol != "auto":
            _set_threads(pol)
    n = torch.get_num_threads()
    if st["enabled"] and not st.get("held"):
        now = time.monotonic()
        if force or now - st["last"] >= CHECK_S:
            st["last"] = now
            want = max(1, st["cores"] - others_running())
            if want < n:  # (confirmed a moment later: see RECHECK_S)
                time.sleep(RECHECK_S)
                want = max(want, st["cores"] - others_running())
            if want != n:
                _set_threads(want)
                st["changes"] += 1
                n = want
    st["max"] = n if st["max"] is None else max(st["max"], n)
    st["min"] = n if st["min"] is None else min(st["min"], n)
    warm_kernels(n)
    return n


def warm_kernels(k: int = 0) -> None:
    """Run torch's CPU sqrt of a strided view once on k threads (default: the current count),
    so that no render's values come from its first call on a thread.

    Why: with torch 2.13.0+cpu (AVX512), the first `sqrt` of a non-contiguous tensor that a
    second OpenMP thread runs returns ~12-bit results (relative error up to 3e-4) for the
    first 2048 elements of that thread's share, in about a third of processes; later calls are
    exact, contiguous inputs and exp/log are not affected (measured: 2-3 of 10 fresh processes,
    rows [0, 2048) or [N/2, N/2 + 2048) of a 122182-row view). In a render that was the light
    points of 2048 samples at depth 0 (`sample_uniform_triangle`): 52-99 of 131072 camera
    samples off by up to ~1e-4 relative, different between processes. Called by `adapt` (every
    render and ray query); a no-op once warm for the count. Values made from arange, not random
    numbers: no generator is advanced. (float64 is warmed as well; its first call was not seen
    to misbehave, nor measured.)"""
    k = k or torch.get_num_threads()
    if k <= _state.get("warm", 0):
        return
    m = 40_000 * max(k, 2)  # (above torch's grain of 32768 per thread: every thread takes a share)
    with torch.no_grad():
        torch.arange(2 * m, dtype=torch.float32).view(m, 2)[:, 0].sqrt()
        torch.arange(2 * m, dtype=torch.float64).view(m, 2)[:, 0].sqrt()
    _state["warm"] = k


def start_render() -> None:
    """Begin a render's record (max/min threads used, changes during the render), with the
    thread count set for the load at its start."""
    n = adapt(force=True)
    _state.update(max=n, min=n, changes=0)


def hold(on: bool) -> None:
    """Use every core (the MCRENDER_THREADS count when fixed) without adapting (on), or adapt
    again (off). A render whose stages run compiled holds it: torch.compile guards on the thread
    count, and a change would recompile every stage (mcrender.fused)."""
    if on and not _state.get("held"):
        adapt()  # (reads the policy once)
        _state["before_hold"] = torch.get_num_threads()
        if _state["enabled"]:  # (a fixed MCRENDER_THREADS, or no /proc: the count is left as it is)
            _set_threads(_state["cores"])
        n = torch.get_num_threads()
        _state.update(max=n, min=n)
    elif not on and _state.get("held"):
        _set_threads(_state.pop("before_hold"))
    _state["held"] = bool(on)


def quiet() -> bool:
    """No other process is computing right now (so a held thread count costs no one)."""
    return others_running() == 0


def report() -> dict:
    """{policy, cores, max, min, changes} since `start_render`."""
    st = _state
    return {"policy": "auto" if st["enabled"] else os.environ.get("MCRENDER_THREADS", "fixed"),
            "cores": st["cores"], "max": st["max"], "min": st["min"], "changes": st["changes"]}


_pools: dict = {}


def pool(k: int):
    """A process-wide pool of k Python threads, for an extension that runs one thread at a
    time with the GIL released (embreex's queries)."""
    from concurrent.futures import ThreadPoolExecutor
    if k not in _pools:
        _pools[k] = ThreadPoolExecutor(k, thread_name_prefix="mcrender")
    return _pools[k]

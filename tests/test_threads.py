"""Thread count on a shared machine (mcrender.threads)."""
import pytest
import torch

from mcrender import threads


@pytest.fixture
def fresh(monkeypatch):
    n = torch.get_num_threads()
    monkeypatch.setattr(threads, "_state", {"last": 0.0, "max": None, "min": None, "changes": 0, "cores": None,
                                            "enabled": None})
    yield
    torch.set_num_threads(n)


def test_steps_aside_while_others_compute(fresh, monkeypatch):
    monkeypatch.delenv("MCRENDER_THREADS", raising=False)
    monkeypatch.setattr(threads, "_cores", lambda: 4)
    load = {"n": 0}
    monkeypatch.setattr(threads, "others_running", lambda: load["n"])
    threads.start_render()
    assert torch.get_num_threads() == 4
    load["n"] = 3
    assert threads.adapt(force=True) == 1
    load["n"] = 1
    assert threads.adapt(force=True) == 3
    load["n"] = 0
    assert threads.adapt(force=True) == 4
    assert threads.report() == {"policy": "auto", "cores": 4, "max": 4, "min": 1, "changes": 3}


def test_a_passing_thread_is_no_competitor(fresh, monkeypatch):
    """A step down needs the other threads still there a moment later (RECHECK_S): a runnable
    thread seen once (a kernel thread's moment, a thread of ours leaving the run queue between
    the reads) leaves the count as it is; one seen twice takes the cores it needs."""
    monkeypatch.delenv("MCRENDER_THREADS", raising=False)
    monkeypatch.setattr(threads, "_cores", lambda: 2)
    seen = iter([0, 1, 0, 1, 1])
    monkeypatch.setattr(threads, "others_running", lambda: next(seen))
    torch.set_num_threads(2)   # (start_render then makes no step down: the sequence is the adapts')
    threads.start_render()
    assert torch.get_num_threads() == 2
    assert threads.adapt(force=True) == 2      # (1, then 0: passing)
    assert threads.adapt(force=True) == 1      # (1, then 1: a competitor)
    assert threads.report()["changes"] == 1


def test_fixed_count_and_bad_value(fresh, monkeypatch):
    monkeypatch.setenv("MCRENDER_THREADS", "1")
    monkeypatch.setattr(threads, "others_running", lambda: 0)
    assert threads.adapt(force=True) == 1 and threads.report()["policy"] == "1"
    monkeypatch.setattr(threads, "_state", {"last": 0.0, "max": None, "min": None, "changes": 0, "cores": None,
                                            "enabled": None})
    monkeypatch.setenv("MCRENDER_THREADS", "many")
    from mcrender.errors import ConfigError
    with pytest.raises(ConfigError, match="MCRENDER_THREADS"):
        threads.adapt()



FIRST_SQRT = """
import numpy as np, torch
from mcrender import threads
state = torch.random.get_rng_state()
threads.warm_kernels()
assert torch.equal(torch.random.get_rng_state(), state), "the warm-up advanced the generator"
x = torch.rand(122182, 2)[:, 0]      # (a strided view, as the light points' first coordinate)
s = x.sqrt()
e = np.sqrt(x.numpy().astype(np.float64))
print(torch.get_num_threads(), float((np.abs(s.numpy() - e) / np.maximum(e, 1e-30)).max()))
"""


def test_adapt_warms_torchs_kernels_once_per_thread_count(fresh, monkeypatch):
    calls = []
    monkeypatch.setattr(threads, "warm_kernels", lambda k=0: calls.append(k))
    monkeypatch.setenv("MCRENDER_THREADS", "2")
    threads.adapt(force=True)
    assert calls == [2]


def test_no_render_takes_torchs_first_strided_sqrt_on_a_thread():
    """torch 2.13.0+cpu's first sqrt of a strided view that a second OpenMP thread runs can
    return ~12-bit values (relative error ~3e-4) for 2048 elements of its share: in 2-3 of 10
    fresh processes here, and renders then differed between processes. warm_kernels (run by
    adapt(), which every render and ray query calls) takes that first call; after it the first
    strided sqrt is exact in each of 8 fresh processes, and the random stream is untouched.
    (With the warm-up removed this test failed in 3 of 4 runs: the bug is a race, so a single
    run can miss it.)"""
    import os
    import subprocess
    import sys
    if (os.cpu_count() or 1) < 2:  # (not this worker's count: adapt() may have stepped aside)
        pytest.skip("needs two cores")
    # (as a render runs: without the suite's OMP_WAIT_POLICY=PASSIVE, under which the race
    # does not show)
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    for _ in range(8):  # (one at a time: processes started together shift the threads' timing)
        p = subprocess.run([sys.executable, "-c", FIRST_SQRT], capture_output=True, text=True, timeout=300, env=env)
        assert p.returncode == 0, p.stderr[-2000:]
        k, worst = p.stdout.split()
        if int(k) < 2:
            pytest.skip("a fresh process runs torch on one thread here")
        assert float(worst) < 1e-6, p.stdout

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

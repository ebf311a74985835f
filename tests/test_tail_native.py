"""The heavy-tail statistics' native pass (mcrender.tail_native) against TailStats' torch ops."""
import math

import pytest
import torch

from mcrender import tail_native
from mcrender.film import TailStats


@pytest.fixture
def native():
    if tail_native.load() is None:
        pytest.skip(f"native tail loop: {tail_native.reason()}")


def _stream(dtype, n=300_000, seed=2):
    """A heavy-tailed stream of radiance rows (Pareto α = 1.5 times a colour), (n, 3)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, generator=g, dtype=torch.float64).pow(-1 / 1.5)
    c = torch.rand(n, 3, generator=g, dtype=torch.float64)
    return (x[:, None] * c).to(dtype)


def _summaries(L, pieces, monkeypatch):
    """(native TailStats, torch TailStats) of L added in the given pieces."""
    a, b = TailStats(L.shape[0]), TailStats(L.shape[0])
    for p in torch.tensor_split(L, pieces):
        a.add(p)
    with monkeypatch.context() as m:
        m.setattr(tail_native, "usable", lambda L: False)
        for p in torch.tensor_split(L, pieces):
            b.add(p)
    return a, b


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_native_pass_gives_torchs_figures(native, dtype, monkeypatch):
    """Pieces of uneven length, across the loop's blocks, the halves' cut inside one piece and
    the first pieces smaller than the top's k: the same top (bit for bit: the same means, the
    same candidates), the same counts per half, and the sums to float64 rounding (a 1% error in
    the mean over RGB, or one sample in the wrong half, fails it)."""
    L = _stream(dtype)
    a, b = _summaries(L, [100, 2 * tail_native.TAIL_BLOCK + 7, 140_000, 140_001, 150_010], monkeypatch)
    assert torch.equal(a.top, b.top) and a.top.numel() == a.k
    assert a.max_sample == b.max_sample and a.seen == b.seen == L.shape[0]
    for h in range(2):
        assert a.halves[h][0] == b.halves[h][0] == L.shape[0] // 2
        assert all(abs(u - v) <= 1e-12 * abs(v) for u, v in zip(a.halves[h][1:], b.halves[h][1:]))
    assert abs(a.energy - b.energy) <= 1e-12 * b.energy
    sa, sb = a.summary(), b.summary()
    assert abs(sa["top_fraction"] - sb["top_fraction"]) <= 1e-12 * sb["top_fraction"]
    assert sa["settled"] == sb["settled"]


def test_native_pass_is_the_same_on_any_thread_count(native):
    """The blocks' sums are added in block order: 1, 2 and 3 threads give the same bits."""
    L = _stream(torch.float32, n=5 * tail_native.TAIL_BLOCK + 123)
    threads = torch.get_num_threads()
    got = []
    try:
        for t in (1, 2, 3):
            torch.set_num_threads(t)
            got.append(tail_native.tail_pass(L, 100_000, 3.0))
    finally:
        torch.set_num_threads(threads)
    (mx, s0, s1, above), *others = got
    for m, a, b, c in others:
        assert m == mx and a == s0 and b == s1 and torch.equal(c, above)
    x = L.double().sum(-1) / 3  # (the same association: ((L0 + L1) + L2) / 3)
    assert torch.equal(above, x[x > 3.0]) and mx == float(x.max())
    assert abs(s0[0] - float(x[:100_000].sum())) <= 1e-12 * s0[0]
    assert abs(s1[1] - float((x[100_000:] ** 2).sum())) <= 1e-12 * s1[1]


def test_native_pass_edges(native):
    """Without a threshold every sample is a candidate; a cut at 0 or past the end puts all in one half;
    an empty chunk changes nothing."""
    L = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [9.0, 0.0, 0.0]])
    mx, first, second, above = tail_native.tail_pass(L, 0, None)
    assert mx == 3.0 and first == [0.0, 0.0] and second == [5.0, 13.0] and above.tolist() == [2.0, 0.0, 3.0]
    mx, first, second, above = tail_native.tail_pass(L, 3, 2.5)
    assert first == [5.0, 13.0] and second == [0.0, 0.0] and above.tolist() == [3.0]
    t = TailStats(10)
    t.add(torch.zeros(0, 3))
    assert t.seen == 0 and t.top.numel() == 0


def test_native_pass_takes_non_finite_means_as_torch_does(native, monkeypatch):
    """Before the top is full every sample is a candidate, NaN and -inf too (torch.topk ranks
    NaN highest): the native and torch paths keep the same top and figures."""
    L = _stream(torch.float32, n=5000)
    L[10, 1], L[20] = float("nan"), float("-inf")
    a, b = _summaries(L, [3000], monkeypatch)
    assert torch.equal(a.top.isnan(), b.top.isnan()) and a.top.isnan().any()
    assert torch.equal(a.top.nan_to_num(), b.top.nan_to_num())
    assert math.isnan(a.energy) and math.isnan(b.energy) and a.max_sample == b.max_sample
    assert a.summary()["top_fraction"] == b.summary()["top_fraction"]
    above = tail_native.tail_pass(L[:30], 0, None)[3]
    assert above.shape == (30,) and above[10].isnan() and above[20] == -math.inf


def test_native_pass_steps_aside_when_off(monkeypatch):
    """MCRENDER_TAIL_NATIVE=0: `reason()` says so and TailStats takes torch's ops."""
    monkeypatch.setenv("MCRENDER_TAIL_NATIVE", "0")
    monkeypatch.setattr(tail_native, "_state", {})
    assert tail_native.reason() == "off (MCRENDER_TAIL_NATIVE=0)" and not tail_native.usable(torch.ones(2, 3))
    t = TailStats(4)
    t.add(torch.ones(4, 3))
    assert t.max_sample == 1.0 and t.halves[0][:2] == [2, 2.0] and t.top.tolist() == [1.0]


@pytest.mark.parametrize("path", ["native", "torch"])
def test_both_paths_give_the_halves_sums_written_out(path, monkeypatch):
    """Each path's counts, Σx and Σx² per half, energy and maximum against the same figures
    summed directly from the means x = ((L0 + L1) + L2) / 3 in float64 (both paths share the
    halves' bookkeeping: a 1% error in any of them fails it)."""
    if path == "native" and tail_native.load() is None:
        pytest.skip(f"native tail loop: {tail_native.reason()}")
    if path == "torch":
        monkeypatch.setattr(tail_native, "usable", lambda L: False)
    L = _stream(torch.float32, n=40_001)
    t = TailStats(L.shape[0])
    for p in torch.tensor_split(L, [7_000, 20_000, 33_333]):
        t.add(p)
    Ld = L.double()
    x = ((Ld[:, 0] + Ld[:, 1]) + Ld[:, 2]) / 3
    cut = L.shape[0] // 2
    for h, part in enumerate((x[:cut], x[cut:])):
        n, s, s2 = t.halves[h]
        assert n == part.numel()
        assert abs(s - float(part.sum())) <= 1e-10 * float(part.sum())
        assert abs(s2 - float((part * part).sum())) <= 1e-10 * float((part * part).sum())
    assert abs(t.energy - float(x.sum())) <= 1e-10 * float(x.sum())
    assert t.max_sample == float(x.max()) and t.seen == L.shape[0]
    assert torch.equal(t.top, torch.topk(x, t.k).values)

"""The independent sampler's generator (mcrender.samplers.splitmix): SplitMix64 at each index.

1. the native loop, torch's int64 ops and a Python-integer reference give the same bits;
2. the same bits on 1 and 2 threads, and a batch equals its pieces drawn in turn;
3. uniform: χ² over 1D bins and over pairs of consecutive numbers;
4. the sampler: chunks own disjoint ranges, and the range's end is guarded.
"""
from __future__ import annotations

import pytest
import torch
from scipy import stats

from mcrender.samplers import splitmix
from mcrender.samplers.base import CHUNK_NUMBERS, Sampler

M = (1 << 64) - 1


def _reference(base: int, i: int) -> int:
    """SplitMix64's output for state base + i γ (Steele, Lea and Flood 2014), in Python ints."""
    z = (base + i * 0x9E3779B97F4A7C15) & M
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M
    return z ^ (z >> 31)


CASES = [(0, 0), (12345, 7), (M, M - 3), ((1 << 63) + 5, (1 << 41) + 9), (0x0123456789ABCDEF, 1 << 40)]


@pytest.mark.parametrize("base,start", CASES)
def test_native_torch_and_reference_agree(base, start):
    n = 257
    ref32 = torch.tensor([(_reference(base, start + i) >> 40) * 2.0 ** -24 for i in range(n)], dtype=torch.float32)
    ref64 = torch.tensor([(_reference(base, start + i) >> 11) * 2.0 ** -53 for i in range(n)], dtype=torch.float64)
    assert torch.equal(splitmix.uniform_torch(base, start, n), ref32)
    assert torch.equal(splitmix.uniform_torch(base, start, n, torch.float64), ref64)
    if splitmix.load() is None:
        pytest.skip(f"native loop: {splitmix.reason()}")
    assert torch.equal(splitmix.uniform(base, start, n, 1)[:, 0], ref32)
    assert torch.equal(splitmix.uniform(base, start, n, 1, torch.float64)[:, 0], ref64)


def test_same_bits_on_any_thread_count_and_in_pieces():
    n = 3 * splitmix.PARALLEL_MIN + 11   # (above the threshold: the loop splits over threads)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = splitmix.uniform(99, 5, n, 2)
        torch.set_num_threads(2)
        two = splitmix.uniform(99, 5, n, 2)
    finally:
        torch.set_num_threads(before)
    assert torch.equal(one, two)
    pieces = torch.cat([splitmix.uniform(99, 5, 1000, 2), splitmix.uniform(99, 5 + 2000, n - 1000, 2)])
    assert torch.equal(pieces, one)
    assert one.min() >= 0 and one.max() <= 1 - 2 ** -24


def test_uniform_in_1d_and_in_consecutive_pairs():
    """χ² at Šidák-corrected α = 0.01 over the two tests: 1D (1000 bins, 10^6 numbers) and
    consecutive pairs (32 x 32 bins, 5 x 10^5 pairs)."""
    alpha = 1 - (1 - 0.01) ** (1 / 2)
    u = splitmix.uniform(0xC0FFEE, 0, 1_000_000, 1)[:, 0].double()
    h = torch.histc(u, bins=1000, min=0, max=1)
    assert stats.chisquare(h.numpy()).pvalue > alpha
    p = splitmix.uniform(0xC0FFEE, 1_000_000, 500_000, 2).double()
    idx = (p * 32).long().clamp_max(31)
    h2 = torch.bincount(idx[:, 0] * 32 + idx[:, 1], minlength=1024).double()
    assert stats.chisquare(h2.numpy()).pvalue > alpha


def test_wrong_arithmetic_is_caught(monkeypatch):
    """(the mutation for test 1: a multiplier off by one bit)"""
    monkeypatch.setattr(splitmix, "M1", splitmix.M1 ^ 2)
    with pytest.raises(AssertionError):
        test_native_torch_and_reference_agree(12345, 7)


def test_chunks_own_disjoint_ranges_and_the_end_is_guarded():
    a, b = Sampler(seed=4, stream=0), Sampler(seed=4, stream=1)
    ua, ub = a.next_2d(100), b.next_2d(100)
    assert torch.equal(ua, splitmix.uniform(a.stream_base, 0, 100, 2))
    assert torch.equal(ub, splitmix.uniform(a.stream_base, 1 << 40, 100, 2))   # (the same seed's stream)
    assert torch.equal(a.next_1d(3), splitmix.uniform(a.stream_base, 200, 3, 1)[:, 0])   # (in turn)
    assert not torch.equal(Sampler(seed=5, stream=0).next_2d(100), ua)
    a.drawn = CHUNK_NUMBERS - 4
    with pytest.raises(RuntimeError, match="2\\^40"):
        a.next_2d(3)


def test_info_says_which_loops_run_native(monkeypatch):
    from pathlib import Path

    from mcrender import gather_native, tail_native
    from mcrender.scene import load_mitsuba
    scene = load_mitsuba(Path(__file__).parents[1] / "data" / "cornell_box.xml")
    monkeypatch.setattr(splitmix, "_state", {})
    monkeypatch.setattr(gather_native, "_state", {})
    monkeypatch.setattr(tail_native, "_state", {})
    monkeypatch.setenv("MCRENDER_RNG_NATIVE", "0")
    monkeypatch.setenv("MCRENDER_GATHER_NATIVE", "0")
    monkeypatch.setenv("MCRENDER_TAIL_NATIVE", "0")
    loops = scene.summary()["native_loops"]
    assert loops == {"random_numbers": "SplitMix64 in torch int64 ops (off (MCRENDER_RNG_NATIVE=0))",
                     "compaction": "torch index_select (off (MCRENDER_GATHER_NATIVE=0))",
                     "tail_statistics": "torch ops (off (MCRENDER_TAIL_NATIVE=0))"}, loops
    assert splitmix.load() is None   # (the switch is obeyed, not only reported)
    x = torch.randn(100000, 3)
    idx = torch.arange(99999, -1, -1)
    assert not gather_native.usable(x, idx) and torch.equal(gather_native_take(x, idx), x.flip(0))


def gather_native_take(x, idx):
    from mcrender.vecmath import take
    return take(x, idx)

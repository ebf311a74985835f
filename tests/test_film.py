"""mcrender.film: the per-pixel film's sums."""
from __future__ import annotations

import pytest
import torch

from mcrender.film import MAX_RUNS, RUN_PIXELS, Accumulator, ChunkResult, pixel_runs
from mcrender.integrators import LiStats


def test_runs_cover_the_samples_in_order():
    """(i, pixel, length) runs: consecutive samples, wrapping at P, covering all n once."""
    assert pixel_runs(0, 10, 4) == [(0, 0, 4), (4, 0, 4), (8, 0, 2)]
    assert pixel_runs(6, 5, 4) == [(0, 2, 2), (2, 0, 3)]
    assert pixel_runs(3, 1, 4) == [(0, 3, 1)] and pixel_runs(0, 0, 4) == []


@pytest.mark.parametrize("moments", [True, False])
def test_a_chunk_in_render_order_adds_the_same_bits_as_index_add(moments):
    """A chunk whose pixels are (first + i) mod P (the render loop's) is added by dense slices:
    sums, squares and counts bit for bit those of index_add_ (the same additions in the same
    order), for chunks shorter than the image, several passes, and starts off a pass; a chunk
    with an autograd graph keeps index_add (differentiable)."""
    P = 1000
    g = torch.Generator().manual_seed(1)
    a, b = Accumulator(P, moments=moments), Accumulator(P, moments=moments)
    for s0, n in ((0, 2500), (2500, 7), (2507, 1000), (3507, 493), (4000, 3333)):
        L = torch.randn(n, 3, generator=g, dtype=torch.float64) * 10 ** torch.randint(-3, 4, (n, 1), generator=g)
        pix = torch.arange(s0, s0 + n) % P
        a.add(ChunkResult(pix, L, 0, LiStats(), first=s0))
        b.add(ChunkResult(pix, L, 0, LiStats()))
    assert torch.equal(a.sum, b.sum) and torch.equal(a.count, b.count) and a.samples == b.samples
    assert not moments or torch.equal(a.sum2, b.sum2)
    assert a.count.sum() == 2500 + 7 + 1000 + 493 + 3333
    x = torch.randn(50, 3, dtype=torch.float64, requires_grad=True)
    c = Accumulator(P)
    c.add(ChunkResult(torch.arange(50), x, 0, LiStats(), first=0))
    assert "IndexAdd" in type(c.sum.grad_fn).__name__  # (the differentiable path, not slice adds)
    c.sum.sum().backward()
    assert torch.equal(x.grad, torch.ones_like(x))


@pytest.mark.parametrize("moments", [True, False])
def test_a_film_of_run_pixels_is_sliced_however_many_runs(monkeypatch, moments):
    """A chunk of more than MAX_RUNS passes over a film of RUN_PIXELS pixels or more is added
    by slices (no index_add), the same bits as index_add_; a smaller film takes index_add_."""
    calls = []
    for name in ("index_add", "index_add_"):
        orig = getattr(torch.Tensor, name)
        monkeypatch.setattr(torch.Tensor, name, lambda self, *a, _o=orig, **k: (calls.append(1), _o(self, *a, **k))[1])
    g = torch.Generator().manual_seed(2)
    for P, sliced in ((RUN_PIXELS, True), (RUN_PIXELS - 1, False)):
        a, b = Accumulator(P, moments=moments), Accumulator(P, moments=moments)
        n = (MAX_RUNS + 2) * P + 5
        L = torch.randn(n, 3, generator=g, dtype=torch.float64)
        calls.clear()
        a.add(ChunkResult(torch.arange(3, 3 + n) % P, L, 0, LiStats(), first=3))
        assert (len(calls) == 0) == sliced, (P, len(calls))
        b.add(ChunkResult(torch.arange(3, 3 + n) % P, L, 0, LiStats()))  # (no first: index_add_)
        assert torch.equal(a.sum, b.sum) and torch.equal(a.count, b.count)
        assert not moments or torch.equal(a.sum2, b.sum2)


def test_chunk_pixels_and_film_positions_are_the_divisions_they_replace():
    """render.chunk_pixels (pixel s mod P and sample number s div P of each sample, from the
    chunk's runs) and render._pixel_xy ((x, y) of each sample's pixel, slices of one table)
    equal the integer divisions, for chunks inside one pass, across passes, off a pass's start,
    of one sample and of none, on films whose width is not a power of 2."""
    from mcrender.render import _pixel_xy, chunk_pixels
    for s0, s1, W, H in ((0, 262144, 256, 256), (5, 262149, 384, 256), (98300, 98310, 384, 256), (3, 7, 2, 2),
                         (0, 0, 2, 2), (10, 11, 2, 2), (7, 7 + 3 * 35 + 4, 7, 5)):
        P = W * H
        sid = torch.arange(s0, s1)
        pix, num = chunk_pixels(s0, s1, P, "cpu")
        assert torch.equal(pix, sid % P) and torch.equal(num, sid // P), (s0, s1, P)
        ref = torch.stack([(sid % P % W).double(), (sid % P // W).double()], -1)
        assert torch.equal(_pixel_xy(s0, s1, W, H, "cpu", torch.float64), ref), (s0, s1, W, H)

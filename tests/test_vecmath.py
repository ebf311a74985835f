import pytest
import torch

from mcrender.vecmath import cross, matmul_small, nonfinite_rows, take


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16])
@pytest.mark.parametrize("shape", [(50,), (50, 1), (50, 3), (50, 4), (50, 7), (50, 2, 3)])
def test_nonfinite_rows_equals_isfinite_all(shape, dtype):
    """Every NaN or infinity, in any column, flags its row: the column-wise form equals
    `~isfinite(x).flatten(1).all(-1)`, eager and traced (a fused stage's form)."""
    g = torch.Generator().manual_seed(1)
    x = torch.rand(shape, generator=g).to(dtype)
    flat = x.view(50, -1)
    for i, v in zip(range(0, 50, 3), [float("nan"), float("inf"), -float("inf")] * 20):
        flat[i, i % flat.shape[1]] = v
    ref = ~torch.isfinite(x) if x.ndim == 1 else ~torch.isfinite(x.flatten(1)).all(-1)
    assert ref.sum() == 17
    assert torch.equal(nonfinite_rows(x), ref)
    assert torch.equal(torch.compile(nonfinite_rows, backend="aot_eager")(x), ref)
    big = torch.finfo(dtype).max
    assert not nonfinite_rows(torch.full(shape, big, dtype=dtype)).any()  # (large finite values are finite)
    assert not nonfinite_rows(torch.full(shape, -big, dtype=dtype)).any()
    assert not nonfinite_rows(torch.zeros(shape, dtype=dtype)).any()
    assert not nonfinite_rows(torch.arange(150).view(50, 3)).any()  # (integers: always finite)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_native_nonfinite_rows_equal_isfinite(dtype):
    """gather_native.nonfinite_rows (vecmath.nonfinite_rows's eager CPU path): the rows holding
    a NaN, +inf or -inf, for 1-5 columns; the largest finite values, subnormals and -0 are
    finite; below MIN_BYTES and for other dtypes the torch form answers (None)."""
    from mcrender import gather_native as G
    if G.load() is None:
        pytest.skip(f"native loop: {G.reason()}")
    g = torch.Generator().manual_seed(5)
    fi = torch.finfo(dtype)
    for C in (1, 2, 3, 4, 5):
        x = torch.randn(40000, C, generator=g, dtype=dtype)
        x[::7, 0] = fi.max
        x[1::7, C - 1] = -fi.max
        x[2::7, 0] = fi.tiny / 4  # (subnormal)
        x[3::7, C - 1] = -0.0
        for v in (float("nan"), float("inf"), -float("inf")):
            rows = torch.randint(0, 40000, (50,), generator=g)
            x[rows, torch.randint(0, C, (50,), generator=g)] = v
        want = ~torch.isfinite(x).all(-1)
        got = G.nonfinite_rows(x)
        assert got is not None and torch.equal(got, want), C
        assert torch.equal(nonfinite_rows(x), want)
    assert G.nonfinite_rows(torch.zeros(10, 3, dtype=dtype)) is None  # (under MIN_BYTES)
    assert G.nonfinite_rows(torch.zeros(40000, 3, dtype=torch.float16)) is None


def test_nonfinite_rows_of_a_scalar():
    assert nonfinite_rows(torch.tensor(float("nan"))) and not nonfinite_rows(torch.tensor(1.0))


def test_cross_by_components_inside_a_compiled_stage_equals_torch_cross():
    """vecmath.cross: torch.cross eager; written out by components when traced (a fused
    stage); both the right-handed product, to float rounding."""
    g = torch.Generator().manual_seed(3)
    a, b = torch.randn(4096, 3, generator=g), torch.randn(4096, 3, generator=g)
    want = torch.cross(a, b, dim=-1)
    assert torch.equal(cross(a, b), want)
    got = torch.compile(cross, backend="aot_eager", fullgraph=True)(a, b)  # (traced: the component form)
    assert torch.allclose(got, want, rtol=1e-5, atol=1e-5)
    assert torch.equal(cross(torch.tensor([[1.0, 0, 0]]), torch.tensor([[0.0, 1, 0]])), torch.tensor([[0.0, 0, 1]]))


def test_matmul_small_written_out_inside_a_compiled_stage_equals_matmul():
    """vecmath.matmul_small: torch's matmul eager; K multiply-adds over the columns when traced
    (no external BLAS call in a fused stage), for a matrix and a vector, to float rounding; the
    traced graph holds no matmul."""
    g = torch.Generator().manual_seed(4)
    v, m, w = torch.randn(4096, 3, generator=g), torch.randn(3, 3, generator=g), torch.randn(3, generator=g)
    for rhs in (m, m.T, w):
        want = v @ rhs
        assert torch.equal(matmul_small(v, rhs), want)
        got = torch.compile(matmul_small, backend="aot_eager", fullgraph=True)(v, rhs)
        assert got.shape == want.shape and torch.allclose(got, want, rtol=1e-5, atol=1e-5)
    ops = []

    def record(gm, example):
        ops.extend(str(n.target) for n in gm.graph.nodes if n.op == "call_function")
        return gm
    torch._dynamo.reset()
    torch.compile(matmul_small, backend=record, fullgraph=True)(v, m)
    assert ops and not any("matmul" in o or "mm" in o.split(".")[-1] for o in ops), ops


# -- take's native row gather (mcrender.gather_native) ------------------------------------------
def test_native_gather_equals_index_select_and_raises_out_of_range():
    from mcrender import gather_native as G
    if G.load() is None:
        pytest.skip(f"native gather: {G.reason()}")
    g = torch.Generator().manual_seed(0)
    n = 80000   # (70000 rows: even a bool gather is above the loop's MIN_BYTES)
    idx = torch.randint(0, n, (70000,), generator=g)
    for x in (torch.randn(n, 3, generator=g), torch.randn(n, generator=g).double(), torch.randint(0, 9, (n, 2)),
              torch.rand(n, generator=g) > 0.5, torch.randn(n, 3, 3, generator=g), torch.randn(n, 5, generator=g)):
        assert G.usable(x, idx), x.shape
        got = take(x, idx)
        assert got.dtype == x.dtype and torch.equal(got, x.index_select(0, idx)), (x.dtype, x.shape)
    x = torch.randn(n, 3)
    for bad in (torch.cat([idx, torch.tensor([n])]), torch.cat([idx, torch.tensor([-1])])):
        with pytest.raises(IndexError, match="outside"):
            take(x, bad)
    # (where it does not apply: index_select, gradients included)
    w = torch.randn(n, 3, requires_grad=True)
    assert not G.usable(w, idx) and not G.usable(x.t(), idx[:10]) and not G.usable(x, idx[:10])
    take(w, idx).sum().backward()
    assert torch.equal(w.grad.sum(-1), torch.bincount(idx, minlength=n).float() * 3)


def test_native_nonzero_equals_torchs_on_every_thread_count(monkeypatch):
    """rows_where (two native passes over 64 blocks: a count, then each block's indices written
    after those of the blocks before it, sparse blocks by a branch, dense ones without) equals
    mask.nonzero()[:, 0]: densities 0 to 1 (both kinds of block), runs of True across block
    edges, lengths not a multiple of anything, 1 to 7 threads, and count_rows its count; masks
    it does not take (short, not bool, not 1-D, other devices) go to torch's."""
    from mcrender import gather_native as G
    from mcrender.vecmath import count_rows, rows_where
    if G.load() is None:
        pytest.skip(f"native gather: {G.reason()}")
    g = torch.Generator().manual_seed(3)
    masks = [torch.rand(n, generator=g) < p for n in (G.NONZERO_MIN, 4099, 65537, 262144) for p in (0.0, 0.03, 0.5, 0.97, 1.0)]
    runs = torch.zeros(100003, dtype=torch.bool)
    runs[30000:70000] = True  # (one run over the middle: many of the 64 blocks' edges fall in it)
    masks.append(runs)
    for k in (1, 2, 3, 7):
        monkeypatch.setattr(torch, "get_num_threads", lambda k=k: k)
        for _ in range(3):  # (several passes: the threads' order of arrival varies)
            for m in masks:
                got = rows_where(m)
                assert got.dtype == torch.int64 and torch.equal(got, m.nonzero()[:, 0]), (k, m.shape, int(m.sum()))
                assert int(count_rows(m)) == int(m.sum())
    # (bool storage holding bytes other than 0 and 1, as a uint8 tensor viewed as bool: a byte
    # counts where it is nonzero; every byte value, sparse and dense, and a run of 0x80, whose
    # low 7 bits are 0)
    every = torch.randperm(100003, generator=g) % 256
    sparse = torch.where(torch.rand(100003, generator=g) < 0.05, every, 0)
    only_top = torch.zeros(100003, dtype=torch.int64)
    only_top[1000:9000] = 0x80
    for u in (every, sparse, only_top):
        u = u.to(torch.uint8)
        assert torch.equal(rows_where(u.view(torch.bool)), (u != 0).nonzero()[:, 0])
        assert int(count_rows(u.view(torch.bool))) == int((u != 0).sum())
    short = torch.rand(G.NONZERO_MIN - 1, generator=g) < 0.5
    assert torch.equal(rows_where(short), short.nonzero()[:, 0])
    assert torch.equal(rows_where(torch.tensor([0, 2, 0, 5] * 2000)), torch.arange(1, 8000, 2))  # (int: torch's)
    wide = torch.rand(5000, 2, generator=g) < 0.5  # (not 1-D: torch's)
    assert torch.equal(rows_where(wide), wide.nonzero()[:, 0])


def test_native_put_equals_index_copy_and_raises_out_of_range():
    """vecmath.put (one native row copy on the CPU) equals index_copy_ for rows of every size
    the loop has a case for (and others), raises IndexError for an index out of range before
    writing a row it may not, and keeps index_copy_ (differentiable) for tensors with a graph."""
    from mcrender import gather_native as G
    from mcrender.vecmath import put
    if G.load() is None:
        pytest.skip(f"native gather: {G.reason()}")
    g = torch.Generator().manual_seed(4)
    n = 90000
    idx = torch.randperm(n, generator=g)[:70000]
    for dst in (torch.zeros(n, 3), torch.zeros(n, dtype=torch.float64), torch.zeros(n, 2, dtype=torch.int64),
                torch.zeros(n, dtype=torch.bool), torch.zeros(n, 3, 3), torch.zeros(n, 5)):
        src = (torch.randn((70000,) + dst.shape[1:], generator=g) * 5).to(dst.dtype)
        got = put(dst.clone(), idx, src)
        assert torch.equal(got, dst.clone().index_copy_(0, idx, src)), (dst.dtype, dst.shape)
    for bad in (torch.cat([idx, torch.tensor([n])]), torch.cat([idx, torch.tensor([-1])])):
        with pytest.raises(IndexError):
            put(torch.zeros(n, 3), bad, torch.ones(bad.shape[0], 3))
    x = torch.randn(70000, 3, requires_grad=True)
    y = put(torch.zeros(n, 3), idx, x)
    y.sum().backward()
    assert torch.equal(x.grad, torch.ones_like(x))


def test_add_rows_is_index_add_bit_for_bit_and_leaves_graphs_to_it():
    """add_rows (native gather, add, put on the CPU) gives index_add's bits for indices without
    repeats, large (the native loops) and small (torch's); with a graph it is index_add itself
    (gradients reach src)."""
    from mcrender.vecmath import add_rows
    g = torch.Generator().manual_seed(4)
    for n in (1 << 16, 40):
        dst = torch.randn(n, 3, generator=g)
        idx = torch.nonzero(torch.rand(n, generator=g) < 0.6)[:, 0]
        src = torch.randn(idx.shape[0], 3, generator=g) * 1e3
        want = dst.index_add(0, idx, src)
        got = add_rows(dst.clone(), idx, src)
        assert torch.equal(got.view(torch.int32), want.view(torch.int32)), n
    src = torch.randn(idx.shape[0], 3, generator=g, requires_grad=True)
    add_rows(torch.zeros(n, 3), idx, src).sum().backward()
    assert torch.equal(src.grad, torch.ones_like(src))

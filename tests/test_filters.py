"""Reconstruction filters: profiles against Mitsuba's closed forms, splatting (constant stays
constant, an impulse covers the footprint with weights summing to 1), filter importance
sampling (χ² against |f|, E[w] = 1), both modes of the film agree in expectation, the splatted
film's variance layer, gradients through the splat, and the loaders."""
import math

import pytest
import torch
from scipy import stats

from mcrender import splat_native
from mcrender.film import Accumulator, ChunkResult, FilmSpec
from mcrender.filters import TABLE, make_filter, splat_targets, splat_window
from mcrender.integrators import LiStats
from mcrender.render import render
from mcrender.testing.chi2 import sidak_alpha
from tests.helpers import cornell, layer_z, variance_over_seeds

NAMES = ("box", "tent", "gaussian", "mitchell", "lanczos")


def test_profiles_match_mitsubas_closed_forms():
    x = torch.tensor([0.0, 0.25, 0.5, 1.0, 1.5, 2.5], dtype=torch.float64)
    g = make_filter("gaussian")
    e = lambda t: math.exp(-t * t / 0.5) - math.exp(-8.0)  # noqa: E731  σ = 0.5, r = 2
    assert torch.allclose(g.eval(x), torch.tensor([e(0), e(.25), e(.5), e(1), e(1.5), 0.0], dtype=torch.float64))
    t = make_filter({"type": "tent", "radius": 1.5})
    assert torch.allclose(t.eval(x), torch.tensor([1, 5 / 6, 2 / 3, 1 / 3, 0, 0], dtype=torch.float64))
    m = make_filter("mitchell")  # B = C = 1/3: f(0) = 8/9, f(1) = 1/18 on the cubic's own scale
    assert torch.allclose(m.eval(torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64)),
                          torch.tensor([8 / 9, 1 / 18, 0.0], dtype=torch.float64))
    lz = make_filter("lanczos")
    s = lambda v: math.sin(math.pi * v) / (math.pi * v)  # noqa: E731
    assert abs(float(lz.eval(torch.tensor([0.5], dtype=torch.float64))) - s(0.5) * s(0.5 / 3)) < 1e-12
    assert g.radius == 2.0 and make_filter("tent").radius == 1.0 and lz.radius == 3.0


def _chunk(pos, L, width):
    pix = pos[:, 1].floor().long() * width + pos[:, 0].floor().long()
    return ChunkResult(pix, L, 0, LiStats(), pos)


@pytest.mark.parametrize("name", NAMES[1:])
def test_a_constant_stays_constant_and_an_impulse_covers_the_footprint(name):
    f = make_filter(name)
    W, H = 9, 7
    g = torch.Generator().manual_seed(3)
    pos = torch.rand(20000, 2, generator=g, dtype=torch.float64) * torch.tensor([W, H], dtype=torch.float64)
    acc = Accumulator(W * H, moments=True, film=FilmSpec(f, W, H))
    acc.add(_chunk(pos, torch.full((20000, 3), 0.37, dtype=torch.float64), W))
    img = acc.mean(H, W, torch.float64)
    assert torch.allclose(img, torch.full_like(img, 0.37), rtol=1e-12), img
    # one sample at (4.3, 3.6): weights f(x - cx) f(y - cy) on every pixel of the footprint
    p = torch.tensor([[4.3, 3.6]], dtype=torch.float64)
    pix, w, _, _ = splat_targets(f, p, W, H)
    cx = torch.arange(W, dtype=torch.float64) + 0.5
    cy = torch.arange(H, dtype=torch.float64) + 0.5
    full = f.eval(p[0, 1] - cy)[:, None] * f.eval(p[0, 0] - cx)[None, :]
    got = torch.zeros(H * W, dtype=torch.float64).index_add_(0, pix, w).view(H, W)
    assert torch.allclose(got, full, atol=1e-15)
    assert set(pix.tolist()) == set(full.flatten().nonzero()[:, 0].tolist())
    assert abs(float((w / w.sum()).sum()) - 1) < 1e-12


@pytest.mark.parametrize("spec", ["tent", {"type": "tent", "radius": 1.2}, {"type": "tent", "radius": 0.7},
                                  {"type": "tent", "radius": 1.5}, "gaussian", {"type": "gaussian", "stddev": 0.3},
                                  "mitchell", "lanczos"])
def test_the_splat_window_holds_every_pixel_the_filter_reaches_once(spec):
    """The fixed window (ceil(2r) pixels per axis, no compaction) against the filter evaluated
    on every pixel, for positions on and off the pixel grid and at the image's edges; each
    slot is the target's offset from the sample's own pixel."""
    f = make_filter(spec)
    W, H = 9, 7
    g = torch.Generator().manual_seed(5)
    grid = torch.tensor([0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 4.5, 6.999, 7.0, 8.5, 8.75], dtype=torch.float64)
    gx, gy = torch.meshgrid(grid, grid.clamp_max(6.99), indexing="ij")
    pos = torch.cat([torch.stack([gx.flatten(), gy.flatten()], -1),
                     torch.rand(3000, 2, generator=g, dtype=torch.float64) * torch.tensor([W, H])])
    pix, w, slot = splat_window(f, pos, W, H)
    got = torch.zeros(len(pos), H * W, dtype=torch.float64).scatter_add_(1, pix, w)
    cx = torch.arange(W, dtype=torch.float64) + 0.5
    cy = torch.arange(H, dtype=torch.float64) + 0.5
    full = (f.eval(pos[:, 1:] - cy)[:, :, None] * f.eval(pos[:, :1] - cx)[:, None, :]).reshape(len(pos), -1)
    assert torch.allclose(got, full, atol=1e-15, rtol=0)
    k = f.footprint()
    own = pos.floor().long()
    dy, dx = slot // (2 * k + 1) - k, slot % (2 * k + 1) - k
    live = w != 0
    assert torch.equal(pix[live], ((own[:, 1:] + dy) * W + own[:, :1] + dx)[live])


def test_splatted_sums_survive_checkpoints_and_merges():
    """A weighted film added chunk by chunk, through a checkpoint (state_dict / from_state, as a
    resumed reference does) and merged from two halves, holds the sums of one pass over all
    samples; the variance layer too."""
    W, H = 11, 6
    g = torch.Generator().manual_seed(4)
    pos = torch.rand(6000, 2, generator=g, dtype=torch.float64) * torch.tensor([W, H], dtype=torch.float64)
    L = torch.rand(6000, 3, generator=g, dtype=torch.float64)
    spec = FilmSpec(make_filter("tent"), W, H)
    one = Accumulator(W * H, moments=True, film=spec)
    one.add(_chunk(pos, L, W))
    a, b = Accumulator(W * H, moments=True, film=spec), Accumulator(W * H, moments=True, film=spec)
    a.add(_chunk(pos[:2500], L[:2500], W))
    b.add(_chunk(pos[2500:4000], L[2500:4000], W))
    a.merge(Accumulator.from_state(b.state_dict()))  # (a checkpointed part, as references fold them)
    a.add(_chunk(pos[4000:], L[4000:], W))  # (adds after a merge)
    for k in ("sum", "sum2", "wsum", "w2sum", "w2L", "w2L2", "pairA", "pairB"):
        assert torch.allclose(getattr(a, k), getattr(one, k), rtol=1e-12, atol=1e-12), k
    assert torch.allclose(a.variance_of_mean(H, W, torch.float64), one.variance_of_mean(H, W, torch.float64),
                          rtol=1e-10, atol=1e-15)


@pytest.mark.parametrize("name", NAMES[1:])
def test_filter_importance_sampling_follows_the_filter(name):
    """χ² of the sampled offsets against the tabulated |f| (Šidák over the four filters), and the
    weights' mean is 1 (a z-test); so E[w g(x)] = ∫ f g / ∫ f."""
    f = make_filter(name)
    n, bins = 400_000, 64
    u = torch.rand(n, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    x, w = f.sample(u)
    edges = torch.linspace(-f.radius, f.radius, bins + 1, dtype=torch.float64)
    sub = edges[:-1, None] + (torch.arange(64, dtype=torch.float64) + 0.5) / 64 * (edges[1] - edges[0])
    mass = f.eval(sub.reshape(-1)).abs().reshape(bins, 64).mean(1)
    expected = (mass / mass.sum() * n).numpy()
    counts = torch.histc(x, bins, -f.radius, f.radius).numpy()
    keep = expected > 5
    chi2 = float((((counts - expected) ** 2 / expected)[keep]).sum())
    p = stats.chi2.sf(chi2, int(keep.sum()) - 1)
    assert p > sidak_alpha(0.01, 4), (name, chi2, p)
    z = (float(w.mean()) - 1) / max(float(w.std()) / math.sqrt(n), 1e-300)
    assert abs(z) < 4, (name, z)
    # the same test refuses offsets spread 1% too wide
    wide = torch.histc(x * 1.01, bins, -f.radius, f.radius).numpy()
    assert stats.chi2.sf(float((((wide - expected) ** 2 / expected)[keep]).sum()), int(keep.sum()) - 1) < 1e-3
    assert (x.abs() <= f.radius).all()
    assert TABLE >= 256


def test_splatting_and_importance_sampling_agree_in_expectation():
    """A Gaussian-filtered Cornell box, splatted (ratio of weighted sums) and filter-importance
    sampled (plain mean of w L): the same expected interior pixels (block z-test), and both
    differ from the box filter's image at the edges of objects."""
    scene = cornell(16)
    integ = {"type": "direct", "estimator": "mis_power"}
    out = {}
    for mode in ("splat", "importance"):
        scene.camera.rfilter, scene.camera.filter_sampling = make_filter("gaussian"), mode
        # (1024 spp: the top corner blocks have rare bright samples; at 256 spp, for 6 of
        # 12 seed pairs none lands and the block's z reaches 13-16 whatever the generator;
        # measured at 1024 spp: max |z| < 3.0 over 12 pairs)
        r = render(scene, integ, spp=1024, seed={"splat": 1, "importance": 2}[mode])
        out[mode] = (r.image.double()[2:-2, 2:-2], r.variance_of_mean().double()[2:-2, 2:-2])
    scene.camera.rfilter, scene.camera.filter_sampling = make_filter("box"), "splat"
    box = render(scene, integ, spp=256, seed=3)
    blk = lambda t: t.reshape(3, 4, 3, 4, 3).mean((1, 3))  # noqa: E731
    (a, va), (b, vb) = out["splat"], out["importance"]
    z = (blk(a) - blk(b)) / ((blk(va) + blk(vb)) / 16).sqrt()
    assert z.abs().max() < 4.5, z.abs().max()
    zb = (blk(a) - blk(box.image.double()[2:-2, 2:-2])) / ((blk(va) + blk(box.variance_of_mean().double()[2:-2, 2:-2])) / 16).sqrt()
    assert zb.abs().max() > 6, zb.abs().max()


def test_splatted_variance_layer_matches_the_variance_over_seeds():
    scene = cornell(8)
    scene.camera.rfilter = make_filter("gaussian")
    integ = {"type": "direct", "estimator": "mis_power"}
    imgs, est, emp = variance_over_seeds(scene, integ, 8, 30)
    keep = (est > 0).flatten()
    z = layer_z(est, emp, keep)
    assert abs(z) < 4, z
    # the box filter's formula (s² / spp over the pixel's own samples) on a splatted film is
    # off: each pixel averages correlated neighbours
    naive = torch.stack([(render(scene, integ, spp=8, seed=s).second_moment.double() - imgs[s] ** 2) / 7
                         for s in range(4)]).mean(0)
    assert abs(layer_z(naive, emp, keep)) > 4


def test_gradients_through_the_splat():
    """render_grad's per-sample coefficients Σ_j g_j w_ij / S_w,j against autograd through the
    whole splatted image."""
    from mcrender.diff import render_grad
    scene = cornell(6)
    scene.camera.rfilter = make_filter("tent")
    p = scene.params["red.reflectance"]
    p.requires_grad_(True)
    integ = {"type": "direct", "estimator": "mis_power"}
    weights = torch.rand(6, 6, 3, generator=torch.Generator().manual_seed(1))
    img = render(scene, integ, spp=4, seed=3, chunk_size=37).image
    (img * weights).sum().backward()
    g_full = p.grad.clone()
    p.grad = None
    r = render_grad(scene, lambda im: (im * weights).sum(), integ, spp=4, seed=3, chunk_size=37)
    p.requires_grad_(False)
    assert g_full.abs().sum() > 0
    assert torch.allclose(r.grads["red.reflectance"], g_full, rtol=1e-4, atol=1e-7)


def test_loaders_take_filters(tmp_path):
    from mcrender.scene import load_mitsuba, load_scene
    xml = tmp_path / "s.xml"
    body = """<scene version="3.0.0"><sensor type="perspective"><float name="fov" value="40"/>
      <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/>{}</film></sensor>
      <shape type="rectangle"/></scene>"""
    xml.write_text(body.format(""))
    assert load_mitsuba(xml).camera.rfilter.name == "gaussian"  # Mitsuba's default
    xml.write_text(body.format('<rfilter type="gaussian"><float name="stddev" value="0.25"/></rfilter>'))
    assert load_mitsuba(xml).camera.rfilter.radius == 1.0
    xml.write_text(body.format('<rfilter type="tent"/>'))
    assert load_mitsuba(xml).camera.rfilter.name == "tent"
    y = tmp_path / "s.yaml"
    y.write_text("""camera: {fov: 40, width: 8, height: 8, to_world: {look_at: {origin: [0, 0, 3], target: [0, 0, 0], up: [0, 1, 0]}},
  filter: {type: mitchell, B: 0.5}, filter_sampling: importance}
shapes: [{type: rectangle}]
""")
    cam = load_scene(y).camera
    assert cam.rfilter.name == "mitchell" and cam.rfilter.B == 0.5 and cam.filter_sampling == "importance"
    y.write_text(y.read_text().replace("importance", "sideways"))
    from mcrender.errors import ConfigError
    with pytest.raises(ConfigError, match="camera.filter_sampling"):
        load_scene(y)


@pytest.fixture(params=["native", "torch"])
def film_path(request, monkeypatch):
    """The splatted film's two ways of adding a chunk: the native loop (mcrender.splat_native)
    and torch's products and index_add_ (other devices, graphs, no C compiler)."""
    if request.param == "native" and splat_native.load() is None:
        pytest.skip(f"native splat loop: {splat_native.reason()}")
    if request.param == "torch":
        monkeypatch.setattr(splat_native, "usable", lambda *a: False)
    return request.param


@pytest.mark.parametrize("spec", ["tent", {"type": "tent", "radius": 1.2}, "gaussian"],
                         ids=["tent", "tent-1.2", "gaussian"])
def test_every_splatted_sum_equals_brute_force(spec, film_path):
    """Each sum the splatted film keeps -- Σw, ΣwL, ΣwL², Σw², Σw²L, Σw²L² per pixel and the
    pairs A_jk = Σ_{i∈k} w_ij L_i, B_jk = Σ_{i∈k} w_ij per (pixel, source offset) -- against a
    brute-force sum over every (sample, pixel) pair, in pieces of samples smaller than the
    chunk (BLOCK, NATIVE_BLOCK shrunk), on both paths: a 1% error in any one row of the film's
    products fails it."""
    f = make_filter(spec)
    W, H, n = 9, 7, 700
    g = torch.Generator().manual_seed(11)
    pos = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([W, H], dtype=torch.float64)
    L = torch.rand(n, 3, generator=g, dtype=torch.float64) * 2
    acc = Accumulator(W * H, moments=True, film=FilmSpec(f, W, H))
    acc.BLOCK = 14 * 16 * 50  # (pieces of 50-200 samples)
    acc.NATIVE_BLOCK = 16 * 70  # (pieces of 70-280 samples)
    acc.add(_chunk(pos, L, W))
    cx = torch.arange(W, dtype=torch.float64) + 0.5
    cy = torch.arange(H, dtype=torch.float64) + 0.5
    w = (f.eval(pos[:, 1:2] - cy[None])[:, :, None] * f.eval(pos[:, 0:1] - cx[None])[:, None, :]).reshape(n, -1)
    Lw = L[:, None, :] * w[..., None]                                        # (n, P, 3)
    want = {"wsum": w.sum(0), "sum": Lw.sum(0), "sum2": (Lw * L[:, None, :]).sum(0), "w2sum": (w * w).sum(0),
            "w2L": (Lw * w[..., None]).sum(0), "w2L2": (Lw * w[..., None] * L[:, None, :]).sum(0)}
    for k, v in want.items():
        assert torch.allclose(getattr(acc, k), v, rtol=1e-12, atol=1e-13), k
    k = f.footprint()
    own = pos.floor().long()
    j = torch.arange(W * H)
    slot = ((j // W)[None] - own[:, 1:2] + k) * (2 * k + 1) + ((j % W)[None] - own[:, 0:1] + k)  # (n, P)
    reach = w != 0
    A = torch.zeros(W * H, (2 * k + 1) ** 2, 3, dtype=torch.float64)
    B = torch.zeros(W * H, (2 * k + 1) ** 2, dtype=torch.float64)
    i, jj = reach.nonzero(as_tuple=True)
    A.index_put_((jj, slot[i, jj]), Lw[i, jj], accumulate=True)
    B.index_put_((jj, slot[i, jj]), w[i, jj], accumulate=True)
    assert torch.allclose(acc.pairA, A, rtol=1e-12, atol=1e-13)
    assert torch.allclose(acc.pairB, B, rtol=1e-12, atol=1e-13)


def test_the_native_splat_is_the_same_on_any_thread_count_and_agrees_with_torch():
    """The native loop adds to each of the film's sums on one thread, in the order (the
    sample's own row, sample): 1, 2 and 3 threads and blocks of one row, of 3 rows and of the
    whole image give the same bits; torch's path (target by target) the same sums to float64
    rounding. With and without the variance layer."""
    if splat_native.load() is None:
        pytest.skip(f"native splat loop: {splat_native.reason()}")
    W, H, n = 13, 8, 3000
    g = torch.Generator().manual_seed(5)
    pos = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([W, H], dtype=torch.float64)
    L = torch.rand(n, 3, generator=g, dtype=torch.float64) * 3
    spec = FilmSpec(make_filter("gaussian"), W, H)
    threads, block_rows = torch.get_num_threads(), splat_native.block_rows
    for moments in (True, False):
        films = []
        for k, rows in ((1, H), (2, 1), (3, 3), (2, H)):
            torch.set_num_threads(k)
            splat_native.block_rows = lambda *a, rows=rows: rows
            try:
                acc = Accumulator(W * H, moments=moments, film=spec)
                acc.add(_chunk(pos, L, W))
            finally:
                torch.set_num_threads(threads)
                splat_native.block_rows = block_rows
            films.append(acc)
        ref = Accumulator(W * H, moments=moments, film=spec)
        usable = splat_native.usable
        splat_native.usable = lambda *a: False
        try:
            ref.add(_chunk(pos, L, W))
        finally:
            splat_native.usable = usable
        names = ("sum", "wsum") + (("sum2", "w2sum", "w2L", "w2L2", "pairA", "pairB") if moments else ())
        for name in names:
            a, *others = (getattr(x, name) for x in films)
            assert all(torch.equal(a, b) for b in others), name
            assert torch.allclose(a, getattr(ref, name), rtol=1e-13, atol=1e-14), name


def test_a_float32_chunk_adds_what_its_float64_copy_adds(film_path):
    """The film takes a chunk's float32 radiance as it comes (the native loop widens it): every
    sum is the same bits as for the same values in float64, with and without the variance layer,
    on both paths."""
    W, H, n = 13, 8, 3000
    g = torch.Generator().manual_seed(9)
    pos = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([W, H], dtype=torch.float64)
    L = (torch.rand(n, 3, generator=g) * 3).float()
    spec = FilmSpec(make_filter("tent"), W, H)
    for moments in (True, False):
        a, b = Accumulator(W * H, moments=moments, film=spec), Accumulator(W * H, moments=moments, film=spec)
        a.add(_chunk(pos, L, W))
        b.add(_chunk(pos, L.double(), W))
        names = ("sum", "wsum", "count") + (("sum2", "w2sum", "w2L", "w2L2", "pairA", "pairB") if moments else ())
        assert all(torch.equal(getattr(a, x), getattr(b, x)) for x in names)
        assert a.samples == b.samples == n


def test_the_native_splat_refuses_targets_outside_the_film():
    """A window target outside the film (a pixel >= P or a slot >= K) raises, as index_add_
    would, instead of writing past the sums; mismatched shapes raise before any work."""
    if splat_native.load() is None:
        pytest.skip(f"native splat loop: {splat_native.reason()}")
    P, K, n, Q = 12, 9, 5, 4
    sums, wmom, pairs = (torch.zeros(c, P * k, dtype=torch.float64) for c, k in ((3, 1), (11, 1), (4, K)))
    pix = torch.randint(0, P, (n, Q))
    slot = torch.randint(0, K, (n, Q))
    w, L = torch.rand(n, Q, dtype=torch.float64), torch.rand(n, 3, dtype=torch.float64)
    splat_native.add(sums, wmom, pairs, pix, w, slot, L)
    assert torch.allclose(wmom[0].sum(), w.sum())
    for bad_pix, bad_slot in ((P, 0), (-1, 0), (0, K)):
        p, s = pix.clone(), slot.clone()
        p[2, 1], s[2, 1] = bad_pix, bad_slot
        with pytest.raises(IndexError, match="outside the film"):
            splat_native.add(sums, wmom, pairs, p, w, s, L)
    with pytest.raises(ValueError, match="expected"):
        splat_native.add(sums, wmom, pairs, pix, w, slot, L[:-1])


def test_the_native_splat_steps_aside_when_off_or_when_its_build_fails(monkeypatch):
    """MCRENDER_SPLAT_NATIVE=0, or a compiler that fails or hangs: the film takes torch's path
    and `reason()` (and `mcrender info`) say why; the sums are those of the brute-force test's
    torch path either way."""
    import subprocess

    from mcrender import native
    spec = FilmSpec(make_filter("tent"), 5, 4)
    pos = torch.rand(60, 2, generator=torch.Generator().manual_seed(2), dtype=torch.float64) * torch.tensor([5.0, 4.0])
    L = torch.rand(60, 3, dtype=torch.float64)
    ref = Accumulator(20, moments=True, film=spec)
    monkeypatch.setattr(splat_native, "usable", lambda *a: False)
    ref.add(_chunk(pos, L, 5))
    monkeypatch.undo()

    def hung(*a, **k):
        raise subprocess.TimeoutExpired("cc", 120)

    for why, setup in (("off (MCRENDER_SPLAT_NATIVE=0)", lambda: monkeypatch.setenv("MCRENDER_SPLAT_NATIVE", "0")),
                       ("not built (TimeoutExpired", lambda: monkeypatch.setattr(native, "build", hung))):
        monkeypatch.setattr(splat_native, "_state", {})
        setup()
        assert splat_native.load() is None and splat_native.reason().startswith(why)
        acc = Accumulator(20, moments=True, film=spec)
        acc.add(_chunk(pos, L, 5))
        assert torch.equal(acc.sum, ref.sum) and torch.equal(acc.pairs, ref.pairs)
        monkeypatch.undo()
    assert native.switched_off("MCRENDER_SPLAT_NATIVE") is False


@pytest.mark.parametrize("spec", ["tent", "gaussian", "mitchell", "lanczos", {"type": "tent", "radius": 1.2}],
                         ids=["tent", "gaussian", "mitchell", "lanczos", "tent-1.2"])
def test_the_separable_native_splat_equals_the_window_one_bit_for_bit(spec):
    """The film's native loop takes each sample's window as its two axes (splat_axes) and forms
    the m² targets itself, adding them in the order (the sample's own row, sample): the same
    sums, bit for bit, as the loop fed splat_window's targets of the samples in that order
    (negative lobes, image borders, the tent's repeated candidate, samples just outside the
    image included), and so do int32 windows with float32 radiance; a slot outside the
    footprint, a window row or column beyond it, a pixel beyond int32 and k < 0 raise."""
    from mcrender.filters import splat_axes
    if splat_native.load() is None:
        pytest.skip(f"native splat loop: {splat_native.reason()}")
    f = make_filter(spec)
    W, H, n = 11, 6, 2500
    g = torch.Generator().manual_seed(8)
    pos = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([W, H], dtype=torch.float64)
    pos[:40] = pos[:40].floor() + 1 - 1e-12       # (at a pixel's far edge)
    pos[40:50, 1], pos[50:60, 1], pos[60:70, 0] = -0.4, H + 0.3, -0.3  # (just outside: own rows clamped)
    L = torch.rand(n, 3, generator=g, dtype=torch.float64) * 2
    k = f.footprint()
    K = (2 * k + 1) ** 2
    P = W * H

    def sums():
        return (torch.zeros(3, P, dtype=torch.float64), torch.zeros(11, P, dtype=torch.float64),
                torch.zeros(4, P * K, dtype=torch.float64))
    a, b = sums(), sums()
    cand, fw, own = splat_axes(f, pos, W, H)
    order = torch.sort(own[:, 1].clamp(0, H - 1), stable=True).indices
    splat_native.add(*a, *splat_window(f, pos[order], W, H), L[order])
    splat_native.add_axes(*b, cand, fw, own, W, H, k, L)
    for x, y in zip(a, b):
        assert torch.equal(x, y)
    assert float(a[1][0].sum()) > 0
    # the fused stage's int32 windows and a chunk's float32 radiance (widened in the loop): the
    # same bits as the window loop fed the radiance widened by torch
    c, d = sums(), sums()
    L32 = L.float()
    splat_native.add_axes(*c, cand.int(), fw, own.int(), W, H, k, L32)
    splat_native.add(*d, *splat_window(f, pos[order], W, H), L32.double()[order])
    assert all(torch.equal(x, y) for x, y in zip(c, d))
    with pytest.raises(IndexError, match="beyond int32"):  # (not wrapped onto the film)
        splat_native.add_axes(*sums(), cand + 2 ** 32, fw, own + 2 ** 32, W, H, k, L)
    with pytest.raises(IndexError, match="outside"):
        splat_native.add_axes(*sums(), cand, fw, own + 2 * k + 1, W, H, k, L)
    # a window row or column beyond the footprint, without the variance layer (no slots): no
    # block would add such a row, so it raises too
    for shift in ((0, k + 1), (k + 1, 0)):
        with pytest.raises(IndexError, match="more than k"):
            splat_native.add_axes(torch.zeros(3, P, dtype=torch.float64), torch.zeros(1, P, dtype=torch.float64),
                                  None, cand, fw, own + torch.tensor(shift), W, H, k, L)
    with pytest.raises(ValueError, match="k >= 0"):
        splat_native.add_axes(*sums(), cand, fw, own, W, H, -1, L)
    with pytest.raises(ValueError, match="add_axes"):
        splat_native.add_axes(*sums(), cand, fw, own, W + 1, H, k, L)


def _tent_samples(W: int, H: int, n: int, seed: int):
    """n random samples on a W x H film with a tent filter, for the native splat's tests (skips
    without the loop): the filter, positions, radiance, footprint k, slots K, pixels P, and
    splat_axes' (cand, f, own)."""
    from mcrender.filters import splat_axes
    if splat_native.load() is None:
        pytest.skip(f"native splat loop: {splat_native.reason()}")
    f = make_filter("tent")
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([W, H], dtype=torch.float64)
    L = torch.rand(n, 3, generator=g, dtype=torch.float64)
    k = f.footprint()
    return (f, pos, L, k, (2 * k + 1) ** 2, W * H, *splat_axes(f, pos, W, H))


def test_the_native_splat_adds_into_padded_rows_the_same_bits():
    """The film's sums are rows padded to `film.row_stride` (the cache-set spread of a target's
    18 sums): the native loops read each row's own stride, so padded rows (the film's, and
    rows with other pads) hold the same bits as contiguous ones, the pads stay 0, and a
    row without unit stride is refused."""
    from mcrender.film import Accumulator, FilmSpec, padded_rows, row_stride
    W, H = 13, 7
    f, pos, L, k, K, P, cand, fw, own = _tent_samples(W, H, 3000, 9)
    flat = (torch.zeros(3, P, dtype=torch.float64), torch.zeros(11, P, dtype=torch.float64),
            torch.zeros(4, P * K, dtype=torch.float64))
    padded = (padded_rows(3, P), padded_rows(11, P), padded_rows(4, P * K))
    odd = tuple(torch.zeros(c, m + 5, dtype=torch.float64)[:, :m] for c, m in ((3, P), (11, P), (4, P * K)))
    assert padded[1].stride(0) == row_stride(P) > P
    for sums in (flat, padded, odd):
        splat_native.add_axes(*sums, cand, fw, own, W, H, k, L)
    for x, y, z in zip(flat, padded, odd):
        assert torch.equal(x, y) and torch.equal(x, z)
    assert float(odd[1].as_strided((11, 5), (P + 5, 1), P).abs().sum()) == 0  # (the pads untouched)
    splat_native.add(*padded, *splat_window(f, pos, W, H), L)  # (the window loop reads the strides too)
    assert torch.allclose(padded[1], 2 * flat[1])
    with pytest.raises(ValueError, match="add_axes"):
        splat_native.add_axes(flat[0].T.contiguous().T, *flat[1:], cand, fw, own, W, H, k, L)
    # the film allocates its rows padded
    from mcrender.camera import PerspectiveCamera, look_at
    cam = PerspectiveCamera(look_at([0, 0, 3], [0, 0, 0], [0, 1, 0]), 30, "x", W, H, rfilter="tent")
    acc = Accumulator(P, moments=True, film=FilmSpec.of(cam))
    assert acc.wmom.T.stride(0) == acc.sum.T.stride(0) == row_stride(P)
    assert acc.pairs.permute(2, 0, 1).stride(0) == row_stride(P * K)
    # a checkpoint holds the sums, not the pads; sums merged back in another layout are padded again
    st = acc.state_dict()
    for t in (st["sum"], st["sum2"], *st["weighted"].values()):
        assert t.untyped_storage().nbytes() == t.numel() * t.element_size()
    back = Accumulator.from_state({**st, "weighted": {k: v.contiguous() for k, v in st["weighted"].items()}})
    back._column_major()
    assert back.wmom.T.stride(0) == row_stride(P) and back.pairs.permute(2, 0, 1).stride(0) == row_stride(P * K)
    assert torch.equal(back.wmom, acc.wmom) and torch.equal(back.pairs, acc.pairs)


def test_the_native_splat_blocks_catch_a_mutant(monkeypatch):
    """The blocked loop's two rules, each broken in turn, fail the bit-for-bit check against the
    window loop in (own row, sample) order: a block that takes only the samples of its own rows
    (not those within the footprint of them: sums missing), and every sample taken in its chunk
    order instead of the row order (the same sums to rounding, other bits)."""
    W, H = 10, 9
    f, pos, L, k, K, P, cand, fw, own = _tent_samples(W, H, 900, 3)
    order = torch.sort(own[:, 1].clamp(0, H - 1), stable=True).indices

    def same() -> bool:
        a, b = ((torch.zeros(3, P, dtype=torch.float64), torch.zeros(11, P, dtype=torch.float64),
                 torch.zeros(4, P * K, dtype=torch.float64)) for _ in range(2))
        splat_native.add(*a, *splat_window(f, pos[order], W, H), L[order])
        splat_native.add_axes(*b, cand, fw, own, W, H, k, L)
        return all(torch.equal(x, y) for x, y in zip(a, b))

    # (blocks of the tent's sums, 50 float64 a pixel with the variance layer, 4 without)
    assert splat_native.block_rows(384, 11, 9, True) == 5 and splat_native.block_rows(384, 1, 9, False) == 66
    assert splat_native.block_rows(10 ** 6, 11, 9, True) == 1
    monkeypatch.setattr(splat_native, "block_rows", lambda *a: 2)
    assert same()
    src = splat_native._SOURCE
    # (the second: every sample, in chunk order, each block adding its own targets: the same
    # targets and sums in another order)
    for wrong in ((("r0 = y0 - k < 0 ? 0 : y0 - k, r1 = y1 + k > H ? H : y1 + k;", "r0 = y0, r1 = y1;"),),
                  (("const int64_t i = order[o];", "const int64_t i = o;"), ("start[r0], start[r1]", "0, n"))):
        mutant = src
        for a, b in wrong:
            assert a in mutant
            mutant = mutant.replace(a, b)
        monkeypatch.setattr(splat_native, "_SOURCE", mutant)
        monkeypatch.setattr(splat_native, "_state", {})
        assert not same(), wrong
    monkeypatch.undo()

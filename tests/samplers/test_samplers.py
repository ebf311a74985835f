"""Samplers: exact integer arithmetic, nets and strata, uniformity, decorrelation, chunking,
convergence rates on a smooth integrand, and the render-level contract."""
import math
from dataclasses import replace

import pytest
import torch

from mcrender.estimators import estimate_direct
from mcrender.render import render
from mcrender.samplers import SAMPLERS, Slot, make_sampler
from mcrender.samplers import base as B
from mcrender.samplers import sobol as S
from mcrender.samplers.stratified import grid
from tests.estimators.test_direct import R, light_over_plane
from tests.helpers import cornell, points_on_plane, polygon_irradiance, shading_points

ALPHA = 0.01


def lanes(n_pix, spp, name, seed=0):
    sid = torch.arange(n_pix * spp)
    return make_sampler(name, seed=seed).start(sid % n_pix, sid // n_pix, spp), sid


# -- 1. the int32 arithmetic is the arithmetic of 32-bit unsigned integers ------------------------
def _py_nested(r, s):
    m = 0xFFFFFFFF
    r ^= (r * 0x3D20ADEA) & m
    r = (r + s) & m
    r = (r * ((s >> 16) | 1)) & m
    r ^= (r * 0x05526C56) & m
    return r ^ ((r * 0x53A22864) & m)


def _u32(t):
    return [v & 0xFFFFFFFF for v in t.to(torch.int64).tolist()]


def test_int32_hashes_match_python_integers():
    g = torch.Generator().manual_seed(1)
    vals = torch.randint(0, 2 ** 32, (4096,), generator=g, dtype=torch.int64).tolist() + [0, 1, 2 ** 31, 2 ** 32 - 1]
    x = torch.tensor([B.s32(v) for v in vals], dtype=torch.int32)
    assert _u32(B.hash32(x)) == [B.hash_int(v) for v in vals]
    seeds = vals[::-1]
    got = _u32(B.nested_scramble(x, torch.tensor([B.s32(v) for v in seeds], dtype=torch.int32)))
    assert got == [_py_nested(r, s) for r, s in zip(vals, seeds)]
    rev = [int(f"{v:032b}"[::-1], 2) for v in vals]
    u = B.unit_from_reversed(x).tolist()
    assert u == [(r >> 8) * 2.0 ** -24 for r in rev]


def test_sobol_table_is_the_second_sobol_dimension():
    # second Sobol dimension in natural (not Gray-code) order: v = 1/2, 3/4, 5/8 XORed by bits
    t = S.sobol_reversed_table(3, "cpu")
    assert B.unit_from_reversed(t).tolist() == [0, 0.5, 0.75, 0.25, 0.625, 0.125, 0.375, 0.875]


def test_index_permutation_is_a_bijection():
    for m in range(0, 11):
        j = torch.arange(1 << m, dtype=torch.int32)
        h = B.hash32(torch.full_like(j, 12345 + m))
        assert sorted(S.permute(j, m, h).tolist()) == list(range(1 << m))


# -- 2. (0, 2)-nets and strata -------------------------------------------------------------------
def _is_02_net(pts, m):
    for a in range(m + 1):
        b = m - a
        ix = (pts[:, 0] * (1 << a)).long()
        iy = (pts[:, 1] * (1 << b)).long()
        if not bool((torch.bincount(ix * (1 << b) + iy, minlength=1 << m) == 1).all()):
            return False
    return True


@pytest.mark.parametrize("spp", [4, 16, 64, 256, 1024])
def test_sobol_2d_projections_are_02_nets(spp):
    m = int(math.log2(spp))
    n_pix = 8
    s, sid = lanes(n_pix, spp, "sobol", seed=3)
    for purpose, depth in (("camera", 0), ("light_point", 0), ("direction", 2), ("branch_direction", 1)):
        at = Slot.of(sid, depth, copy=torch.full_like(sid, 2) if purpose == "direction" else None)
        u = s.next_2d(len(sid), purpose, at)
        for p in range(n_pix):
            assert _is_02_net(u[sid % n_pix == p], m), (purpose, p)


def test_net_test_catches_a_broken_scramble(monkeypatch):
    """Mutation: scrambling y with the x seed's neighbour per sample breaks the net."""
    s, sid = lanes(4, 64, "sobol")
    orig = S.derive
    monkeypatch.setattr(S, "derive", lambda h, k: orig(h ^ (torch.arange(h.numel(), dtype=torch.int32) if k == 1 else 0), k))
    u = s.next_2d(len(sid), "light_point", Slot.of(sid, 0))
    assert not _is_02_net(u[sid % 4 == 0], 6)


@pytest.mark.parametrize("spp", [16, 12, 7, 1])
def test_stratified_has_one_sample_per_stratum(spp):
    n_pix = 16
    s, sid = lanes(n_pix, spp, "stratified", seed=2)
    nx, ny = grid(spp)
    assert nx * ny == spp
    u1 = s.next_1d(len(sid), "roulette", Slot.of(sid, 1))
    u2 = s.next_2d(len(sid), "camera", Slot.camera(len(sid)))
    for p in range(n_pix):
        sel = sid % n_pix == p
        assert sorted((u1[sel] * spp).long().tolist()) == list(range(spp))
        cells = (u2[sel, 0] * nx).long() * ny + (u2[sel, 1] * ny).long()
        assert sorted(cells.tolist()) == list(range(spp))


# -- 3. uniform, and independent across dimensions -----------------------------------------------
def _chi2_uniform(cells, k):
    counts = torch.bincount(cells, minlength=k).double()
    e = counts.sum() / k
    return float(((counts - e) ** 2 / e).sum())


def _chi2_critical(df, alpha):
    # Wilson-Hilferty approximation of the chi-square quantile
    z = {0.01: 2.326, 0.001: 3.090}.get(alpha) or 2.326
    return df * (1 - 2 / (9 * df) + z * math.sqrt(2 / (9 * df))) ** 3


PAIRS = [(("camera", 0, 0), ("light_point", 0, 0)), (("light_choice", 0, 0), ("lobe", 0, 0)),
         (("light_point", 0, 1), ("direction", 0, 1)), (("roulette", 3, 0), ("direction", 3, 0)),
         (("light_point", 0, 0), ("light_point", 0, 1)), (("direction", 1, 0), ("direction", 2, 0))]


@pytest.mark.parametrize("name", ["independent", "stratified", "sobol"])
def test_uniform_and_independent_across_dimensions(name):
    """χ² on 16 × 16 cells of each pair of coordinates from different dimensions (and copies and
    depths), over 1024 pixels × 16 samples; Šidák-corrected over the pairs."""
    s, sid = lanes(1024, 16, name, seed=7)
    n = len(sid)
    alpha = 1 - (1 - ALPHA) ** (1 / len(PAIRS))
    crit = _chi2_critical(255, 0.001 if alpha < 0.005 else 0.01)
    for (pa, da, ca), (pb, db, cb) in PAIRS:
        ua = s.next_2d(n, pa, Slot.of(sid, da, torch.full_like(sid, ca))) if B.PURPOSES.get(pa, (0, 2))[1] == 2 \
            else s.next_1d(n, pa, Slot.of(sid, da, torch.full_like(sid, ca)))[:, None]
        ub = s.next_2d(n, pb, Slot.of(sid, db, torch.full_like(sid, cb))) if B.PURPOSES.get(pb, (0, 2))[1] == 2 \
            else s.next_1d(n, pb, Slot.of(sid, db, torch.full_like(sid, cb)))[:, None]
        assert float(ua.min()) >= 0 and float(ua.max()) < 1
        cells = (ua[:, 0] * 16).long() * 16 + (ub[:, -1] * 16).long()
        assert _chi2_uniform(cells, 256) < crit, (name, pa, pb)


def test_dimension_independence_catches_shared_seeds(monkeypatch):
    """Mutation: a Sobol sampler whose scramble ignores the dimension fails the pair test."""
    monkeypatch.setattr(S.SobolSampler, "_seed", lambda self, dim, at: B.hash32(self.base[at.lane]))
    s, sid = lanes(1024, 16, "sobol", seed=7)
    ua = s.next_2d(len(sid), "light_point", Slot.of(sid, 0))
    ub = s.next_2d(len(sid), "direction", Slot.of(sid, 0))
    cells = (ua[:, 0] * 16).long() * 16 + (ub[:, 0] * 16).long()
    assert _chi2_uniform(cells, 256) > _chi2_critical(255, 0.01)


@pytest.mark.parametrize("name", ["stratified", "sobol"])
def test_pixels_get_decorrelated_sequences(name):
    s, sid = lanes(256, 64, name, seed=1)
    u = s.next_2d(len(sid), "light_point", Slot.of(sid, 0))[:, 0].view(64, 256).T  # (pixel, j)
    a, b = u[0::2], u[1::2]
    a, b = a - a.mean(1, keepdim=True), b - b.mean(1, keepdim=True)
    corr = (a * b).sum(1) / (a.norm(dim=1) * b.norm(dim=1))
    assert not any(torch.equal(u[i], u[i + 1]) for i in range(0, 256, 2))
    assert float(corr.abs().mean()) < 0.2  # ~0.1 for unrelated 64-point sets, 1 for copies


def test_values_depend_on_the_sample_not_the_batch():
    s1, sid = lanes(64, 16, "sobol", seed=4)
    u1 = s1.next_2d(len(sid), "direction", Slot.of(sid, 2))
    perm = torch.randperm(len(sid))
    s2 = make_sampler("sobol", seed=4).start((sid % 64)[perm], (sid // 64)[perm], 16)
    u2 = s2.next_2d(len(sid), "direction", Slot.of(torch.arange(len(sid)), 2))
    assert torch.equal(u1[perm], u2)
    s3 = make_sampler("sobol", seed=5).start(sid % 64, sid // 64, 16)
    assert not torch.equal(u1, s3.next_2d(len(sid), "direction", Slot.of(sid, 2)))


# -- 4. convergence on a smooth integrand --------------------------------------------------------
def _mse_slope(name, ladder=(4, 16, 64, 256), n_pix=1024):
    scene, _ = light_over_plane("rect")
    x = [0.1, 0.3, 0.0]
    poly = torch.tensor([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * torch.tensor([0.8, 0.5]) + torch.tensor([0.2, -0.1])
    expected = R / math.pi * polygon_irradiance(x, [0, 0, 1], torch.cat([poly, torch.ones(4, 1)], -1), Le=2.0)
    wo = torch.tensor([[0.3, 0.0, 1.0]]) / math.sqrt(1.09)
    logs = []
    for spp in ladder:
        s, sid = lanes(n_pix, spp, name, seed=5)
        n = len(sid)
        sp = replace(shading_points(scene, points_on_plane(x, count=n), wo.expand(n, 3)), slot=Slot.of(sid, 0))
        L = estimate_direct(scene, sp, s, "light_area")[:, 0].double()
        est = torch.zeros(n_pix, dtype=torch.float64).index_add_(0, sid % n_pix, L) / spp
        logs.append(math.log(float(((est - expected) ** 2).mean())))
    X = torch.tensor([math.log(v) for v in ladder], dtype=torch.float64)
    Y = torch.tensor(logs, dtype=torch.float64)
    return float(((X - X.mean()) * (Y - Y.mean())).sum() / ((X - X.mean()) ** 2).sum())


def test_mse_slopes_on_a_rectangle_light():
    """Light sampling of a rectangle light over a plane (analytic irradiance): the independent
    sampler's MSE falls as spp^-1, Owen-scrambled Sobol's much faster (measured -2.5)."""
    assert abs(_mse_slope("independent") + 1) < 0.1
    assert _mse_slope("sobol") < -1.3
    assert _mse_slope("stratified") < -1.3


# -- 5. the render contract ----------------------------------------------------------------------
@pytest.mark.parametrize("name", ["stratified", "sobol"])
def test_same_image_for_every_chunking(name):
    scene = cornell(8)
    integ = {"type": "path", "max_depth": 4, "estimator": "mis_power"}
    a = render(scene, integ, spp=16, seed=3, chunk_size=1 << 16, sampler=name).image
    b = render(scene, integ, spp=16, seed=3, chunk_size=100, sampler=name).image
    assert torch.allclose(a, b, rtol=1e-5, atol=1e-7)


def test_every_builtin_integrator_draws_inside_the_pattern():
    scene = cornell(4)
    for integ in ({"type": "path", "max_depth": 5, "estimator": "mis_onesample", "rr": "albedo", "rr_depth": 1},
                  {"type": "direct", "estimator": {"preset": "mis", "n_light": 2, "n_dir": 2}},
                  {"type": "distribution", "branching": 2, "max_depth": 2, "estimator": "mis_power"}):
        r = render(scene, integ, spp=4, seed=0, sampler="sobol")
        assert r.sampler == {"type": "sobol", "unslotted": 0}, integ


def test_unslotted_draws_are_counted():
    scene, _ = light_over_plane("rect")
    sp = shading_points(scene, points_on_plane([0.0, 0.0, 0.0], count=32), torch.tensor([[0.0, 0.0, 1.0]]).expand(32, 3))
    s, _ = lanes(32, 1, "sobol")
    estimate_direct(scene, sp, s, "light_area")  # research code without slots
    assert s.unslotted == 64  # light choice + light point


def test_registry_and_bad_names():
    assert {"independent", "stratified", "sobol"} <= set(SAMPLERS.names())
    from mcrender.errors import ConfigError
    with pytest.raises(ConfigError, match="unknown sampler 'halton2'"):
        make_sampler("halton2")
    with pytest.raises(ConfigError, match="has no parameter"):
        make_sampler({"type": "sobol", "scramble": "none"})


def test_scene_yaml_sampler_field(tmp_path):
    from mcrender.errors import ConfigError
    from mcrender.scene import load_scene
    src = open("configs/scenes/cornell_box.yaml").read()
    good = tmp_path / "good.yaml"
    good.write_text(src + "\nsampler: sobol\n")
    scene = load_scene(good)
    assert scene.sampler == {"type": "sobol"} and scene.summary()["sampler"] == {"type": "sobol"}
    bad = tmp_path / "bad.yaml"
    bad.write_text(src + "\nsampler: halton9\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*sampler.*unknown sampler 'halton9'"):
        load_scene(bad)


@pytest.mark.parametrize("name", ["stratified", "sobol"])
def test_cornell_direct_unbiased_and_better_than_independent(name):
    """Direct lighting (MIS) of the Cornell box, 64 spp, 16 seeds: the mean over seeds of each
    quadrant (per channel) against a 2048-spp independent reference, a t-test with the spread
    over seeds (Šidák over the 12 tests); and the MSE (reference noise taken out) at most 0.8×
    the independent sampler's (measured: 0.07× for Sobol, 0.14× stratified at 64×64)."""
    scene = cornell(16)
    integ = {"type": "direct", "estimator": "mis_power"}
    ref = render(scene, integ, spp=2048, seed=100)
    noise = float(ref.variance_of_mean().double().mean())
    quad = lambda x: x.double().reshape(2, 8, 2, 8, 3).mean((1, 3))  # noqa: E731
    imgs = {s: [render(scene, integ, spp=64, seed=k, sampler=s, moments=False).image for k in range(16)]
            for s in (name, "independent")}
    q = torch.stack([quad(x) for x in imgs[name]])                  # (seeds, 2, 2, 3)
    var = q.var(0) / q.shape[0] + quad(ref.variance_of_mean()) / 64
    t = (q.mean(0) - quad(ref.image)) / var.sqrt()
    assert float(t.abs().max()) < 5.0, t  # t(15) at the Šidák level 0.01/12 two-sided: ~4.1
    mse = {s: sum(float(((x.double() - ref.image.double()) ** 2).mean()) for x in v) / 16 - noise
           for s, v in imgs.items()}
    assert mse[name] <= 0.8 * mse["independent"], mse

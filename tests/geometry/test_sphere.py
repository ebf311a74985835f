"""Analytic spheres: intersection (near, far, inside, far from the origin), cone sampling (χ²
against its pdf, tiny and large spheres), irradiance from a sphere light against the closed
form for cone and area sampling, MIS consistency, a furnace inside a sphere, one-sidedness."""
import math

import pytest
import torch

from mcrender.bsdf import Lambertian
from mcrender.camera import PerspectiveCamera, look_at
from mcrender.geometry import sphere_native
from mcrender.geometry.sphere import (
    AnalyticSphere,
    SphereSet,
    pdf_sphere,
    sample_sphere,
)
from mcrender.render import render
from mcrender.scene import Scene, Shape
from mcrender.scene.shapes import rectangle
from mcrender.scene.transform import rotate, scale, translate
from mcrender.testing import chi2_sphere_test
from mcrender.types import Rays


def _set(c, r, flip=False):
    return SphereSet([AnalyticSphere(torch.tensor(c, dtype=torch.float64), r, flip)], [0], 0, "cpu")


def test_intersection_distances():
    s = _set([0.0, 0.0, 0.0], 1.0)
    o = torch.tensor([[0.0, 0.0, -5.0], [0.0, 0.0, 0.0], [0.0, 0.999, -5.0], [0.0, 1.001, -5.0]])
    d = torch.tensor([[0.0, 0.0, 1.0]]).expand(4, 3)
    t, k = s.intersect(Rays.make(o, d), torch.full((4,), math.inf))
    assert torch.allclose(t[:2], torch.tensor([4.0, 1.0])), t  # from inside: the far root
    assert abs(float(t[2]) - (5 - math.sqrt(1 - 0.999 ** 2))) < 1e-5 and int(k[3]) == -1
    # a unit sphere 1e5 away seen from 1e5 + 10: the hit is within float32 rounding of the surface
    far = _set([1e5, 0.0, 0.0], 1.0)
    rays = Rays.make(torch.tensor([[1e5 + 10.0, 0.3, 0.0]]), torch.tensor([[-1.0, 0.0, 0.0]]))
    t, k = far.intersect(rays, torch.full((1,), math.inf))
    assert abs(float(t[0]) - (10 - math.sqrt(1 - 0.09))) < 2e-3


@pytest.mark.parametrize("path", ["native", "dense", "pairs"])
def test_nearest_of_many_spheres_per_pair_and_for_all_pairs(monkeypatch, path):
    """Twelve overlapping spheres against rays with tmin / tmax windows: the closest hit and its
    sphere equal the nearest valid root over every sphere (brute force, float64), in the native
    loop and in both torch paths: where every pair is solved (dense) and where only the pairs
    that can meet are, then reduced per ray (pairs)."""
    if path == "native":
        assert sphere_native.load() is not None, sphere_native.reason()
    else:
        monkeypatch.setattr(sphere_native, "usable", lambda o: False)
        monkeypatch.setattr(SphereSet, "DENSE", 0.0 if path == "dense" else 1.0)
    spread = 0.1
    g = torch.Generator().manual_seed(11)
    cs = torch.rand(12, 3, generator=g, dtype=torch.float64) * 2 - 1
    rs = (torch.rand(12, generator=g, dtype=torch.float64) * 0.3 + 0.05).tolist()
    S = SphereSet([AnalyticSphere(c, r) for c, r in zip(cs, rs)], list(range(12)), 0, "cpu")
    n = 4000
    o = torch.randn(n, 3, generator=g) * 3
    aim = cs[torch.randint(0, 12, (n,), generator=g)].float() + spread * torch.randn(n, 3, generator=g)
    d = torch.nn.functional.normalize(aim - o, dim=-1)
    rays = Rays.make(o, d)
    rays = Rays(rays.o, rays.d, torch.rand(n, generator=g) * 2, rays.tmax)
    tmax = torch.where(torch.rand(n, generator=g) < 0.3, torch.rand(n, generator=g) * 6, torch.full((n,), math.inf))
    assert 0 < int(S._near(rays.o, rays.d, 0, 12).sum()) < n * 12
    t, k = S.intersect(rays, tmax)
    lo, hi = S._roots(rays.o, rays.d, 0, 12)
    ref = S._first(lo, hi, rays.tmin.double()[:, None], torch.minimum(rays.tmax, tmax).double()[:, None])
    tref, kref = ref.min(1)
    hit = torch.isfinite(tref)
    assert hit.float().mean() > 0.2
    assert torch.equal(k, torch.where(hit, kref, torch.full_like(kref, -1)))
    assert torch.equal(t, tref.float())


@pytest.mark.parametrize("dist", [1.0, 1e2, 1e4])
def test_the_float32_bound_keeps_grazing_rays(dist):
    """Rays passing the centre of a sphere of radius 0.01 at 0.9999 r, from `dist` radii away
    in random directions, are kept by the float32 pre-test, and every ray the float64 roots hit is
    (the float32 rays' own rounding makes some miss from far away); rays passing at 3 r are
    dropped where the bound's slack (~1e-3 of the distance) is below 2 r."""
    g = torch.Generator().manual_seed(2)
    r = 0.01
    S = SphereSet([AnalyticSphere(torch.tensor([0.2, -0.1, 0.3], dtype=torch.float64), r)], [0], 0, "cpu")
    c = torch.tensor([0.2, -0.1, 0.3], dtype=torch.float64)
    a = torch.nn.functional.normalize(torch.randn(500, 3, generator=g, dtype=torch.float64), dim=-1)
    side = torch.nn.functional.normalize(torch.linalg.cross(a, torch.randn(500, 3, generator=g, dtype=torch.float64)),
                                         dim=-1)
    for f, kept in ((0.9999, True), (3.0, None)):
        o = c + dist * r * a + f * r * side  # passes the centre at f r, along -a
        rays = Rays.make(o.float(), (-a).float())
        near = S._near(rays.o, rays.d, 0, 1)[:, 0]
        lo, hi = S._roots(rays.o, rays.d, 0, 1)  # (float64 roots of the float32 rays: the reference)
        hit = torch.isfinite(S._first(lo, hi, rays.tmin.double()[:, None], rays.tmax.double()[:, None]))[:, 0]
        assert torch.equal(S.intersect(rays, torch.full((500,), math.inf))[1] == 0, hit)
        assert near[hit].all()
        if kept:
            assert near.all() and hit.float().mean() > 0.5
        elif 1e-3 * dist * r < 2 * r:  # (the bound's slack: ~1e-3 of the distance, from the cancellation
            assert not near.any() and not hit.any()  # in |oc|² - (oc·d)²; farther, more pairs are solved)


@pytest.mark.parametrize("r,d", [(0.5, 2.0), (0.999, 1.0)])
def test_cone_sampling_matches_its_pdf(r, d):
    """Directions uniform in the subtended cone (χ² on a cap around it) for a large, a tiny and
    an almost touching sphere; every sample lands on the sphere's visible side."""
    c = torch.tensor([[0.0, 0.0, d]])
    n = 300_000
    x = torch.zeros(n, 3)

    def sample(m):
        s = sample_sphere(x[:m], c.expand(m, 3), torch.full((m,), r, dtype=torch.float64), torch.zeros(m, dtype=torch.bool),
                          torch.ones(m, 3), torch.ones(m), torch.rand(m, 2), "solid_angle")
        return s["wi"], s["pdf"] > 0

    def pdf(w):
        m = w.shape[0]
        # the point where w meets the sphere (for the pdf's normal); misses have pdf 0
        oc = -c.expand(m, 3).double()
        b = -(oc * w.double()).sum(-1)
        disc = b * b - ((oc * oc).sum(-1) - r * r)
        t = b - disc.clamp_min(0).sqrt()
        y = (w.double() * t[:, None]).float()
        nrm = (y.double() - c.double()) / r
        p = pdf_sphere(torch.zeros(m, 3), y, nrm.float(), c.expand(m, 3), torch.full((m,), r, dtype=torch.float64),
                       torch.ones(m), "solid_angle")
        return torch.where(disc > 0, p, torch.zeros_like(p))
    sin_max = r / d
    theta_max = math.asin(min(sin_max, 1.0))
    res = chi2_sphere_test(sample, pdf, n=n, res_theta=16, res_phi=32, axis=[0, 0, 1],
                           theta_max=theta_max * (1 + 1e-9), n_tests=3)  # the cap: the cone itself
    assert res.passed, str(res)
    s = sample_sphere(x, c.expand(n, 3), torch.full((n,), r, dtype=torch.float64), torch.zeros(n, dtype=torch.bool),
                      torch.ones(n, 3), torch.ones(n), torch.rand(n, 2), "solid_angle")
    assert (s["pdf"] > 0).all()  # the visible cap: no sample wasted on the back


def test_cone_sampling_of_a_tiny_sphere():
    """r / d = 1e-4: the cone is narrower than float32 resolves cos θ, so the test reads the
    directions' transverse components instead: sin² θ / sin² θmax is uniform on [0, 1] (to
    O(θmax²)) and φ uniform (Kolmogorov–Smirnov); every sample hits the sphere."""
    from scipy import stats
    r, d, n = 1e-3, 10.0, 200_000
    s = sample_sphere(torch.zeros(n, 3), torch.tensor([[0.0, 0.0, d]]).expand(n, 3),
                      torch.full((n,), r, dtype=torch.float64), torch.zeros(n, dtype=torch.bool), torch.ones(n, 3),
                      torch.ones(n), torch.rand(n, 2, generator=torch.Generator().manual_seed(3)), "solid_angle")
    w = s["wi"].double()
    q = (w[:, 0] ** 2 + w[:, 1] ** 2) / (r / d) ** 2
    assert stats.kstest(q.numpy(), "uniform").pvalue > 1e-3 and float(q.max()) <= 1 + 1e-3
    phi = (torch.atan2(w[:, 1], w[:, 0]) / (2 * math.pi) + 0.5).numpy()
    assert stats.kstest(phi, "uniform").pvalue > 1e-3
    assert (s["pdf"] > 0).all() and torch.allclose(
        s["pdf"].double(), torch.full((n,), (1 + math.sqrt(1 - 1e-8)) / (2 * math.pi * 1e-8), dtype=torch.float64), rtol=1e-5)
    # the light points lie on the sphere
    assert ((s["p"].double() - torch.tensor([0.0, 0.0, d], dtype=torch.float64)).norm(dim=-1) - r).abs().max() < 1e-5


def _lit_point_scene(r, d, L=5.0):
    """A diffuse patch at the origin facing +z, a sphere light of radius r at height d."""
    cam = PerspectiveCamera(look_at([0, -0.5, 0.5], [0, 0, 0], [0, 0, 1]), 1.0, "x", 2, 2)
    floor = Shape("floor", rectangle().transformed(scale(0.05)), "m")
    light = Shape("light", AnalyticSphere(torch.tensor([0.0, 0.0, d], dtype=torch.float64), r), "m",
                  torch.full((3,), L))
    return Scene([floor, light], {"m": Lambertian(1.0)}, cam)


@pytest.mark.parametrize("r,d", [(0.3, 1.0), (0.002, 1.0)])
def test_irradiance_from_a_sphere_light(r, d):
    """Radiance of a white diffuse point under a sphere light: L sin² θmax (E = π L sin² θmax),
    by cone sampling and by area sampling (z-tests); the cone wastes no samples, so its variance
    is lower."""
    sc = _lit_point_scene(r, d)
    want = 5.0 * (r / d) ** 2
    var = {}
    for mode in ("solid_angle", "area"):
        res = render(sc, {"type": "direct", "estimator": {"direction": None, "light": mode, "heuristic": None}},
                     spp=4096, seed=1)
        m = float(res.image.double().mean())
        se = math.sqrt(float(res.variance_of_mean().double().mean()) / 4)
        # (+ 1e-4 of the value: the patch points the camera sees lie up to 0.006 off the axis)
        assert abs(m - want) < 4 * se + 1e-4 * want, (mode, m, want, se)
        var[mode] = float(res.variance_of_mean().double().mean())
    assert var["solid_angle"] < 0.5 * var["area"], var


def test_mis_with_a_sphere_light_agrees_with_bsdf_sampling():
    sc = _lit_point_scene(0.3, 1.0)
    want = 5.0 * 0.09
    for est in ("mis", "mis_power", "bsdf"):
        res = render(sc, {"type": "direct", "estimator": est}, spp=8192, seed=2)
        m = float(res.image.double().mean())
        se = math.sqrt(float(res.variance_of_mean().double().mean()) / 4)
        assert abs(m - want) < 4 * se, (est, m, want, se)


def test_furnace_inside_a_sphere():
    """Inside a sphere (normals inwards) that emits Le and reflects with albedo a: L = Le / (1 - a)
    for every path, with spawned rays leaving the analytic surface robustly; far from the origin too."""
    for c in ([0.0, 0.0, 0.0], [3e4, -2e4, 1e4]):
        ball = AnalyticSphere(torch.tensor(c, dtype=torch.float64), 1.0, flip=True)
        cam = PerspectiveCamera(look_at(torch.tensor(c) + 0.1, torch.tensor(c) + torch.tensor([1.0, 0.5, 0.2]),
                                        [0, 1, 0]), 60.0, "x", 4, 4)
        sc = Scene([Shape("ball", ball, "w", torch.ones(3))], {"w": Lambertian(0.6)}, cam)
        res = render(sc, {"type": "path", "estimator": "mis", "max_depth": -1, "rr_depth": 2}, spp=256, seed=3)
        m = float(res.image.double().mean())
        se = math.sqrt(float(res.variance_of_mean().double().mean()) / 16)
        assert abs(m - 2.5) < 4.5 * se + 1e-3, (c, m, se)
        assert res.invalid == 0


def test_sphere_emits_on_its_normal_side_and_takes_similarities_only():
    sc = _lit_point_scene(0.3, 1.0)
    sc.shapes[1].mesh = sc.shapes[1].mesh.flipped()  # emits inwards: nothing reaches the floor
    sc.prepare(force=True)
    res = render(sc, {"type": "direct", "estimator": "mis"}, spp=64, seed=1)
    assert float(res.image.abs().max()) == 0.0
    s = AnalyticSphere(torch.zeros(3, dtype=torch.float64), 1.0)
    t = s.transformed(translate([1, 2, 3]) @ rotate([0, 1, 0], 30) @ scale(2.0))
    assert t.radius == pytest.approx(2.0) and torch.allclose(t.center, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    from mcrender.errors import ParameterError
    with pytest.raises(ParameterError, match="uniform scaling"):
        s.transformed(scale([1.0, 2.0, 1.0]))


def _awkward_rays(n: int, seed: int):
    """Spheres (two of them equal: ties) and rays aimed near them, with NaN and infinite
    origins, empty and negative intervals, origins inside spheres and on their surfaces."""
    g = torch.Generator().manual_seed(seed)
    cs = torch.rand(6, 3, generator=g, dtype=torch.float64) * 4 - 2
    cs[5] = cs[4]
    rs = [0.01, 0.1, 0.5, 1.0, 0.3, 0.3]
    S = SphereSet([AnalyticSphere(c, r) for c, r in zip(cs, rs)], list(range(6)), 7, "cpu")  # (after 7 triangles)
    o = torch.randn(n, 3, generator=g) * 4
    inside = torch.arange(n) % 17 == 0
    o[inside] = S.center[2] + 0.2 * torch.randn(int(inside.sum()), 3, generator=g)
    surf = torch.arange(n) % 23 == 0
    o[surf] = S.center[3] + torch.nn.functional.normalize(torch.randn(int(surf.sum()), 3, generator=g), dim=-1)
    aim = S.center[torch.randint(0, 6, (n,), generator=g)] + 0.3 * torch.randn(n, 3, generator=g)
    d = torch.nn.functional.normalize(aim - o, dim=-1)
    o[:3], o[3] = math.nan, math.inf
    tmin = torch.where(torch.rand(n, generator=g) < 0.1, -torch.rand(n, generator=g), torch.rand(n, generator=g))
    tmax = torch.where(torch.rand(n, generator=g) < 0.3, torch.rand(n, generator=g) * 6 - 0.5,
                       torch.full((n,), math.inf))
    tmax[4:8] = -1.0
    return S, Rays(o, d, tmin, tmax), torch.where(torch.rand(n, generator=g) < 0.4,
                                                   torch.rand(n, generator=g) * 8, torch.full((n,), math.inf))


def check_native_spheres(seed: int = 3):
    """The native loop's nearest hits (t, k) and occlusion equal the torch paths' bit for bit
    (the same float64 operations), ties at the lowest index, on awkward rays."""
    S, rays, tri_t = _awkward_rays(6000, seed)
    t, k = S.intersect(rays, tri_t)
    occ = S.occluded(rays)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sphere_native, "usable", lambda o: False)
        for dense in (0.0, 1.0):
            mp.setattr(SphereSet, "DENSE", dense)
            t0, k0 = S.intersect(rays, tri_t)
            assert torch.equal(k, k0) and torch.equal(t, t0), (dense, int((k != k0).sum()))
            assert torch.equal(occ, S.occluded(rays))
    lo, hi = S._roots(rays.o, rays.d, 0, S.n)  # (every pair, as the fused stage solves them)
    ref = S._first(lo, hi, rays.tmin.double()[:, None], torch.minimum(rays.tmax, tri_t).double()[:, None])
    tref, kref = ref.min(1)
    assert torch.equal(k, torch.where(torch.isfinite(tref), kref, torch.full_like(kref, -1)))
    hit = k >= 0
    assert 0.2 < hit.float().mean() < 0.9 and bool((k == 4).any()) and not bool((k == 5).any())  # (ties: 4)
    assert not bool(hit[:8].any()) and 0 < int(occ.sum()) < len(occ)
    # merged with the triangle hits, and occlusion or-ed with the triangles', one pass each: the
    # values of the torch.where's and | they replace (SceneGeometry._nearer_spheres, occluded)
    g = torch.Generator().manual_seed(seed + 1)
    n = len(tri_t)
    prim = torch.where(torch.isfinite(tri_t), torch.randint(0, 50, (n,), generator=g), torch.full((n,), -1))
    hu, hv = torch.rand(n, generator=g), torch.rand(n, generator=g)
    mt, mprim, mu, mv = S.merged_native(rays, tri_t, prim, hu, hv)
    assert torch.equal(mt, torch.where(hit, t, tri_t)) and torch.equal(mprim, torch.where(hit, k + S.offset, prim))
    assert torch.equal(mu, torch.where(hit, 0.0, hu)) and torch.equal(mv, torch.where(hit, 0.0, hv))
    tri_occ = torch.rand(n, generator=g) < 0.3
    assert torch.equal(S.occluded_or(rays, tri_occ), tri_occ | occ)


def test_the_native_sphere_loop_equals_the_torch_paths():
    assert sphere_native.load() is not None, sphere_native.reason()
    check_native_spheres()


def test_the_native_sphere_loop_is_thread_independent_and_catches_a_mutant(monkeypatch):
    """1 and 2 threads give the same bits; a 1% error in the loop's radius (r² taken 2% larger
    in the near root), the merge without the spheres' primitive offset and the occlusion that
    drops the triangles' each fail the check; MCRENDER_SPHERES_NATIVE=0 is obeyed."""
    S, rays, tri_t = _awkward_rays(3000, 5)
    n = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = S.intersect(rays, tri_t)
        torch.set_num_threads(2)
        two = S.intersect(rays, tri_t)
    finally:
        torch.set_num_threads(n)
    assert all(torch.equal(a, b) for a, b in zip(one, two))
    for wrong in (("- r * r;", "- 1.02 * r * r;"), ("prim[i] = kbest + sp->offset;", "prim[i] = kbest;"),
                  ("occ_out[i] = occ_in[i] != 0;", "occ_out[i] = 0;")):
        mutant = sphere_native._SOURCE.replace(*wrong)
        assert mutant != sphere_native._SOURCE
        monkeypatch.setattr(sphere_native, "_SOURCE", mutant)
        monkeypatch.setattr(sphere_native, "_state", {})
        with pytest.raises(AssertionError):
            check_native_spheres()
    monkeypatch.setattr(sphere_native, "_state", {})
    monkeypatch.setenv("MCRENDER_SPHERES_NATIVE", "0")
    assert sphere_native.load() is None and not sphere_native.usable(rays.o)
    assert "MCRENDER_SPHERES_NATIVE=0" in sphere_native.reason()
    scene = Scene([Shape("ball", AnalyticSphere(torch.zeros(3, dtype=torch.float64), 1.0), "w")],
                  {"w": Lambertian(0.5)})
    assert scene.summary()["native_loops"]["sphere_queries"] == \
        "torch float64 ops (off (MCRENDER_SPHERES_NATIVE=0))"


def _scene_with_spheres_and(mesh):
    """The awkward spheres of `_awkward_rays` beside a triangle mesh, queried through Embree."""
    from mcrender.geometry import embree_native
    if embree_native.load() is None:
        pytest.skip(f"native Embree loop: {embree_native.reason()}")
    if sphere_native.load() is None:
        pytest.skip(f"native sphere loop: {sphere_native.reason()}")
    S, _, _ = _awkward_rays(8, 3)
    shapes = [Shape("mesh", mesh, "w")] + [Shape(f"ball{i}", AnalyticSphere(c.double(), float(r)), "w")
                                           for i, (c, r) in enumerate(zip(S.center, S.radius))]
    scene = Scene(shapes, {"w": Lambertian(0.5)}, backend="embree")
    scene.prepare()
    return scene


def check_spheres_in_pass(scene, rays, shadow):
    """The spheres queried inside the Embree loop's pass (scene.SPHERES_IN_PASS) give the hits
    and occlusion of their own passes after it, bit for bit, through each of the scene's three
    queries."""
    import mcrender.scene.scene as scene_mod
    out = {}
    for inside in (False, True):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(scene_mod, "SPHERES_IN_PASS", inside)
            assert (scene._spheres_in_pass(rays, shadow) is not None) == inside
            h, occ = scene.intersect_and_occluded(rays, shadow, distances=False)
            out[inside] = (h, occ, scene.intersect(rays, distances=False), scene.occluded(shadow))
    (h0, o0, i0, c0), (h1, o1, i1, c1) = out[False], out[True]
    for a, b in ((h0, h1), (i0, i1)):
        assert all(torch.equal(x.nan_to_num(-7.0), y.nan_to_num(-7.0)) for x, y in
                   zip((a.t, a.prim, a.u, a.v), (b.t, b.prim, b.u, b.v)))
    assert torch.equal(o0, o1) and torch.equal(c0, c1)
    return h1, o1


@pytest.mark.parametrize("mesh", ["few", "many"], ids=["all-pairs", "embree-bvh"])
def test_spheres_in_the_embree_pass_change_nothing(mesh):
    """Rays against triangles (a few: the all-pairs kernel; hundreds: Embree's BVH) and the
    awkward spheres: the one pass equals the three (triangles, then the spheres' merge and
    occlusion), on one and two threads (two: tasks of GRAIN rays, the batch being above
    PARALLEL_MIN_RAYS); spheres and triangles both win some rays."""
    from mcrender.geometry import embree_native
    from mcrender.scene.shapes import sphere as sphere_mesh
    m = rectangle().transformed(scale(3.0)) if mesh == "few" else sphere_mesh(3, (0.5, -0.3, 0.2), 1.2)
    scene = _scene_with_spheres_and(m)
    assert scene.intersector._native.all_pairs == (mesh == "few")
    _, rays, _ = _awkward_rays(embree_native.PARALLEL_MIN_RAYS + 5000, 11)
    _, shadow, _ = _awkward_rays(embree_native.PARALLEL_MIN_RAYS + 3000, 12)
    shadow = Rays(shadow.o, shadow.d, shadow.tmin, torch.where(torch.isinf(shadow.tmax), 5.0, shadow.tmax))
    n = torch.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            h, occ = check_spheres_in_pass(scene, rays, shadow)
    finally:
        torch.set_num_threads(n)
    F = scene.spheres.offset
    assert 0.05 < float((h.prim >= F).float().mean()) < 0.9 and 0.02 < float(((h.prim >= 0) & (h.prim < F)).float().mean())
    assert 0 < int(occ.sum()) < len(occ)


def test_spheres_in_the_embree_pass_catch_a_mutant(monkeypatch):
    """Each of three 1% errors in the folded pass fails the check: the sphere's primitive
    offset dropped, the triangle hit not ending the spheres' interval, a blocked shadow ray
    asked again and marked free."""
    from mcrender.geometry import embree_native
    scene = _scene_with_spheres_and(rectangle().transformed(scale(3.0)))
    _, rays, _ = _awkward_rays(4000, 13)
    _, shadow, _ = _awkward_rays(4000, 14)
    check_spheres_in_pass(scene, rays, shadow)
    src = embree_native._SOURCE
    for wrong in (("prim[i] = kbest + sp->offset;", "prim[i] = kbest;"),
                  ("const float lim = (a != a || h != h) ? NAN : (a < h ? a : h);", "const float lim = a;"),
                  ("    if (occ[i]) continue;\n    int64_t k;", "    int64_t k;")):
        mutant = src.replace(*wrong)
        assert mutant != src, wrong
        monkeypatch.setattr(embree_native, "_SOURCE", mutant)
        monkeypatch.setattr(embree_native, "_state", {})
        mut = _scene_with_spheres_and(rectangle().transformed(scale(3.0)))
        with pytest.raises(AssertionError):
            check_spheres_in_pass(mut, rays, shadow)

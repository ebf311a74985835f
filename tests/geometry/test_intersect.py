import math

import pytest
import torch
import trimesh

from mcrender.geometry import embree
from mcrender.geometry.bruteforce import BruteForce
from mcrender.geometry.bvh import TorchBVH
from mcrender.geometry.interaction import spawn_ray, surface_interaction
from mcrender.geometry.intersector import make_intersector
from mcrender.geometry.mesh import Mesh, TriangleSoup
from mcrender.types import Rays


def unit(x):
    return x / x.norm(dim=-1, keepdim=True)


def soup_of(mesh):
    v = torch.tensor(mesh.vertices, dtype=torch.float32)
    f = torch.tensor(mesh.faces, dtype=torch.long)
    return TriangleSoup.from_meshes([Mesh(v, f)])


def random_triangles(F, spread=2.0):
    c = torch.rand(F, 3) * spread - spread / 2
    return c + 0.3 * torch.randn(F, 3), c + 0.3 * torch.randn(F, 3), c + 0.3 * torch.randn(F, 3)


def random_rays(N, scale=2.0):
    o = torch.randn(N, 3) * scale
    target = torch.rand(N, 3) - 0.5
    return Rays.make(o, unit(target - o))


TRAVERSALS = ("stack", "threaded")


def bvhs(v0, v1, v2):
    """The torch BVH with each of its traversals (run eagerly here; compiled in one test)."""
    return tuple(TorchBVH(v0, v1, v2, traversal=t) for t in TRAVERSALS)


# tests that compile the BVH traversal: one parallel worker runs them all (the graphs are compiled
# once per process), early (slow)
COMPILED_BVH = [pytest.mark.slow, pytest.mark.xdist_group("compiled_bvh")]


def compiles_the_bvh(test):
    for mark in COMPILED_BVH:
        test = mark(test)
    return test


def compiled_bvh(v0, v1, v2):
    """TorchBVH(compile=True), or a skip where inductor has no C++ toolchain."""
    pytest.importorskip("torch._inductor")
    bvh = TorchBVH(v0, v1, v2, compile=True)
    try:
        bvh.intersect(random_rays(8))
    except Exception as exc:
        pytest.skip(f"torch.compile unavailable: {type(exc).__name__}")
    return bvh


def assert_same_hits(a, b, atol=1e-4):
    assert torch.equal(a.valid, b.valid)
    m = a.valid
    assert torch.allclose(a.t[m], b.t[m], atol=atol, rtol=1e-4)
    same = a.prim[m] == b.prim[m]
    # different prims only on exact ties (shared edges at equal t)
    assert same.float().mean() > 0.999
    assert torch.allclose(a.u[m][same], b.u[m][same], atol=1e-3)
    assert torch.allclose(a.v[m][same], b.v[m][same], atol=1e-3)


@pytest.mark.parametrize("traversal", TRAVERSALS)
@pytest.mark.parametrize("F", [1, 7, 300, 3000])
def test_bvh_matches_bruteforce_random(F, traversal):
    v0, v1, v2 = random_triangles(F)
    rays = random_rays(4000)
    bf, bvh = BruteForce(v0, v1, v2), TorchBVH(v0, v1, v2, traversal=traversal)
    hb, ht = bf.intersect(rays), bvh.intersect(rays)
    assert ht.valid.any()
    assert_same_hits(hb, ht)
    assert torch.equal(bf.occluded(rays), bvh.occluded(rays))


def test_tmax_and_tmin_respected():
    v0, v1, v2 = random_triangles(500)
    rays = random_rays(3000)
    full = BruteForce(v0, v1, v2).intersect(rays)
    cut = Rays(rays.o, rays.d, torch.zeros(3000), torch.full((3000,), 2.0))
    for be in (BruteForce(v0, v1, v2), *bvhs(v0, v1, v2)):
        h = be.intersect(cut)
        assert torch.equal(h.valid, full.valid & (full.t <= 2.0))
        occ = be.occluded(cut)
        assert torch.equal(occ, h.valid)
    late = Rays(rays.o, rays.d, torch.full((3000,), 2.0), torch.full((3000,), math.inf))
    hb = BruteForce(v0, v1, v2).intersect(late)
    for bvh in bvhs(v0, v1, v2):
        ht = bvh.intersect(late)
        assert_same_hits(hb, ht)
        assert (ht.t[ht.valid] >= 2.0).all()


@pytest.mark.parametrize("traversal", TRAVERSALS)
def test_rays_starting_on_surfaces_agree(traversal):
    mesh = trimesh.creation.icosphere(3)
    soup = soup_of(mesh)
    bf, bvh = BruteForce(soup.v0, soup.v1, soup.v2), TorchBVH(soup.v0, soup.v1, soup.v2, traversal=traversal)
    prim = torch.randint(0, len(soup), (2000,))
    u, v = torch.rand(2000), torch.rand(2000)
    flip = u + v > 1
    u, v = torch.where(flip, 1 - u, u), torch.where(flip, 1 - v, v)
    p = (1 - u - v)[:, None] * soup.v0[prim] + u[:, None] * soup.v1[prim] + v[:, None] * soup.v2[prim]
    rays = Rays.make(p, unit(torch.randn(2000, 3)))
    assert_same_hits(bf.intersect(rays), bvh.intersect(rays))


def test_watertight_edges_and_vertices():
    """Rays aimed exactly at shared vertices and edge midpoints of a closed mesh never miss."""
    mesh = trimesh.creation.icosphere(2)
    soup = soup_of(mesh)
    verts = torch.tensor(mesh.vertices, dtype=torch.float32)
    edges = torch.tensor(mesh.edges_unique, dtype=torch.long)
    targets = torch.cat([verts, 0.5 * (verts[edges[:, 0]] + verts[edges[:, 1]])])
    for o_scale in (0.0, 3.0):  # from inside (centre) and from outside
        o = torch.randn(targets.shape[0], 3) * o_scale if o_scale else torch.zeros_like(targets)
        if o_scale:
            o = unit(o) * o_scale
            # keep targets away from the silhouette, where a grazing ray may rightly miss
            keep = (unit(targets) * unit(o - targets)).sum(-1) > 0.2
            o, t = o[keep], targets[keep]
        else:
            t = targets
        rays = Rays.make(o, unit(t - o))
        for be in (BruteForce(soup.v0, soup.v1, soup.v2), *bvhs(soup.v0, soup.v1, soup.v2)):
            assert be.intersect(rays).valid.all(), be.name
    # axis-aligned rays through a grid of exact edge coordinates of a cube
    cube = trimesh.creation.box()
    soup = soup_of(cube)
    g = torch.tensor([-0.5, 0.0, 0.5])
    xy = torch.cartesian_prod(g, g)
    o = torch.cat([xy, torch.full((9, 1), 3.0)], 1)
    rays = Rays.make(o, torch.tensor([[0.0, 0.0, -1.0]]).expand(9, 3))
    for be in (BruteForce(soup.v0, soup.v1, soup.v2), *bvhs(soup.v0, soup.v1, soup.v2)):
        h = be.intersect(rays)
        assert h.valid.all()
        assert torch.allclose(h.t, torch.full((9,), 2.5))


@pytest.mark.parametrize("traversal", TRAVERSALS + (pytest.param("compiled", marks=COMPILED_BVH),))
@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e2, 1e4])
def test_spawned_rays_do_not_self_intersect(scale, traversal):
    mesh = trimesh.creation.icosphere(3)
    soup = soup_of(mesh)
    soup.v0, soup.v1, soup.v2 = soup.v0 * scale, soup.v1 * scale, soup.v2 * scale
    soup.v0 = soup.v0 + 0.37 * scale  # off-origin
    soup.v1 = soup.v1 + 0.37 * scale
    soup.v2 = soup.v2 + 0.37 * scale
    if traversal == "compiled":
        bvh = compiled_bvh(soup.v0, soup.v1, soup.v2)
    else:
        bvh = TorchBVH(soup.v0, soup.v1, soup.v2, traversal=traversal)
    N = 4000
    o = unit(torch.randn(N, 3)) * 3 * scale + 0.37 * scale
    rays = Rays.make(o, unit(0.37 * scale - o + 0.3 * scale * torch.randn(N, 3)))
    hits = bvh.intersect(rays)
    si = surface_interaction(soup, rays, hits).index(hits.valid)
    n = si.ng
    for side in (1.0, -1.0):  # leave above (reflection) and below (transmission)
        w = unit(torch.randn(len(si), 3))
        w = torch.where(((w * n).sum(-1, keepdim=True) * side) < 0, -w, w)
        h2 = bvh.intersect(spawn_ray(si, w))
        assert not (h2.prim == si.prim).any()
        if side > 0:  # outside a convex closed mesh: nothing left to hit
            assert (~h2.valid).float().mean() > 0.999


def test_degenerate_triangles_and_axis_parallel_rays():
    v0 = torch.tensor([[0.0, 0, 0], [0, 0, 0], [9, -1, 0]])
    v1 = torch.tensor([[1.0, 0, 0], [0, 0, 0], [11, -1, 0]])
    v2 = torch.tensor([[2.0, 0, 0], [0, 0, 0], [10, 1, 0]])  # line, point, proper
    o = torch.tensor([[0.5, 0.0, 1.0], [0.0, 0.0, 1.0], [10.1, 0.1, 1.0], [15.0, 0.0, 0.0]])
    d = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    rays = Rays.make(o, d)
    for be in (BruteForce(v0, v1, v2), *bvhs(v0, v1, v2)):
        h = be.intersect(rays)
        assert h.prim.tolist()[:3] == [-1, -1, 2]
        assert torch.isfinite(h.u).all() and torch.isfinite(h.v).all()
        assert not torch.isnan(h.t).any()


def test_backend_choice(monkeypatch):
    v0, v1, v2 = random_triangles(10)
    with pytest.raises(ValueError, match="traversal"):
        TorchBVH(v0, v1, v2, traversal="wide")
    with pytest.raises(ValueError, match="eagerly"):
        TorchBVH(v0, v1, v2, compile=True, traversal="stack")
    if embree.available():
        assert make_intersector(v0, v1, v2).name == "embree"
    monkeypatch.setattr(embree, "available", lambda: False)
    assert make_intersector(v0, v1, v2).name == "bruteforce"
    v0, v1, v2 = random_triangles(1000)
    assert make_intersector(v0, v1, v2).name == "torch"
    with pytest.raises(ValueError):
        make_intersector(v0, v1, v2, "optix")


@pytest.mark.skipif(not embree.available(), reason="embreex not installed")
def test_embree_agrees_with_torch():
    mesh = trimesh.creation.icosphere(4)
    soup = soup_of(mesh)
    rays = random_rays(20000)
    ht = make_intersector(soup.v0, soup.v1, soup.v2, "torch").intersect(rays)
    he = make_intersector(soup.v0, soup.v1, soup.v2, "embree").intersect(rays)
    assert ht.valid.sum() > 1000
    assert (ht.valid == he.valid).float().mean() > 0.9999
    m = ht.valid & he.valid
    assert torch.allclose(ht.t[m], he.t[m], atol=1e-4)
    assert (ht.prim[m] == he.prim[m]).float().mean() > 0.999
    eb = make_intersector(soup.v0, soup.v1, soup.v2, "embree")
    short = Rays(rays.o, rays.d, torch.full((20000,), 0.5), torch.full((20000,), 2.5))
    assert torch.equal(eb.occluded(short), eb.intersect(short).valid)
    assert (eb.occluded(short) == make_intersector(soup.v0, soup.v1, soup.v2, "torch").occluded(short)).float().mean() > 0.9999


@pytest.mark.skipif(not embree.available(), reason="embreex not installed")
def test_embree_closest_prim_is_the_full_querys_prim():
    """The prim-only closest-hit query (what the integrators ask for) finds the same triangles
    as the full one, rays with a tmin included; a scene with spheres keeps the distances."""
    from mcrender.scene import load_mitsuba
    soup = soup_of(trimesh.creation.icosphere(4))
    eb = make_intersector(soup.v0, soup.v1, soup.v2, "embree")
    rays = random_rays(20000)
    late = Rays(rays.o, rays.d, torch.rand(20000) * 3, torch.full((20000,), float("inf")))
    for r in (rays, late):
        full, prim = eb.intersect(r).prim, eb.closest_prim(r)
        assert prim.dtype == torch.long and torch.equal(full, prim)
    assert (prim >= 0).sum() > 1000 and (prim < 0).sum() > 500
    scene = load_mitsuba("tests/data/cornell_box.xml")
    h = scene.intersect(rays, distances=False)
    assert h.t is None and torch.equal(h.prim, scene.intersect(rays).prim)


@pytest.mark.skipif(not embree.available(), reason="embreex not installed")
def test_embree_native_loop_agrees_with_embreex(monkeypatch):
    """The native query loop (torch buffers, tmin as Embree's tnear) and embreex's `run` find the
    same triangles, distances and barycentrics, and the same occlusion; one combined pass
    (closest + shadow rays) equals the two queries apart, on one thread and split over four."""
    from mcrender.geometry import embree_native
    if embree_native.load() is None:
        pytest.skip(f"native Embree loop: {embree_native.reason()}")
    soup = soup_of(trimesh.creation.icosphere(4))
    nat = embree.EmbreeBackend(soup.v0, soup.v1, soup.v2)
    old = embree.EmbreeBackend(soup.v0, soup.v1, soup.v2, native=False)
    assert nat._native is not None and old._native is None
    assert "native" in nat.describe() and "embreex" in old.describe()
    n = 40000
    torch.manual_seed(3)
    rays = Rays.make(torch.randn(n, 3) * 1.5, unit(torch.randn(n, 3)))  # (inside and out, hits and misses)
    late = Rays(rays.o, rays.d, torch.rand(n) * 2, torch.full((n,), float("inf")))
    for r in (rays, late):
        a, b = nat.intersect(r), old.intersect(r)
        assert (a.prim >= 0).sum() > 2000 and (a.prim < 0).sum() > 2000
        assert (a.prim == b.prim).float().mean() > 0.999  # (embreex shifts the origin to tmin)
        m = (a.prim == b.prim) & (a.prim >= 0)
        assert torch.allclose(a.t[m], b.t[m], atol=1e-4, rtol=1e-5)
        assert torch.allclose(a.u[m], b.u[m], atol=1e-3) and torch.allclose(a.v[m], b.v[m], atol=1e-3)
        assert torch.equal(nat.closest_prim(r), a.prim)
    short = Rays(rays.o, rays.d, torch.full((n,), 0.5), torch.rand(n) * 3 - 0.5)  # (some empty)
    occ = nat.occluded(short)
    assert 1000 < occ.sum() < n - 1000
    assert (occ == old.occluded(short)).float().mean() > 0.999
    loop = embree_native.load()[1]
    # (small tasks: several per thread, a partial last one; the OpenMP pass, then mcrender's pool)
    monkeypatch.setattr(embree_native, "PARALLEL_MIN_RAYS", 1024)
    monkeypatch.setattr(embree_native, "GRAIN", 999)
    for k, openmp in ((1, 1), (4, 1), (2, 1), (4, 0)):
        monkeypatch.setattr(torch, "get_num_threads", lambda k=k: k)
        monkeypatch.setattr(loop, "mc_openmp", lambda openmp=openmp: openmp)
        q = nat._native.queries
        h, o2 = nat.closest_and_occluded(late, short)
        nonempty = int((short.tmax > short.tmin).sum())
        assert nat._native.queries - q == len(late) + nonempty  # (every ray traced once, by one task)
        assert h.t is None and torch.equal(h.prim, nat.intersect(late).prim) and torch.equal(o2, occ)
        h, o2 = nat.closest_and_occluded(late, short, distances=True)
        assert torch.equal(h.t, nat.intersect(late).t) and torch.equal(o2, occ)
        h, o2 = old.closest_and_occluded(late, short)
        assert (h.prim == nat.intersect(late).prim).float().mean() > 0.999 and (o2 == occ).float().mean() > 0.999


@pytest.mark.skipif(not embree.available(), reason="embreex not installed")
def test_embree_native_packets_find_what_single_rays_find(monkeypatch):
    """8-ray packets and single rays give the same triangles, distances, barycentrics and
    occlusion, and query the same rays: counts not a multiple of 8, empty intervals (masked lanes,
    whole packets of them) among live rays, tmin > 0; on one thread and on several tasks."""
    from mcrender.geometry import embree_native
    if embree_native.load() is None:
        pytest.skip(f"native Embree loop: {embree_native.reason()}")
    soup = soup_of(trimesh.creation.icosphere(3))
    tri = torch.stack([soup.v0, soup.v1, soup.v2], 1)
    pk, one = embree_native.NativeScene(tri, packets=True), embree_native.NativeScene(tri, packets=False)
    if pk._packet == (None, None):
        pytest.skip("this Embree library or CPU has no 8-ray packets")
    assert pk._packet[0] and pk._packet[1] and one._packet == (None, None)
    n = 30001
    torch.manual_seed(5)
    o, d = torch.randn(n, 3) * 0.9, unit(torch.randn(n, 3))  # (inside and out)
    tmax = torch.where(torch.rand(n) < 0.3, torch.full((n,), -1.0), torch.rand(n) * 4)
    tmax[800:848] = -1  # (six whole packets of empty intervals)
    closest = Rays(o, d, torch.rand(n) * 0.5, torch.where(tmax < 0, tmax, torch.full((n,), float("inf"))))
    shadow = Rays(o, d, torch.full((n,), 0.25), tmax)
    monkeypatch.setattr(embree_native, "PARALLEL_MIN_RAYS", 1024)
    for threads in (1, 3):
        a = pk.trace(closest, shadow, distances=True, threads=threads)
        b = one.trace(closest, shadow, distances=True, threads=threads)
        hit = a[0] >= 0
        assert hit.sum() > 5000 and (~hit & (closest.tmax > 0)).sum() > 2000 and a[4].sum() > 3000
        assert torch.equal(a[0], b[0]) and torch.equal(a[4], b[4])
        assert torch.allclose(a[1], b[1], rtol=1e-6) and torch.allclose(a[2], b[2], atol=1e-6)
        assert torch.allclose(a[3], b[3], atol=1e-6)
        assert not a[4][800:848].any() and (a[0][800:848] == -1).all()
    live = int((closest.tmax >= closest.tmin).sum() + (shadow.tmax > shadow.tmin).sum())
    assert pk.queries == one.queries == 2 * live


@pytest.mark.skipif(not embree.available(), reason="embreex not installed")
def test_all_pairs_find_what_embree_finds(monkeypatch):
    """The all-pairs loop (every ray against every triangle, 16 rays a sweep) and Embree's
    queries give the same triangles, distances, barycentrics and occlusion, and query the same
    rays: counts not a multiple of 16, empty intervals among live rays and whole sweeps of them,
    tmin > 0, rays from inside and outside; one thread and several tasks. (Rays within rounding
    of a shared edge may find either triangle: at most 1 in 10^4 may differ.)"""
    from mcrender.geometry import allpairs_native, embree_native
    if embree_native.load() is None:
        pytest.skip(f"native Embree loop: {embree_native.reason()}")
    soup = soup_of(trimesh.creation.icosphere(2))  # (320 triangles: above the limit, forced)
    tri = torch.stack([soup.v0, soup.v1, soup.v2], 1)
    ap, emb = embree_native.NativeScene(tri, all_pairs=True), embree_native.NativeScene(tri, all_pairs=False)
    bare = embree_native.NativeScene(tri, all_pairs=True)
    assert ap.all_pairs and not emb.all_pairs
    n = 30001
    torch.manual_seed(7)
    o, d = torch.randn(n, 3) * 0.9, unit(torch.randn(n, 3))
    tmax = torch.where(torch.rand(n) < 0.3, torch.full((n,), -1.0), torch.rand(n) * 4)
    tmax[1600:1664] = -1  # (four whole sweeps of empty intervals)
    tmin = torch.rand(n) * 0.5
    closest = Rays(o, d, tmin, torch.where(tmax < 0, tmax, torch.full((n,), float("inf"))))
    tmax[2000:2020] = 0.25  # (shadow rays of an empty interval [0.25, 0.25]: not queried)
    shadow = Rays(o, d, torch.full((n,), 0.25), tmax)
    monkeypatch.setattr(embree_native, "PARALLEL_MIN_RAYS", 1024)
    monkeypatch.setattr(embree_native, "GRAIN", 999)
    for threads in (1, 3):
        a = ap.trace(closest, shadow, distances=True, threads=threads)
        b = emb.trace(closest, shadow, distances=True, threads=threads)
        hit = a[0] >= 0
        assert hit.sum() > 5000 and (~hit & (closest.tmax > 0)).sum() > 2000 and 3000 < a[4].sum() < n - 3000
        assert (a[0] != b[0]).sum() <= n // 10000 and (a[4] != b[4]).sum() <= n // 10000
        m = hit & (a[0] == b[0])
        assert torch.allclose(a[1][m], b[1][m], rtol=1e-5, atol=1e-6)
        assert torch.allclose(a[2][m], b[2][m], atol=1e-5) and torch.allclose(a[3][m], b[3][m], atol=1e-5)
        assert torch.isinf(a[1][~hit]).all() and (a[2][~hit] == 0).all()
        assert not a[4][1600:1664].any() and (a[0][1600:1664] == -1).all()
        assert torch.equal(bare.trace(closest, None, threads=threads)[0], a[0])  # (without distances)
        # (nearer than tmin is not a hit: a ray from outside the sphere that starts past its
        # near side finds the far side)
        far = (closest.tmin > 0.3) & hit
        assert (a[1][far] >= closest.tmin[far]).all()
    live = int((closest.tmax >= closest.tmin).sum() + (shadow.tmax > shadow.tmin).sum())
    assert ap.queries == emb.queries == 2 * live

    # watertight where it matters: rays aimed at points of shared edges and at vertices find a
    # triangle as often as with Embree's robust test (Moller-Trumbore alone missed 13-16% of the
    # edge rays and 20% of the vertex rays; the rays it nearly hits are answered by Embree)
    mesh = trimesh.creation.icosphere(2)
    v = torch.tensor(mesh.vertices, dtype=torch.float32)
    e = torch.tensor(mesh.edges_unique)
    s = torch.rand(len(e), 1, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    aim = torch.cat([v[e[:, 0]].double() + s * (v[e[:, 1]].double() - v[e[:, 0]].double()), v.double()])
    src = torch.randn(len(aim), 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 0.3
    dd = (aim - src) / (aim - src).norm(dim=-1, keepdim=True)
    aimed = Rays(src.float(), dd.float(), torch.zeros(len(aim)), torch.full((len(aim),), float("inf")))
    misses = int((ap.trace(aimed, None)[0] < 0).sum())
    assert misses <= int((emb.trace(aimed, None)[0] < 0).sum()) + 1, misses
    blocked = ap.trace(None, Rays(src.float(), dd.float(), torch.zeros(len(aim)), torch.full((len(aim),), 5.0)))[4]
    assert int((~blocked).sum()) <= misses + 1

    small = tri[:allpairs_native.limit(ap.lanes)]
    assert embree_native.NativeScene(small).all_pairs
    assert not embree_native.NativeScene(tri[:allpairs_native.limit(ap.lanes) + 1]).all_pairs
    assert "all pairs" in embree.EmbreeBackend(small[:, 0], small[:, 1], small[:, 2]).describe()
    monkeypatch.setenv("MCRENDER_ALL_PAIRS", "0")
    assert not embree_native.NativeScene(small).all_pairs

    # built without target_clones (where a compiler or platform lacks them): the baseline vector
    # code, the same hits (distances to rounding: no fused multiply-adds there)
    monkeypatch.setattr(embree_native, "_SOURCE", "#define MC_NO_CLONES 1\n" + embree_native._SOURCE)
    monkeypatch.setattr(embree_native, "_state", {})
    plain = embree_native.NativeScene(tri, all_pairs=True)
    assert plain.lanes == 4
    c = plain.trace(closest, shadow, distances=True, threads=1)
    assert torch.equal(c[0], a[0]) and torch.equal(c[4], a[4]) and torch.allclose(c[1], a[1], rtol=1e-5, atol=1e-6)


@pytest.mark.skipif(not embree.available(), reason="embreex not installed")
def test_embree_native_loop_ignores_torchs_default_dtype_and_falls_back_on_failure(monkeypatch):
    """Under torch.set_default_dtype(float64) the native loop's float32 outputs are still right
    (its buffers are made float32 on the CPU, not with torch's defaults); a scene the native
    loop cannot build falls back to embreex's queries and says why."""
    from mcrender.geometry import embree_native
    if embree_native.load() is None:
        pytest.skip(f"native Embree loop: {embree_native.reason()}")
    soup = soup_of(trimesh.creation.icosphere(2))
    rays = random_rays(3000)
    ref = embree.EmbreeBackend(soup.v0, soup.v1, soup.v2, native=False).intersect(rays)
    before = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        h = embree.EmbreeBackend(soup.v0, soup.v1, soup.v2).intersect(rays)
    finally:
        torch.set_default_dtype(before)
    m = h.prim >= 0
    assert m.sum() > 1000 and torch.equal(h.prim, ref.prim)
    assert torch.allclose(h.t[m], ref.t[m], atol=1e-4) and torch.allclose(h.u[m], ref.u[m], atol=1e-3)

    from mcrender import aot
    fp = lambda be: aot.fingerprint(be)[:2]  # noqa: E731
    assert fp(embree.EmbreeBackend(soup.v0, soup.v1, soup.v2)) == \
        fp(embree.EmbreeBackend(soup.v0, soup.v1, soup.v2, native=False))  # (same packages either way)

    def fail(*a, **k):
        raise OSError("rtcNewDevice failed")
    monkeypatch.setattr(embree_native, "NativeScene", fail)
    eb = embree.EmbreeBackend(soup.v0, soup.v1, soup.v2)
    assert eb._native is None and "failed (rtcNewDevice failed)" in eb.describe()
    assert torch.equal(eb.intersect(rays).prim, ref.prim)


def test_scene_traces_shadow_and_closest_rays_in_one_pass_where_it_can(tmp_path):
    """Scene.intersect_and_occluded equals intersect + occluded: triangles alone, and with an
    analytic sphere (whose hits replace nearer-than-triangle ones)."""
    from mcrender.scene import load_mitsuba
    xml = tmp_path / "s.xml"
    xml.write_text("""<scene version="3.0.0">
      <sensor type="perspective"><float name="fov" value="40"/><film type="hdrfilm"><integer name="width" value="8"/>
        <integer name="height" value="8"/></film></sensor>
      <shape type="cube"><transform name="to_world"><scale value="3"/></transform></shape>
      <shape type="rectangle"/>
      <shape type="sphere"><point name="center" x="0" y="1.5" z="0"/><float name="radius" value="0.7"/></shape>
    </scene>""")
    n = 20000
    o = torch.rand(n, 3) * 5 - 2.5
    d = unit(torch.randn(n, 3))
    rays = Rays.make(o, d)
    shadow = Rays(o, d, torch.zeros(n), torch.rand(n) * 2)
    for scene in (load_mitsuba("tests/data/cornell_box.xml"), load_mitsuba(xml)):
        for dist in (False, True):
            h, occ = scene.intersect_and_occluded(rays, shadow, distances=dist)
            ref = scene.intersect(rays, distances=dist)
            assert torch.equal(h.prim, ref.prim) and (h.t is None) == (ref.t is None)
            if ref.t is not None:
                assert torch.equal(h.t, ref.t)
            assert torch.equal(occ, scene.occluded(shadow)) and 0 < occ.sum() < n
    assert scene.spheres is not None and (h.prim >= scene.spheres.offset).sum() > 100


def test_hit_position_gradient_matches_finite_differences():
    torch.set_default_dtype(torch.float64)
    try:
        verts = torch.tensor([[-1.0, -1, 0.1], [1, -0.8, -0.2], [0.1, 1, 0.3]], requires_grad=True)
        faces = torch.tensor([[0, 1, 2]])
        rays = Rays.make(torch.tensor([[0.1, 0.05, 3.0], [-0.2, 0.1, 2.0]]),
                         unit(torch.tensor([[0.02, 0.01, -1.0], [0.05, -0.03, -1.0]])))

        def hit_point(v):
            soup = TriangleSoup.from_meshes([Mesh(v, faces)])
            hits = BruteForce(soup.v0, soup.v1, soup.v2).intersect(rays)
            assert hits.valid.all()
            return surface_interaction(soup, rays, hits).p

        w = torch.randn(2, 3)
        (hit_point(verts) * w).sum().backward()
        num = torch.zeros(3, 3)
        h = 1e-6
        for i in range(3):
            for j in range(3):
                vp, vm = verts.detach().clone(), verts.detach().clone()
                vp[i, j] += h
                vm[i, j] -= h
                num[i, j] = ((hit_point(vp) - hit_point(vm)) * w).sum() / (2 * h)
        assert torch.allclose(verts.grad, num, atol=1e-6)
    finally:
        torch.set_default_dtype(torch.float32)


@compiles_the_bvh
def test_compiled_traversal_matches_bruteforce():
    """The torch.compile'd threaded kernel (compile=True / MCRENDER_COMPILE=1): same hits as brute
    force, tmax respected, exact edge and vertex targets never missed, degenerate input safe."""
    v0, v1, v2 = random_triangles(200)
    rays = random_rays(3000)
    fast = compiled_bvh(v0, v1, v2)
    hc = fast.intersect(rays)
    assert fast.traversal == "threaded"
    bf = BruteForce(v0, v1, v2)
    assert_same_hits(bf.intersect(rays), hc)
    assert torch.equal(bf.occluded(rays), fast.occluded(rays))
    cut = Rays(rays.o, rays.d, torch.full((3000,), 0.5), torch.full((3000,), 2.0))
    assert_same_hits(bf.intersect(cut), fast.intersect(cut))
    assert torch.equal(bf.occluded(cut), fast.occluded(cut))
    mesh = trimesh.creation.icosphere(2)
    soup = soup_of(mesh)
    verts = torch.tensor(mesh.vertices, dtype=torch.float32)
    edges = torch.tensor(mesh.edges_unique, dtype=torch.long)
    targets = torch.cat([verts, 0.5 * (verts[edges[:, 0]] + verts[edges[:, 1]])])
    sphere = compiled_bvh(soup.v0, soup.v1, soup.v2)
    assert sphere.intersect(Rays.make(torch.zeros_like(targets), unit(targets))).valid.all()
    v0, v1, v2 = (torch.tensor(x) for x in ([[0.0, 0, 0], [0, 0, 0], [9, -1, 0]],
                                             [[1.0, 0, 0], [0, 0, 0], [11, -1, 0]],
                                             [[2.0, 0, 0], [0, 0, 0], [10, 1, 0]]))
    o = torch.tensor([[0.5, 0.0, 1.0], [0.0, 0.0, 1.0], [10.1, 0.1, 1.0], [15.0, 0.0, 0.0]])
    d = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    h = compiled_bvh(v0, v1, v2).intersect(Rays.make(o, d))
    assert h.prim.tolist()[:3] == [-1, -1, 2] and torch.isfinite(h.u).all()


@pytest.mark.parametrize("traversal", TRAVERSALS)
def test_cpu_batches_give_the_same_hits(traversal, monkeypatch):
    """Large CPU queries are split into cache-sized batches; the split changes nothing."""
    from mcrender.geometry import bvh as bvh_module
    from mcrender.geometry import threaded_bvh
    v0, v1, v2 = random_triangles(300)
    rays = random_rays(3000)
    b = TorchBVH(v0, v1, v2, traversal=traversal)
    whole, occ = b.intersect(rays), b.occluded(rays)
    monkeypatch.setattr(bvh_module, "STACK_CHUNK", 700)
    monkeypatch.setattr(threaded_bvh, "CHUNK", 700)
    split = b.intersect(rays)
    for f in ("t", "prim", "u", "v"):
        assert torch.equal(getattr(whole, f), getattr(split, f))
    assert torch.equal(occ, b.occluded(rays))

"""Structure of the threaded BVH and of the trees it is built from."""
import pytest
import torch
import trimesh

from mcrender.geometry.bvh_build import build_bvh
from mcrender.geometry.threaded_bvh import build_threaded


def random_triangles(F, seed=0):
    g = torch.Generator().manual_seed(seed)
    c = torch.rand(F, 3, generator=g) * 4 - 2
    return tuple(c + 0.2 * torch.randn(F, 3, generator=g) for _ in range(3))


def check_tree(b, F, leaf_size):
    """Every triangle in exactly one leaf, no leaf above leaf_size, children inside parents."""
    leaf = b.child < 0
    assert int(b.count[leaf].sum()) == F and int(b.count[leaf].max()) <= leaf_size
    tris = torch.cat([b.order[s:s + c] for s, c in zip(b.start[leaf].tolist(), b.count[leaf].tolist())])
    assert torch.equal(tris.sort().values, torch.arange(F))
    inner = torch.nonzero(~leaf)[:, 0]
    for k in (0, 1):
        ch = b.child[inner] + k
        assert (b.lo[ch] >= b.lo[inner] - 1e-5).all() and (b.hi[ch] <= b.hi[inner] + 1e-5).all()


@pytest.mark.parametrize("median_below", [0, 8, 10**9])
def test_single_triangle_leaves_with_and_without_median_levels(median_below):
    v0, v1, v2 = random_triangles(777)
    b = build_bvh(v0, v1, v2, leaf_size=1, max_leaf=1, median_below=median_below)
    check_tree(b, 777, 1)


def test_median_levels_keep_sah_quality_close():
    """Median splits only on levels of <= 8 triangles: the tree stays about as shallow."""
    m = trimesh.creation.icosphere(5)
    tri = torch.tensor(m.vertices[m.faces], dtype=torch.float32)
    sah = build_bvh(tri[:, 0], tri[:, 1], tri[:, 2], leaf_size=1, max_leaf=1)
    mixed = build_bvh(tri[:, 0], tri[:, 1], tri[:, 2], leaf_size=1, max_leaf=1, median_below=8)
    check_tree(mixed, len(m.faces), 1)
    assert mixed.depth <= sah.depth + 1


@pytest.mark.parametrize("F", [1, 2, 5, 300])
def test_threads_visit_every_node_once_in_depth_first_order(F):
    v0, v1, v2 = random_triangles(F, seed=F)
    tb = build_threaded(v0, v1, v2)
    M = tb.M
    assert M == 2 * F - 1
    inner = tb.prim < 0
    assert torch.equal(tb.prim[~inner].long().sort().values, torch.arange(F))
    hit, miss = tb.hit.view(6, M).long(), tb.miss.view(6, M).long()
    for cls in range(6):
        # entering every box walks the whole tree: each node once, then the end (-1)
        seen, n = [], tb.root
        while n >= 0:
            seen.append(n)
            n = int(hit[cls, n]) if inner[n] else int(miss[cls, n])
            assert len(seen) <= M
        assert sorted(seen) == list(range(M))
        # missing the root's box ends the traversal at once
        assert int(miss[cls, tb.root]) == -1
        # leaves hold their triangle; interior nodes their box, which contains both children
        axis, sign = cls // 2, 1.0 - 2.0 * (cls % 2)
        for p in torch.nonzero(inner)[:, 0].tolist():
            first = int(hit[cls, p])
            second = int(miss[cls, first])
            for c in (first, second):
                lo, hi = child_bounds(tb, c)
                assert (lo >= tb.data[p, 0:3] - 1e-5).all() and (hi <= tb.data[p, 3:6] + 1e-5).all()
            # the first child is the nearer one along the class's axis
            centre = [0.5 * sum(child_bounds(tb, c))[axis] for c in (first, second)]
            assert sign * centre[0] <= sign * centre[1] + 1e-6


def child_bounds(tb, c):
    if tb.prim[c] >= 0:
        v = tb.data[c].view(3, 3)
        return v.min(0).values, v.max(0).values
    return tb.data[c, 0:3], tb.data[c, 3:6]

"""Stackless BVH traversal over threaded trees (Hachisuka's multiple-threaded BVH, 2015).

The binary tree has one triangle per leaf. For each of the six ray classes (dominant axis of the
direction, and its sign) the nodes are threaded in a depth-first order that visits the child
nearer along that axis first: every node stores where to go when its box is hit (its first
child) and when it is missed or is a leaf (the node after its subtree). A ray's whole traversal
state is then one node id, and a step is pure elementwise work plus gathers from read-only
tables -- no per-ray stack, no scatter. Under torch.compile the K steps of one call fuse into a
single loop over rays that keeps the state in registers; that is what makes this traversal fast.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..types import Hits, Rays
from .bvh_build import build_bvh
from .triangle import _decide, _edge_functions, exact_on_edges, ray_shear, safe_inv

_INF = float("inf")
STEPS_PER_CALL = 4  # fused traversal steps per kernel call (4 measured best, 2: -15%)
CHUNK = 1 << 17  # rays per CPU batch (TorchBVH splits): their state stays in cache


@dataclass
class ThreadedBVH:
    """Threaded binary BVH with single-triangle leaves, M nodes.

    data: (M, 9) float32, a node's box (lo, hi, 0 0 0) or a leaf's triangle (v0, v1, v2);
    prim: (M,) int32 triangle id of a leaf, -1 for interior nodes;
    hit, miss: (6 * M,) int32 next node of class c at index c * M + node (-1 = done);
    root: the root's node id.
    """

    data: Tensor
    prim: Tensor
    hit: Tensor
    miss: Tensor
    root: int

    @property
    def M(self) -> int:
        return self.data.shape[0]

    def to(self, device) -> "ThreadedBVH":
        return ThreadedBVH(self.data.to(device), self.prim.to(device), self.hit.to(device),
                           self.miss.to(device), self.root)


def build_threaded(v0: Tensor, v1: Tensor, v2: Tensor) -> ThreadedBVH:
    """SAH tree with one triangle per leaf, threaded for the six ray classes (built on the CPU)."""
    b = build_bvh(v0, v1, v2, leaf_size=1, max_leaf=1, median_below=8)
    M = b.lo.shape[0]
    inner = b.child >= 0
    c0 = b.child.clamp_min(0)
    # interior nodes level by level from the root, then subtree sizes bottom-up
    levels, lv = [], torch.zeros(1, dtype=torch.long)
    while lv.numel():
        lv = lv[inner[lv]]
        levels.append(lv)
        lv = torch.cat([c0[lv], c0[lv] + 1])
    size = torch.ones(M, dtype=torch.long)
    for lv in reversed(levels):
        size[lv] = 1 + size[c0[lv]] + size[c0[lv] + 1]
    centre = 0.5 * (b.lo + b.hi)
    tri = torch.stack([v0, v1, v2], 1).detach().to("cpu", torch.float32)
    prim = torch.where(inner, -1, b.order[b.start.clamp_max(b.order.numel() - 1)])
    # depth-first positions for every class; the storage layout is class 0's order
    pos_of = []
    first_right = []
    for cls in range(6):
        axis, sign = cls // 2, 1.0 - 2.0 * (cls % 2)
        right = inner & (sign * centre[(c0 + 1).clamp_max(M - 1), axis] < sign * centre[c0, axis])
        pos = torch.zeros(M, dtype=torch.long)
        for lv in levels:
            p, a, r = pos[lv], c0[lv], right[lv]
            s_first = torch.where(r, size[a + 1], size[a])
            pos[a] = torch.where(r, p + 1 + s_first, p + 1)
            pos[a + 1] = torch.where(r, p + 1, p + 1 + s_first)
        pos_of.append(pos)
        first_right.append(right)
    layout = pos_of[0]  # node -> storage id
    node_at = torch.empty(M, dtype=torch.long)
    node_at[layout] = torch.arange(M)
    data = torch.zeros(M, 9)
    data[:, 0:3], data[:, 3:6] = b.lo, b.hi
    leaf = ~inner
    data[leaf] = tri[prim[leaf]].reshape(-1, 9)
    hit = torch.empty(6, M, dtype=torch.long)
    miss = torch.empty(6, M, dtype=torch.long)
    for cls in range(6):
        pos = pos_of[cls]
        order = torch.empty(M, dtype=torch.long)
        order[pos] = torch.arange(M)
        after = pos + size  # the position just past the subtree
        m_node = torch.where(after < M, order[after.clamp_max(M - 1)], -1)
        h_node = torch.where(inner, c0 + first_right[cls].long(), m_node)
        for dst, src in ((hit, h_node), (miss, m_node)):
            dst[cls, layout] = torch.where(src >= 0, layout[src.clamp_min(0)], -1)
    return ThreadedBVH(data[node_at].contiguous(), prim[node_at].int().contiguous(),
                       hit.reshape(-1).int().contiguous(), miss.reshape(-1).int().contiguous(),
                       int(layout[0]))


def _pick(x, y, z, k):
    return torch.where(k == 0, x, torch.where(k == 1, y, z))


def _watertight(o0, o1, o2, p0, p1, p2, Sx, Sy, Sz, r, tmin, tmax):
    """The watertight test of `triangle.py` on (N,) columns: the axis permutation by selects
    instead of gathers (which fuse better), then the shared edge functions and decision."""
    sheared = []
    for k in (0, 3, 6):
        rel = (r[k] - o0, r[k + 1] - o1, r[k + 2] - o2)
        sheared.append((_pick(*rel, p0), _pick(*rel, p1), _pick(*rel, p2)))
    A, B, C = sheared
    U, V, W = exact_on_edges(A, B, C, Sx, Sy, *_edge_functions(A, B, C, Sx, Sy))
    return _decide(A, B, C, U, V, W, Sz, tmin, tmax)


def traversal_steps(K: int, any_hit: Tensor, node, tbest, prim, bu, bv, rf, ri, data, leaf_prim,
                    hit_next, miss_next):
    """K traversal steps for every ray (finished rays, node = -1, stay put).

    any_hit: 0-dim bool tensor (a tensor, so one compiled graph serves both queries): stop a ray
    at its first hit; node, prim: (N,) int32; tbest, bu, bv: (N,) float32 (updated);
    rf: (10, N) float32 rows o, 1/d, Sx, Sy, Sz, tmin; ri: (4, N) int32 rows perm, class * M.
    """
    o0, o1, o2, i0, i1, i2, Sx, Sy, Sz, tmin = rf.unbind(0)
    p0, p1, p2, cls = ri.unbind(0)
    for _ in range(K):
        live = node >= 0
        n = node.clamp_min(0)
        r = data[n].unbind(1)
        tid = leaf_prim[n]
        leaf = tid >= 0
        # a leaf: the watertight triangle test
        h, t, u, v = _watertight(o0, o1, o2, p0, p1, p2, Sx, Sy, Sz, r, tmin, tbest)
        h = h & leaf & live
        tbest = torch.where(h, t, tbest)
        prim = torch.where(h, tid, prim)
        bu, bv = torch.where(h, u, bu), torch.where(h, v, bv)
        # an interior node: the slab test against [tmin, tbest]
        xa, xb = (r[0] - o0) * i0, (r[3] - o0) * i0
        ya, yb = (r[1] - o1) * i1, (r[4] - o1) * i1
        za, zb = (r[2] - o2) * i2, (r[5] - o2) * i2
        t0 = torch.maximum(torch.maximum(torch.minimum(xa, xb), torch.minimum(ya, yb)),
                           torch.maximum(torch.minimum(za, zb), tmin))
        t1 = torch.minimum(torch.minimum(torch.maximum(xa, xb), torch.maximum(ya, yb)),
                           torch.minimum(torch.maximum(za, zb), tbest))
        enter = (t0 <= t1) & ~leaf
        j = cls + n
        nxt = torch.where(enter, hit_next[j], miss_next[j])
        nxt = torch.where(h & any_hit, -1, nxt)
        node = torch.where(live, nxt, node)
    return node, tbest, prim, bu, bv


_COMPILED: dict = {}


def compiled_steps():
    """traversal_steps through torch.compile: one fused loop per call. Inductor's defaults would
    split the K steps into separate loops (max_fusion_size) and keep the gather-heavy loop scalar
    (tiling heuristics) and single-threaded when first traced with few rays (threads); these
    options, local to this function, undo all three."""
    if "fn" not in _COMPILED:
        _COMPILED["fn"] = torch.compile(
            traversal_steps, dynamic=True, fullgraph=True,
            options={"max_fusion_size": 1 << 20, "cpp.enable_tiling_heuristics": False,
                     "cpp.dynamic_threads": True})
    return _COMPILED["fn"]


def traverse_threaded(tb: ThreadedBVH, rays: Rays, any_hit: bool, steps=traversal_steps,
                      K: int = STEPS_PER_CALL) -> Hits:
    """Closest hit (or any hit) of every ray; compacts finished rays away between calls."""
    N, dev = len(rays), rays.o.device
    out = Hits.empty(N, dev, rays.o.dtype)
    if N == 0:
        return out
    o, d = rays.o.detach().float(), rays.d.detach().float()
    perm, Sx, Sy, Sz = ray_shear(d)
    axis = d.abs().argmax(-1)
    negative = d.gather(1, axis[:, None])[:, 0] < 0
    cls = (axis * 2 + negative.long()) * tb.M
    rf = torch.cat([o.T, safe_inv(d).T, torch.stack([Sx, Sy, Sz, rays.tmin.detach().float()])]).contiguous()
    ri = torch.cat([perm.T, cls[None]]).int().contiguous()
    node = torch.full((N,), tb.root, dtype=torch.int32, device=dev)
    tbest = rays.tmax.detach().float().clone()
    prim = torch.full((N,), -1, dtype=torch.int32, device=dev)
    bu = torch.zeros(N, device=dev)
    bv = torch.zeros(N, device=dev)
    rid = torch.arange(N, device=dev)
    stop_at_first = torch.tensor(bool(any_hit), device=dev)
    while True:
        alive = node >= 0
        n_alive = int(alive.sum())
        if n_alive == 0:
            break
        if n_alive < 0.5 * node.numel():  # write finished rays back, keep the rest
            done = rid[~alive]
            out.t[done], out.prim[done] = tbest[~alive], prim[~alive].long()
            out.u[done], out.v[done] = bu[~alive], bv[~alive]
            keep = alive.nonzero()[:, 0]
            rid, node, tbest, prim, bu, bv = (x[keep] for x in (rid, node, tbest, prim, bu, bv))
            rf, ri = rf[:, keep].contiguous(), ri[:, keep].contiguous()
        node, tbest, prim, bu, bv = steps(K, stop_at_first, node, tbest, prim, bu, bv, rf, ri, tb.data,
                                          tb.prim, tb.hit, tb.miss)
    out.t[rid], out.prim[rid], out.u[rid], out.v[rid] = tbest, prim.long(), bu, bv
    t = torch.where(out.prim >= 0, out.t, torch.full_like(out.t, _INF))
    return Hits(t, out.prim, out.u, out.v)

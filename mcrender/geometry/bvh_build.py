"""Binned SAH BVH construction, vectorized over all nodes of one tree level.

Every level: bin triangle centroids of all open nodes at once (scatter reductions), evaluate
the surface area heuristic for B-1 split planes on 3 axes, and partition with one stable sort.
Degenerate nodes (all centroids equal, or an SAH split that leaves a side empty) fall back to a
median split in index order, so the depth stays O(log F).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


@dataclass
class FlatBVH:
    """A binary BVH flattened to tensors (children of node n are child[n] and child[n] + 1).

    lo, hi: (M, 3) node bounds; child: (M,) first child or -1 for a leaf;
    start, count: (M,) leaf range into `order`; order: (F,) triangle ids in leaf order;
    depth: maximum depth (root = 1).
    """

    lo: Tensor
    hi: Tensor
    child: Tensor
    start: Tensor
    count: Tensor
    order: Tensor
    depth: int
    max_leaf: int

    def to(self, device) -> "FlatBVH":
        return FlatBVH(self.lo.to(device), self.hi.to(device), self.child.to(device),
                       self.start.to(device), self.count.to(device), self.order.to(device),
                       self.depth, self.max_leaf)


def _area(lo: Tensor, hi: Tensor) -> Tensor:
    e = (hi - lo).clamp_min(0)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


def _prefix_bounds(blo: Tensor, bhi: Tensor):
    """Bounds of bins [0, i] and [i+1, B-1] for every split i, (A, 3, B-1, 3) each.

    A loop over the B bins beats cummin/cummax, which also compute indices."""
    B = blo.shape[2]
    llo, lhi = [blo[:, :, 0]], [bhi[:, :, 0]]
    for b in range(1, B - 1):
        llo.append(torch.minimum(llo[-1], blo[:, :, b]))
        lhi.append(torch.maximum(lhi[-1], bhi[:, :, b]))
    rlo, rhi = [blo[:, :, B - 1]], [bhi[:, :, B - 1]]
    for b in range(B - 2, 0, -1):
        rlo.append(torch.minimum(rlo[-1], blo[:, :, b]))
        rhi.append(torch.maximum(rhi[-1], bhi[:, :, b]))
    return (torch.stack(llo, 2), torch.stack(lhi, 2), torch.stack(rlo[::-1], 2), torch.stack(rhi[::-1], 2))


def _segment_reduce(x: Tensor, seg: Tensor, n: int, how: str) -> Tensor:
    init = float("inf") if how == "amin" else float("-inf")
    out = torch.full((n, x.shape[-1]), init, dtype=x.dtype)
    return out.scatter_reduce_(0, seg[:, None].expand_as(x), x, how, include_self=True)


def _sah_split(c, tris, seg, rank, lvl_count, A, B, nlo, nhi, tlo, thi, leaf_size, max_leaf,
               traversal_cost):
    """Binned SAH over B bins on 3 axes for all A nodes of a level: (is_leaf (A,), side (n,))."""
    clo = _segment_reduce(c, seg, A, "amin")
    chi = _segment_reduce(c, seg, A, "amax")
    ext = chi - clo
    scale = torch.where(ext > 0, B / ext.clamp_min(1e-30), torch.zeros_like(ext))
    b = ((c - clo[seg]) * scale[seg]).long().clamp_(0, B - 1)  # (n, 3)
    # per (node, axis, bin): counts and bounds
    key = seg[:, None] * (3 * B) + torch.arange(3)[None, :] * B + b  # (n, 3)
    cnt = torch.bincount(key.reshape(-1), minlength=A * 3 * B).view(A, 3, B)
    blo = torch.full((A * 3 * B, 3), float("inf"))
    bhi = torch.full((A * 3 * B, 3), float("-inf"))
    k = key.reshape(-1)
    blo.scatter_reduce_(0, k[:, None].expand(-1, 3), tlo[tris].repeat_interleave(3, 0), "amin")
    bhi.scatter_reduce_(0, k[:, None].expand(-1, 3), thi[tris].repeat_interleave(3, 0), "amax")
    blo = blo.view(A, 3, B, 3)
    bhi = bhi.view(A, 3, B, 3)
    lcnt = cnt.cumsum(-1)[..., :-1]
    rcnt = (cnt.sum(-1, keepdim=True) - cnt.cumsum(-1))[..., :-1]
    llo, lhi, rlo, rhi = _prefix_bounds(blo, bhi)
    la = torch.where(lcnt > 0, _area(llo, lhi), torch.zeros(()))
    ra = torch.where(rcnt > 0, _area(rlo, rhi), torch.zeros(()))
    cost = la * lcnt + ra * rcnt
    cost = torch.where((lcnt > 0) & (rcnt > 0), cost, torch.full_like(cost, float("inf")))
    best = cost.view(A, -1).argmin(-1)
    best_cost = cost.view(A, -1).gather(-1, best[:, None])[:, 0]
    best_axis = best // (B - 1)
    best_bin = best % (B - 1)
    parea = _area(nlo, nhi).clamp_min(1e-30)
    sah = traversal_cost + best_cost / parea
    is_leaf = lvl_count <= leaf_size
    # split whenever the SAH says so; a node too big for a leaf must split regardless
    is_leaf = is_leaf | ((sah >= lvl_count.float()) & (lvl_count <= max_leaf))
    degenerate = ~torch.isfinite(best_cost)
    # side of each triangle: 0 left, 1 right
    side = (b.gather(1, best_axis[seg][:, None])[:, 0] > best_bin[seg]).long()
    median_side = (rank >= (lvl_count[seg] // 2)).long()
    side = torch.where(degenerate[seg], median_side, side)
    return is_leaf, side


def _median_split(c, tris, seg, rank, lvl_count, A, leaf_size):
    """Split every node of a level at the median of its longest centroid axis (cheap, for levels
    of small nodes): triangles are reordered so that the left half comes first in each node."""
    clo = _segment_reduce(c, seg, A, "amin")
    chi = _segment_reduce(c, seg, A, "amax")
    axis = (chi - clo).argmax(-1)
    key = c.gather(1, axis[seg][:, None])[:, 0]
    by_key = torch.argsort(key, stable=True)
    by_node = by_key[torch.argsort(seg[by_key], stable=True)]  # sorted by key within each node
    side = (rank >= (lvl_count[seg] // 2)).long()
    return lvl_count <= leaf_size, side, tris[by_node]


def build_bvh(v0: Tensor, v1: Tensor, v2: Tensor, leaf_size: int = 4, bins: int = 16,
              traversal_cost: float = 1.0, max_leaf: int | None = None,
              median_below: int = 0) -> FlatBVH:
    """Build a binned-SAH BVH over triangles (F, 3) x3 (built on the CPU, returned on CPU).

    Nodes of <= leaf_size triangles become leaves; up to max_leaf (default 2 * leaf_size) when
    the SAH prefers a leaf to a split. Levels whose nodes all hold <= median_below triangles are
    split at the median instead of by SAH (cheaper; the single-triangle-leaf tree uses it).
    """
    max_leaf = 2 * leaf_size if max_leaf is None else max(max_leaf, leaf_size)
    v0, v1, v2 = (x.detach().to("cpu", torch.float32) for x in (v0, v1, v2))
    F = v0.shape[0]
    tlo = torch.minimum(torch.minimum(v0, v1), v2)
    thi = torch.maximum(torch.maximum(v0, v1), v2)
    cen = 0.5 * (tlo + thi)
    order = torch.arange(F)
    # node arrays grow level by level
    lo_l, hi_l, child_l, start_l, count_l = [], [], [], [], []
    lvl_start = torch.zeros(1, dtype=torch.long)
    lvl_count = torch.full((1,), F, dtype=torch.long)
    next_id = 1  # ids of the current level begin at base
    depth = 0
    while lvl_start.numel() > 0:
        depth += 1
        A = lvl_start.numel()
        # fewer bins where nodes are small: deep levels have many nodes of a few triangles,
        # and B bins per node would cost more than the triangles themselves
        mean_count = float(lvl_count.float().mean())
        B = bins if mean_count > 64 else max(4, bins // 2) if mean_count > 16 else 4
        seg = torch.repeat_interleave(torch.arange(A), lvl_count)
        idx = torch.repeat_interleave(lvl_start, lvl_count) + \
            (torch.arange(seg.numel()) - torch.repeat_interleave(torch.cumsum(lvl_count, 0) - lvl_count, lvl_count))
        tris = order[idx]
        nlo = _segment_reduce(tlo[tris], seg, A, "amin")
        nhi = _segment_reduce(thi[tris], seg, A, "amax")
        c = cen[tris]
        rank = torch.arange(seg.numel()) - torch.repeat_interleave(torch.cumsum(lvl_count, 0) - lvl_count, lvl_count)
        if int(lvl_count.max()) <= median_below:
            is_leaf, side, tris = _median_split(c, tris, seg, rank, lvl_count, A, leaf_size)
        else:
            is_leaf, side = _sah_split(c, tris, seg, rank, lvl_count, A, B, nlo, nhi, tlo, thi,
                                       leaf_size, max_leaf, traversal_cost)
        # partition the triangles of splitting nodes with one stable sort
        split = ~is_leaf
        perm = torch.argsort(seg * 2 + side * split[seg].long(), stable=True)
        order[idx] = tris[perm]
        nleft = torch.bincount(seg, weights=(1 - side).double(), minlength=A).long()
        nsplit = int(split.sum())
        child = torch.full((A,), -1, dtype=torch.long)
        child[split] = next_id + 2 * torch.arange(nsplit)
        lo_l.append(nlo); hi_l.append(nhi); child_l.append(child)
        start_l.append(lvl_start.clone()); count_l.append(lvl_count.clone())
        next_id += 2 * nsplit
        s, cn, nl = lvl_start[split], lvl_count[split], nleft[split]
        lvl_start = torch.stack([s, s + nl], 1).reshape(-1)
        lvl_count = torch.stack([nl, cn - nl], 1).reshape(-1)
    lo = torch.cat(lo_l)
    hi = torch.cat(hi_l)
    # pad boxes by a relative epsilon so rounding in the slab test never culls a hit
    pad = 1e-6 * torch.maximum(lo.abs(), hi.abs()).amax(-1, keepdim=True) + 1e-30
    count = torch.cat(count_l)
    child = torch.cat(child_l)
    leaf_counts = count[child < 0]
    return FlatBVH(lo - pad, hi + pad, child, torch.cat(start_l), count, order, depth,
                   int(leaf_counts.max()))

"""Batched BVH traversal in pure torch (any device).

Each ray keeps a small stack of (node, entry distance). One iteration pops one node for every
active ray: an interior node tests both children's boxes and pushes the hit ones far-to-near,
a leaf runs the watertight test on its (padded) triangle slots. Rays whose stack empties are
compacted away, so late iterations only touch the few rays still traversing.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..types import Hits, Rays
from .bvh_build import FlatBVH, build_bvh
from .triangle import ray_shear, watertight

_INF = float("inf")


def _safe_inv(d: Tensor) -> Tensor:
    tiny = 1e-20
    return 1.0 / torch.where(d.abs() < tiny, torch.where(d < 0, -tiny, tiny) + 0 * d, d)


class TorchBVH:
    """Closest-hit and any-hit queries against a triangle soup through a binned-SAH BVH."""

    name = "torch"

    def __init__(self, v0: Tensor, v1: Tensor, v2: Tensor, leaf_size: int = 4):
        device = v0.device
        self.bvh: FlatBVH = build_bvh(v0, v1, v2, leaf_size=leaf_size).to(device)
        b = self.bvh
        L = b.max_leaf
        # leaf triangle table (M, L) of triangle ids, -1 padded; degenerate boxes never matter
        slot = b.start[:, None] + torch.arange(L, device=device)[None, :]
        ok = (torch.arange(L, device=device)[None, :] < b.count[:, None]) & (b.child[:, None] < 0)
        self.leaf_tris = torch.where(ok, b.order[slot.clamp_max(b.order.numel() - 1)],
                                     torch.full_like(slot, -1))
        self.tri = torch.stack([v0, v1, v2], 1).detach()  # (F, 3, 3)
        self.box = torch.stack([b.lo, b.hi], 1)  # (M, 2, 3)

    # -- public contract -------------------------------------------------------------
    def intersect(self, rays: Rays) -> Hits:
        return self._traverse(rays, any_hit=False)

    def occluded(self, rays: Rays) -> Tensor:
        """(N,) bool: is there any hit in [tmin, tmax]?"""
        return self._traverse(rays, any_hit=True).valid

    # -- traversal ------------------------------------------------------------------------
    def _traverse(self, rays: Rays, any_hit: bool) -> Hits:
        N = len(rays)
        dev = rays.o.device
        out = Hits.empty(N, dev, rays.o.dtype)
        t_out, p_out, u_out, v_out = out.t, out.prim, out.u, out.v
        if N == 0:
            return out
        b = self.bvh
        S = b.depth + 2
        o = rays.o.detach()
        d = rays.d.detach()
        perm, Sx, Sy, Sz = ray_shear(d)
        inv = _safe_inv(d)
        tmin = rays.tmin.detach()
        tbest = rays.tmax.detach().clone()
        rid = torch.arange(N, device=dev)
        stack = torch.zeros(N, S, dtype=torch.long, device=dev)
        stack_t = torch.zeros(N, S, dtype=o.dtype, device=dev)
        sp = torch.ones(N, dtype=torch.long, device=dev)
        prim = torch.full((N,), -1, dtype=torch.long, device=dev)
        bu = torch.zeros(N, dtype=o.dtype, device=dev)
        bv = torch.zeros(N, dtype=o.dtype, device=dev)
        # root box test
        t0, t1 = self._slab(o, inv, self.box[0:1], tmin, tbest)
        sp = (t0 <= t1).long()
        stack_t[:, 0] = t0
        child, leaf_tris, box, tri = b.child, self.leaf_tris, self.box, self.tri
        ar = None
        while True:
            alive = sp > 0
            n_alive = int(alive.sum())
            if n_alive == 0:
                break
            if n_alive < 0.6 * rid.numel():  # compact: write back finished rays, keep the rest
                done = ~alive
                di = rid[done]
                t_out[di] = tbest[done]; p_out[di] = prim[done]; u_out[di] = bu[done]; v_out[di] = bv[done]
                keep = alive.nonzero()[:, 0]
                rid, o, inv, perm, Sx, Sy, Sz, tmin, tbest, stack, stack_t, sp, prim, bu, bv = (
                    x[keep] for x in (rid, o, inv, perm, Sx, Sy, Sz, tmin, tbest, stack, stack_t,
                                      sp, prim, bu, bv))
                alive = torch.ones_like(sp, dtype=torch.bool)
            n = sp.numel()
            if ar is None or ar.numel() != n:
                ar = torch.arange(n, device=dev)
            top = (sp - 1).clamp_min(0)
            node = stack[ar, top]
            tn = stack_t[ar, top]
            sp = sp - alive.long()
            live = alive & (tn <= tbest)
            is_leaf = child[node] < 0
            # ---- leaves: watertight test against every slot
            lm = (live & is_leaf).nonzero()[:, 0]
            if lm.numel():
                ids = leaf_tris[node[lm]]  # (m, L)
                valid = ids >= 0
                tv = tri[ids.clamp_min(0)]  # (m, L, 3, 3)
                hit, t, uu, vv = watertight(o[lm, None], perm[lm, None], Sx[lm, None], Sy[lm, None],
                                            Sz[lm, None], tv[..., 0, :], tv[..., 1, :], tv[..., 2, :],
                                            tmin[lm, None], tbest[lm, None])
                t = torch.where(valid & hit, t, torch.full_like(t, _INF))
                tb, k = t.min(-1)
                better = tb < tbest[lm]
                if any_hit:
                    better = torch.isfinite(tb)
                sel = lm[better]
                if sel.numel():
                    kb = k[better]
                    tbest[sel] = tb[better]
                    prim[sel] = ids[better, kb]
                    bu[sel] = uu[better, kb]
                    bv[sel] = vv[better, kb]
                    if any_hit:
                        sp[sel] = 0
            # ---- interior nodes: test both children, push far first, near on top
            im = (live & ~is_leaf).nonzero()[:, 0]
            if im.numel():
                c0 = child[node[im]]
                bx = box[torch.stack([c0, c0 + 1], 1)]  # (m, 2, 2, 3)
                oi, ii = o[im, None], inv[im, None]
                ta = (bx[:, :, 0] - oi) * ii
                tb_ = (bx[:, :, 1] - oi) * ii
                tnear = torch.minimum(ta, tb_).amax(-1).maximum(tmin[im, None])
                tfar = torch.maximum(ta, tb_).amin(-1).minimum(tbest[im, None])
                h = tnear <= tfar  # (m, 2)
                near_first = tnear[:, 0] <= tnear[:, 1]
                # order (far, near): slot a pushed first
                ca = torch.where(near_first, c0 + 1, c0)
                cb = torch.where(near_first, c0, c0 + 1)
                ha = torch.where(near_first, h[:, 1], h[:, 0])
                hb = torch.where(near_first, h[:, 0], h[:, 1])
                ta_ = torch.where(near_first, tnear[:, 1], tnear[:, 0])
                tb2 = torch.where(near_first, tnear[:, 0], tnear[:, 1])
                s = sp[im]
                pa = ha.nonzero()[:, 0]
                stack[im[pa], s[pa]] = ca[pa]
                stack_t[im[pa], s[pa]] = ta_[pa]
                s = s + ha.long()
                pb = hb.nonzero()[:, 0]
                stack[im[pb], s[pb]] = cb[pb]
                stack_t[im[pb], s[pb]] = tb2[pb]
                sp[im] = s + hb.long()
        t_out[rid] = tbest; p_out[rid] = prim; u_out[rid] = bu; v_out[rid] = bv
        t_out = torch.where(p_out >= 0, t_out, torch.full_like(t_out, _INF))
        return Hits(t_out, p_out, u_out, v_out)

    @staticmethod
    def _slab(o, inv, box, tmin, tmax):
        ta = (box[:, 0] - o) * inv
        tb = (box[:, 1] - o) * inv
        t0 = torch.minimum(ta, tb).amax(-1).maximum(tmin)
        t1 = torch.maximum(ta, tb).amin(-1).minimum(tmax)
        return t0, t1

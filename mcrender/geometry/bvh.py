"""Batched BVH traversal in pure torch (any device).

Two traversals share one contract. `traversal="threaded"` (the default under torch.compile) is
the stackless multiple-threaded BVH of `threaded_bvh.py`, whose steps fuse into one kernel.
`traversal="stack"` (the eager default) runs whole-array tensor ops per step, which suits eager
execution better: each ray keeps a small stack of (node, entry distance). One iteration pops one
node for every active ray: an interior node tests both children's boxes and pushes the hit ones
far-to-near, a leaf runs the watertight test on its (padded) triangle slots. Rays whose stack
empties are compacted away, so late iterations only touch the few rays still traversing.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..errors import InputError
from ..types import Hits, Rays
from . import threaded_bvh
from .bvh_build import FlatBVH, build_bvh
from .triangle import ray_shear, safe_inv, watertight

_INF = float("inf")
STACK_CHUNK = 1 << 16  # rays per batch of the stack traversal on the CPU


def _pop_and_test(stack, stack_t, sp, ar, o, inv, tmin, tbest, child, cbox):
    """Pop one node per ray; for interior nodes test both children's boxes.

    Returns the popped node, the leaf mask, the popped stack pointer and, for the two children
    ordered (far, near), their ids, entry distances and whether each is hit (0/1).
    """
    alive = sp > 0
    top = (sp - 1).clamp_min(0)
    node = stack[ar, top]
    tn = stack_t[ar, top]
    sp = sp - alive.long()
    live = alive & (tn <= tbest)
    c0 = child[node]
    leaf = live & (c0 < 0)
    bx = cbox[node]  # (n, 2, 2, 3)
    oi, ii = o[:, None], inv[:, None]
    ta = (bx[:, :, 0] - oi) * ii
    tb = (bx[:, :, 1] - oi) * ii
    tnear = torch.minimum(ta, tb).amax(-1).maximum(tmin[:, None])
    tfar = torch.maximum(ta, tb).amin(-1).minimum(tbest[:, None])
    h = (tnear <= tfar) & (live & ~leaf)[:, None]  # (n, 2)
    near_first = tnear[:, 0] <= tnear[:, 1]
    far = near_first.long()  # index of the far child
    hf = h.gather(1, far[:, None])[:, 0].long()
    hn = h.gather(1, (1 - far)[:, None])[:, 0].long()
    ft = tnear.gather(1, far[:, None])[:, 0]
    nt = tnear.gather(1, (1 - far)[:, None])[:, 0]
    return node, leaf, sp, c0 + far, ft, c0 + 1 - far, nt, hf, hn


def compile_default() -> bool:
    """MCRENDER_COMPILE=1 or jit (mcrender.fused): the threaded traversal through torch.compile."""
    from ..fused import mode
    return mode() in ("on", "jit")


class TorchBVH:
    """Closest-hit and any-hit queries against a triangle soup through a binned-SAH BVH.

    compile=True (or MCRENDER_COMPILE=1) runs the threaded traversal through torch.compile: 4-7x
    faster than eager after a one-time compilation (~25 s, ~7 s with inductor's disk cache warm).
    traversal: 'threaded' (stackless; default when compiled) or 'stack' (eager only, the eager
    default); both return the same hits.
    """

    name = "torch"

    def __init__(self, v0: Tensor, v1: Tensor, v2: Tensor, leaf_size: int = 4, compile: bool | None = None,
                 traversal: str | None = None):
        device = v0.device
        use = compile_default() if compile is None else compile
        traversal = traversal or ("threaded" if use else "stack")
        if traversal not in ("threaded", "stack"):
            raise InputError(f"unknown BVH traversal {traversal!r}; choose 'threaded' or 'stack'")
        if traversal == "stack" and use:
            raise InputError("the 'stack' traversal runs eagerly; compile=True needs traversal='threaded'")
        self.traversal = traversal
        if traversal == "threaded":
            self.threaded = threaded_bvh.build_threaded(v0, v1, v2).to(device)
            self._steps = threaded_bvh.compiled_steps() if use else threaded_bvh.traversal_steps
            return
        self.bvh: FlatBVH = build_bvh(v0, v1, v2, leaf_size=leaf_size).to(device)
        b = self.bvh
        L = b.max_leaf
        is_leaf = b.child < 0
        # children's boxes stored with their parent: one gather per interior visit
        c0 = b.child.clamp_min(0)
        box = torch.stack([b.lo, b.hi], 1)  # (M, 2, 3)
        self.root_box = box[0:1]
        self.cbox = torch.stack([box[c0], box[(c0 + 1).clamp_max(box.shape[0] - 1)]], 1)  # (M, 2, 2, 3)
        # leaves: compact id and a (leaves, L) table of triangle ids (-1 padded) with vertices
        self.leaf_id = torch.cumsum(is_leaf.long(), 0) - 1
        ls, lc = b.start[is_leaf], b.count[is_leaf]
        slot = ls[:, None] + torch.arange(L, device=device)[None, :]
        ok = torch.arange(L, device=device)[None, :] < lc[:, None]
        self.leaf_tris = torch.where(ok, b.order[slot.clamp_max(b.order.numel() - 1)], torch.full_like(slot, -1))
        tri = torch.stack([v0, v1, v2], 1).detach()  # (F, 3, 3)
        lv = tri[self.leaf_tris.clamp_min(0)]  # (leaves, L, 3, 3)
        # padded slots get a degenerate triangle far away: never hit, no masking needed
        self.leaf_v = torch.where(ok[:, :, None, None], lv, torch.full_like(lv, 3e30))
        self.child = b.child

    # -- public contract -------------------------------------------------------------
    def intersect(self, rays: Rays) -> Hits:
        return self._traverse(rays, any_hit=False)

    def occluded(self, rays: Rays) -> Tensor:
        """(N,) bool: is there any hit in [tmin, tmax]?"""
        return self._traverse(rays, any_hit=True).valid

    # -- traversal ------------------------------------------------------------------------
    def _traverse(self, rays: Rays, any_hit: bool) -> Hits:
        threaded = self.traversal == "threaded"
        batch = threaded_bvh.CHUNK if threaded else STACK_CHUNK
        if len(rays) > batch and rays.o.device.type == "cpu":
            # CPU batches whose traversal state stays in cache (1.25x for the stack traversal)
            return Hits.cat([self._traverse(rays.index(slice(s, s + batch)), any_hit)
                             for s in range(0, len(rays), batch)])
        if threaded:
            return threaded_bvh.traverse_threaded(self.threaded, rays, any_hit, self._steps)
        N = len(rays)
        dev = rays.o.device
        out = Hits.empty(N, dev, rays.o.dtype)
        t_out, p_out, u_out, v_out = out.t, out.prim, out.u, out.v
        if N == 0:
            return out
        S = self.bvh.depth + 3
        o = rays.o.detach()
        d = rays.d.detach()
        perm, Sx, Sy, Sz = ray_shear(d)
        inv = safe_inv(d)
        tmin = rays.tmin.detach()
        tbest = rays.tmax.detach().clone()
        rid = torch.arange(N, device=dev)
        stack = torch.zeros(N, S, dtype=torch.long, device=dev)
        stack_t = torch.zeros(N, S, dtype=o.dtype, device=dev)
        prim = torch.full((N,), -1, dtype=torch.long, device=dev)
        bu = torch.zeros(N, dtype=o.dtype, device=dev)
        bv = torch.zeros(N, dtype=o.dtype, device=dev)
        t0, t1 = self._slab(o, inv, self.root_box, tmin, tbest)
        sp = (t0 <= t1).long()
        stack_t[:, 0] = t0
        child, cbox, leaf_id, leaf_tris, leaf_v = self.child, self.cbox, self.leaf_id, self.leaf_tris, self.leaf_v
        ar = torch.arange(N, device=dev)
        while True:
            alive = sp > 0
            n_alive = int(alive.sum())
            if n_alive == 0:
                break
            if n_alive < 0.5 * rid.numel():  # compact: write back finished rays, keep the rest
                done = ~alive
                di = rid[done]
                t_out[di] = tbest[done]; p_out[di] = prim[done]; u_out[di] = bu[done]; v_out[di] = bv[done]
                keep = alive.nonzero()[:, 0]
                rid, o, inv, perm, Sx, Sy, Sz, tmin, tbest, stack, stack_t, sp, prim, bu, bv = (
                    x[keep] for x in (rid, o, inv, perm, Sx, Sy, Sz, tmin, tbest, stack, stack_t,
                                      sp, prim, bu, bv))
                alive = torch.ones_like(sp, dtype=torch.bool)
                ar = torch.arange(sp.numel(), device=dev)
            node, leaf, sp, fn, ft, nn, nt, hf, hn = _pop_and_test(stack, stack_t, sp, ar, o, inv, tmin,
                                                                   tbest, child, cbox)
            # push the far child first, the near one on top; unconditional writes above the top
            # of the stack are harmless (sp only advances past a slot that holds a hit child)
            stack[ar, sp] = fn
            stack_t[ar, sp] = ft
            s2 = sp + hf
            stack[ar, s2] = nn
            stack_t[ar, s2] = nt
            sp = s2 + hn
            # ---- leaves: watertight test against every slot
            lm = leaf.nonzero()[:, 0]
            if lm.numel():
                lid = leaf_id[node[lm]]
                tv = leaf_v[lid]  # (m, L, 3, 3)
                hit, t, uu, vv = watertight(o[lm, None], perm[lm, None], Sx[lm, None], Sy[lm, None],
                                            Sz[lm, None], tv[..., 0, :], tv[..., 1, :], tv[..., 2, :],
                                            tmin[lm, None], tbest[lm, None])
                tb, k = t.min(-1)
                better = torch.isfinite(tb) if any_hit else tb < tbest[lm]
                sel = lm[better]
                if sel.numel():
                    kb = k[better]
                    tbest[sel] = tb[better]
                    prim[sel] = leaf_tris[lid[better], kb]
                    bu[sel] = uu[better, kb]
                    bv[sel] = vv[better, kb]
                    if any_hit:
                        sp[sel] = 0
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

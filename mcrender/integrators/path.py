"""`path`: the notes' Algorithm 2 (Kajiya-style path tracing, no branching) with next-event
estimation and MIS, pure direction sampling, or pure light sampling; Russian roulette by the
surface albedo (the notes' rule, eq. 8-12) or by throughput (pbrt / Mitsuba:
q = min(max(β) η², 0.95) from rr_depth on). max_depth counts like Mitsuba 3.

Direct lighting at each vertex is eq. (15) with the continuation direction as its one direction
sample: `n_light` light samples per vertex (counts n_light : 1 in the MIS weights), or, with
`one_sample`, one technique per vertex chosen with probability `light_prob` (weights w_k / c_k).
`n_dir > 1` would branch the path: that is the `distribution` integrator, and is refused here.
"""
from __future__ import annotations

from typing import NamedTuple, Optional

import torch
from torch import Tensor

from ..errors import ConfigError
from ..estimators.direct import (
    closest_hits,
    closest_hits_and_occluded,
    light_sample_setup,
    light_unshadowed,
    mean_over,
    nonfinite,
    shadowed,
)
from ..estimators.heuristics import mis_weight
from ..estimators.techniques import fuses_bsdf_stages, sample_direction_from
from ..fused import fused
from ..geometry.interaction import spawn_ray
from ..registry import INTEGRATORS, Param
from ..samplers.base import Slot
from ..shading import ShadingPoint, shading_frame
from ..types import Hits, Interaction, Rays, take
from ..vecmath import put, rows_where
from .base import RR_RULES, Integrator, depth_param, estimator_param
from .contract import LiStats, maybe_any
from .roulette import roulette


@INTEGRATORS.register
class PathIntegrator(Integrator):
    """Path tracing (Algorithm 2) with next-event estimation, MIS and Russian roulette."""

    name = "path"
    parameters = (estimator_param("mis"), depth_param(-1),
                  Param("rr", "str", "throughput", choices=RR_RULES, doc="Russian roulette rule"),
                  Param("rr_depth", "int", 5, 0, None, doc="depth from which roulette applies"))

    def __init__(self, estimator=None, max_depth: int = -1, rr: str = "throughput", rr_depth: int = 5):
        super().__init__(estimator, max_depth)
        if rr not in RR_RULES:
            raise ConfigError(f"rr must be one of {RR_RULES}, got {rr!r}")
        if not isinstance(rr_depth, int) or rr_depth < 0:
            raise ConfigError(f"rr_depth must be an integer >= 0, got {rr_depth!r}")
        if rr == "none" and max_depth == -1:
            raise ConfigError("rr: none with max_depth: -1 never ends a path inside a closed scene; "
                              "give a finite max_depth or a roulette rule")
        cfg = self.estimator
        if cfg.dir_samples > 1:
            raise ConfigError(f"estimator n_dir = {cfg.n_dir}: the path tracer continues each vertex with one "
                              "direction sample; several direction samples per vertex branch the path: use "
                              "the 'distribution' integrator")
        self.rr, self.rr_depth = rr, rr_depth

    def describe(self):
        return {**super().describe(), "rr": self.rr, "rr_depth": self.rr_depth}

    def Li(self, scene, rays, sampler, stats=None):
        """Radiance along camera rays (N, 3) and LiStats.

        Each loop iteration traces the current rays, adds the emission they found (MIS-weighted
        against light sampling from the previous vertex), then at the new vertices adds
        next-event estimation, samples the continuation and plays Russian roulette. A
        non-finite value is counted by cause and depth and makes its camera sample NaN (the
        render loop drops it); the path stops there. The tensor math between ray queries is
        three stages (`_arrive`, `light_sample_setup`, `_continue`), or one that joins them
        (`_vertex`, see VERTEX_STAGE), run fused under mcrender.fused; random numbers are drawn
        here, outside them.
        """
        cfg = self.estimator
        direction = cfg.direction or "bsdf"            # technique of the continuation
        nee = cfg.light is not None and not scene.lights.empty
        mis = nee and cfg.heuristic is not None
        one = mis and cfg.one_sample                   # one-sample MIS: one technique per vertex
        c_l = cfg.light_prob if one else float(cfg.n_light)       # light technique: count / prob.
        c_d = 1.0 - cfg.light_prob if one else 1.0                 # direction technique
        weigh = _EmissionWeight(nee, mis, one, c_l, c_d, cfg.light, cfg.heuristic, tuple(cfg.mis_options.items()))
        n = len(rays)
        dev, dt = rays.o.device, rays.o.dtype
        stats = (stats or LiStats()).begin(n, dev)
        nan3 = torch.full((1, 3), float("nan"), device=dev, dtype=dt)
        L = torch.zeros(n, 3, device=dev, dtype=dt)    # radiance of each camera sample (set as its path ends)
        Lp = torch.zeros(n, 3, device=dev, dtype=dt)   # radiance gathered by each live path (rows of idx)
        β = torch.ones(n, 3, device=dev, dtype=dt)     # path throughput f cos / p products
        η = torch.ones(n, device=dev, dtype=dt)        # relative IOR crossed (roulette's η²)
        idx = torch.arange(n, device=dev)              # camera sample of each live path
        # previous vertex: position, direction pdf, delta lobe?, direction technique chosen?
        # (placeholders for camera rays, whose emission takes weight 1: see _arrive's `first`)
        yes = torch.ones_like(η, dtype=torch.bool)
        prev = (torch.zeros_like(rays.o), torch.zeros_like(η), yes, yes)
        rr_rule = self.rr if self.rr != "none" else None
        # rays that leave a scene without an environment find no emission and end: they are
        # dropped before their (empty) vertices are built (else: below, with the other ends)
        drop_escaped = getattr(scene.lights, "env", True) is None
        # the vertex's three stages as one (`_vertex`) where each vertex takes one light sample
        # and its rows are all hits (no environment, and a scene whose closest hits are Hits: the
        # escaped rays' rows are dropped first) whose BSDFs run fused; not in strict renders,
        # which name each bad emission value (fused.is_warm keeps their packages apart)
        one_stage = (VERTEX_STAGE and nee and not one and cfg.n_light == 1 and drop_escaped and not stats.strict
                     and hasattr(scene, "intersect") and hasattr(scene, "interaction")
                     and fuses_bsdf_stages(scene) and fuses_bsdf_stages(scene, sampling=True))
        def end(rows: Tensor) -> None:
            # the paths at these rows end: their radiance is final (each camera sample's path
            # ends once, so writing it equals adding it: the same bits, without index_add_)
            put(L, take(idx, rows), take(Lp, rows))

        cap = None                                     # camera samples voided by the depth cap
        depth = 0
        hits = closest_hits(scene, rays) if n else None  # (later depths: traced with the shadow rays, below)
        traced = n                                     # rays traced at this depth
        alive = None  # (rows,) bool: the survivors where the last compaction was left to the one below
        while idx.numel():
            stats.rays_per_depth.append(traced)
            live, live_of = idx, alive                 # camera samples of the paths at this depth (where live_of)
            if drop_escaped and isinstance(hits, Hits):
                hit = hits.valid if alive is None else hits.valid & alive
                alive = None
                h = rows_where(hit)
                if h.numel() < hit.numel():
                    end(rows_where(~hit))
                    rays, hits, β, η, idx = rays.index(h), hits.index(h), take(β, h), take(η, h), take(idx, h)
                    Lp, prev = take(Lp, h), tuple(take(x, h) for x in prev)
            first = torch.tensor(depth == 0)  # (a CPU scalar: reading it is no device sync)
            # roulette at this depth? (without it: u = 0 survives q = 1; a tensor flag keeps one
            # graph for all depths) The throughput rule runs at every depth with q = 1 before
            # rr_depth (one graph); the albedo rule only where it applies (a BSDF need not know
            # its albedo otherwise)
            rr = rr_rule is not None and depth >= self.rr_depth
            rule = rr_rule if rr or rr_rule == "throughput" else None
            if one_stage and isinstance(hits, Hits) and self.continues(depth):
                # ---------------------- the vertex as one stage ----------------------
                # (emission, next-event estimation and the continuation of every row in one
                # pass, `_vertex`; the numbers drawn for all rows first, in the order of the
                # separate stages below)
                m = idx.numel()
                slot = Slot.of(idx, depth)
                u_light = sampler.next_1d(m, "light_choice", slot), sampler.next_2d(m, "light_point", slot)
                u_dir = sampler.next_1d(m, "lobe", slot), sampler.next_2d(m, "direction", slot)
                u_rr = sampler.next_1d(m, "roulette", slot) if rr else torch.zeros_like(η)
                β_v = β                                        # (the light sample's throughput)
                (p, mat, Lp, bad_e, c_nee, shadow, pdf, delta, β, η, bad_w, bad_pdf, bad_q, bad, survive,
                 rays) = _vertex(scene, rays, hits, prev, first, weigh, β, Lp, η, u_light, cfg,
                                 1.0 if mis else 0.0, direction, u_dir, rule, torch.tensor(rr), u_rr)  # (fused)
                stats.record("emission", depth, bad_e, idx, technique=direction)
                pending = (c_nee, β_v, None, mat, None)
                pick_dir = torch.ones(m, dtype=torch.bool, device=dev)
            else:
                # ---------------------- emission found by the previous direction sample ------
                si, Le, mat, frame, wo_local, Lp, bad_e, keep, wo = _arrive(scene, rays, hits, prev, first, weigh, β,
                                                                             Lp)  # (fused)
                stats.record("emission", depth, bad_e, idx, technique=direction, x=β * Le if stats.strict else None)
                # ---------------------- continue? ----------------------
                if not self.continues(depth):
                    if self.max_depth < 0:  # the safety cap of "unlimited": drop and count, never truncate
                        live = live if live_of is None else take(live, rows_where(live_of))
                        stats.count("depth_cap", depth, live.numel())
                        stats.flagged.index_add_(0, live, torch.ones_like(live, dtype=torch.int32))
                        cap = live  # (voided below, once every path's radiance is written)
                    break
                k = rows_where(keep)  # (keep: a valid vertex and some β > 0, from _arrive)
                if k.numel() == 0:
                    break
                if k.numel() < keep.numel():
                    end(rows_where(~keep))
                    si, wo, β, η, idx, mat = si.index(k), take(wo, k), take(β, k), take(η, k), take(idx, k), take(mat, k)
                    frame, wo_local, Lp = frame.index(k), take(wo_local, k), take(Lp, k)
                sp = ShadingPoint(si, wo, mat, frame, wo_local, Slot.of(idx, depth))
                m = len(sp)
                # ---------------------- next-event estimation (eq. 15) ----------------------
                # (the unshadowed contributions now; their shadow rays are traced with the
                # continuation rays in one pass, below: `pending` holds the contributions, the shadow
                # rays, and the throughput, camera samples and materials of their vertices, with how
                # a vertex's samples combine)
                pick_dir = torch.ones(m, dtype=torch.bool, device=dev)
                pending = shadow = None
                if nee and one:
                    pick_dir = sampler.next_1d(m, "technique", sp.slot) >= c_l
                    sub = rows_where(~pick_dir)
                    c_nee, shadow = light_unshadowed(scene, sp.index(sub), sampler, cfg, n_light=c_l, n_dir=c_d)
                    pending = (c_nee, take(β, sub), sub, take(sp.mat, sub), lambda c: c / c_l)
                elif nee:
                    nl = cfg.n_light
                    c_nee, shadow = light_unshadowed(scene, sp.repeat(nl), sampler, cfg, n_light=nl,
                                                     n_dir=1.0 if mis else 0.0)
                    pending = (c_nee, β, None, sp.mat, (lambda c: mean_over(c, nl)) if nl > 1 else None)
                # ---------------------- sample the continuation; roulette ----------------------
                u_dir = sampler.next_1d(m, "lobe", sp.slot), sampler.next_2d(m, "direction", sp.slot)
                u_rr = sampler.next_1d(m, "roulette", sp.slot) if rr else torch.zeros_like(η)
                pdf, delta, β, η, bad_w, bad_pdf, bad_q, bad, survive, rays = _continue(
                    scene, sp, direction, u_dir, β, η, rule, torch.tensor(rr), u_rr)  # (fused)
                p, mat = si.p, sp.mat
            stats.record("bsdf_weight", depth, bad_w, idx, mat, direction, β)
            stats.record("bsdf_pdf", depth, bad_pdf, idx, mat, direction, pdf)
            if rr:  # (a throughput already counted as non-finite is not counted again)
                stats.record("roulette", depth, bad_q, idx, mat, self.rr)
            # a non-finite throughput or roulette probability ends the path and voids its sample
            if maybe_any(bad):
                Lp = torch.where(bad[:, None], nan3, Lp)
            s = rows_where(survive)
            prev = (p, pdf, delta, pick_dir)
            traced = s.numel()
            compact = s.numel() < survive.numel()
            if compact and DEFER_ENDED_ROWS and drop_escaped and s.numel() and isinstance(hits, Hits):
                # (no environment: the next depth drops the escaped rays' rows anyway, so these
                # rows go with them, one compaction instead of two; their rays have an empty
                # interval from _continue, no query; Cornell box, 16 spp: 416 row gathers
                # instead of 652)
                compact, alive = False, survive
            if compact:  # (the rows of idx and Lp after the shadow rays' contributions, below)
                rays, β, η = rays.index(s), take(β, s), take(η, s)
                prev = tuple(take(x, s) for x in prev)
            # ---------------------- trace: continuation and shadow rays, one pass ----------------
            # (no continuation rays left: the shadow rays alone)
            hits, occ = closest_hits_and_occluded(scene, rays if s.numel() else None, shadow)
            if pending is not None:
                c_nee, β_v, rows_v, mat_v, per_vertex = pending   # (rows_v: None for every row)
                if rows_v is None and per_vertex is None:  # (one light sample at every vertex: fused)
                    Lp, bad_l = _add_light(Lp, β_v, c_nee, occ)
                    stats.record("light_sample", depth, bad_l, idx, mat_v, f"light ({cfg.light})",
                                 x=β_v * shadowed(c_nee, occ) if stats.strict else None)
                else:
                    c = β_v * (per_vertex or (lambda x: x))(shadowed(c_nee, occ))
                    stats.check("light_sample", depth, c, idx if rows_v is None else take(idx, rows_v), mat_v,
                                f"light ({cfg.light})")
                    Lp = Lp + c if rows_v is None else Lp.index_add(0, rows_v, c)
            if compact:
                end(rows_where(~survive))
                idx, Lp = take(idx, s), take(Lp, s)
            depth += 1
        if idx.numel():  # (the paths still live where the loop stopped)
            put(L, idx, Lp)
        if cap is not None:
            L.index_add_(0, cap, nan3.expand(cap.numel(), 3))
        return L, stats.finish()


# Emission, next-event estimation and the continuation of a vertex in one stage where Li can
# (`_vertex`): the shading point is read once instead of written and read twice. The same
# images, counts and rays per depth where every vertex is kept (its numbers are drawn for all
# rows, before _arrive knows which are kept): False (tests, A/B timings) takes the three stages.
VERTEX_STAGE = True

# Without an environment, the rows of paths that end at a vertex leave with the next depth's
# escaped rays (one compaction a depth; see Li). The same images, rays per depth and counts
# either way: False (tests, A/B timings) compacts them out before the trace, as the
# environment's case does.
DEFER_ENDED_ROWS = True


class _EmissionWeight(NamedTuple):
    """How emission found by a direction sample is weighted (fixed per render)."""

    nee: bool            # light sampling runs at the vertices
    mis: bool            # ... and competes with direction sampling by MIS
    one: bool            # one-sample MIS: one technique per vertex
    c_l: float           # light technique: sample count (or selection probability)
    c_d: float           # direction technique: count (or probability)
    light: Optional[str]  # light sampling mode
    heuristic: Optional[str]
    mis_options: tuple   # (name, value) pairs of the heuristic's options


@fused
def _arrive(scene, rays: Rays, hits, prev, first: Tensor, weigh: _EmissionWeight, β: Optional[Tensor] = None,
            Lp: Optional[Tensor] = None):
    """The vertices the rays found and what they see (a fused stage).

    prev: (p, pdf, is_delta, chosen) of the previous vertex: its position, the density of the
    direction sampled there, whether that lobe was a delta (camera rays: yes) and whether the
    direction technique was chosen (one-sample MIS); first: 0-d bool, camera rays (their
    emission takes weight 1; compiled, the weight is formed and replaced, one graph for all
    depths). hits: Hits, or the Interaction of a scene that only offers `trace`. Returns the
    interaction si, the emission Le (N, 3) MIS-weighted against light sampling from prev, the
    material index, the shading frame and wo in it (built for every lane; the caller compacts).
    With the paths' throughput β (N, 3) and radiance so far Lp (N, 3): also Lp + β Le, the
    mask of the rows whose contribution β Le is not finite (N,), for the caller to count, the
    rows whose path goes on (a valid vertex and β > 0 in some channel, NaN included) and wo = -d.
    """
    si = hits if isinstance(hits, Interaction) else scene.interaction(rays, hits)
    d = rays.d
    Le = torch.where(si.valid[:, None], scene.lights.emitted(si, -d), scene.lights.environment(d))
    if weigh.nee and (torch.compiler.is_compiling() or not bool(first)):
        prev_p, prev_pdf, prev_delta, prev_dir = prev
        if weigh.mis:
            p_light = scene.lights.pdf_li(prev_p, d, si, mode=weigh.light)
            w = mis_weight(pdf=prev_pdf, count=weigh.c_d, is_delta=prev_delta, other_pdfs=[p_light],
                           other_counts=[weigh.c_l], heuristic=weigh.heuristic, **dict(weigh.mis_options))
            if weigh.one:  # w_d / c_d where the direction technique was chosen; deltas always count
                w = torch.where(prev_delta, torch.ones_like(w), torch.where(prev_dir, w / weigh.c_d, 0.0))
        else:  # light sampling alone: emission counts only behind delta lobes
            w = prev_delta.to(Le.dtype)
        w = torch.where(first.to(w.device, non_blocking=True), torch.ones_like(w), w)
        Le = Le * w[:, None]
    mat = scene.material(si)
    frame = shading_frame(si)
    if β is None:
        return si, Le, mat, frame, frame.to_local(-d)
    contrib = β * Le
    b = β.detach()  # (its largest channel, NaN if one is: two elementwise maxima, not amax(-1))
    keep = si.valid & (torch.maximum(torch.maximum(b[:, 0], b[:, 1]), b[:, 2]) > 0)
    wo = -d
    return si, Le, mat, frame, frame.to_local(wo), Lp + contrib, nonfinite(contrib), keep, wo


@fused(when=lambda scene, *a, **k: fuses_bsdf_stages(scene) and fuses_bsdf_stages(scene, sampling=True))
def _vertex(scene, rays: Rays, hits, prev, first: Tensor, weigh: _EmissionWeight, β: Tensor, Lp: Tensor, η: Tensor,
            u_light, cfg, n_dir: float, direction: str, u_dir, rule: Optional[str], rr: Tensor, u_rr: Tensor):
    """`_arrive`, `light_sample_setup` (one light sample a vertex) and `_continue` as one fused
    stage: the vertices the rays found, the emission they see, their light sample and their
    continuation, for every row (a row that _arrive does not keep gets no light sample, no
    continuation and no counts: zero, an empty shadow interval, survive False).

    u_light: the light choice (N,) and point (N, 2) uniforms; n_dir: the direction technique's
    count in the light sample's MIS weight (0: none competes); the rest as in the three stages.
    Returns the vertex positions (N, 3), the materials (N,), Lp + β Le, the emission's non-finite
    mask, the light sample's unshadowed contribution (N, 3) and shadow rays, then _continue's
    results (pdf, delta, β, η, bad_w, bad_pdf, bad_q, bad, survive, rays)."""
    si, Le, mat, frame, wo_local, Lp, bad_e, keep, wo = _arrive(scene, rays, hits, prev, first, weigh, β, Lp)
    sp = ShadingPoint(si, wo, mat, frame, wo_local)
    c, shadow = light_sample_setup(scene, sp, *u_light, cfg, 1, n_dir)
    c = torch.where(keep[:, None], c, 0.0)
    none = torch.full_like(shadow.tmax, -1.0)
    shadow = Rays(shadow.o, shadow.d, shadow.tmin, torch.where(keep, shadow.tmax, none))
    pdf, delta, β, η, bad_w, bad_pdf, bad_q, bad, survive, rays = _continue(scene, sp, direction, u_dir, β, η, rule,
                                                                            rr, u_rr)
    bad_w, bad_pdf, bad_q, bad, survive = bad_w & keep, bad_pdf & keep, bad_q & keep, bad & keep, survive & keep
    rays = Rays(rays.o, rays.d, rays.tmin, torch.where(keep, rays.tmax, none))
    return si.p, mat, Lp, bad_e, c, shadow, pdf, delta, β, η, bad_w, bad_pdf, bad_q, bad, survive, rays


@fused
def _add_light(Lp: Tensor, β: Tensor, c: Tensor, occluded: Tensor):
    """The paths' radiance Lp (N, 3) plus their one light sample's contribution β c where its
    shadow ray is unoccluded (occluded (N,) bool), and the mask of the rows whose contribution
    is not finite (N,) (a fused stage)."""
    c = β * shadowed(c, occluded)
    return Lp + c, nonfinite(c)


# (fused where masking the materials is cheap, else grouped by material, eager:
# BSDFTable.sampling_fuses_well)
@fused(when=lambda scene, *a, **k: fuses_bsdf_stages(scene, sampling=True))
def _continue(scene, sp: ShadingPoint, direction: str, u_dir, β: Tensor, η: Tensor, rule: Optional[str],
              rr: Tensor, u_rr: Tensor):
    """Sample the continuation at each vertex and play Russian roulette (a fused stage).

    u_dir: the lobe (N,) and direction (N, 2) uniforms; rule: the roulette rule ('albedo':
    decided before sampling, 'throughput': after) or None; rr: 0-d bool, whether it applies at
    this depth (else q = 1); u_rr: its uniforms (N,).
    Returns the BSDF sample's pdf and delta flags (the rest of it enters β, η and the rays:
    not returned, as results it would cost each row ~30 bytes of writes), the new throughput
    and IOR product, the masks of non-finite weights, pdfs and roulette probabilities (each
    counted only where the previous ones were finite) and their union, the survivors and the
    continuation rays (an empty interval, tmax = -1, where the path ends: no intersector work if
    the caller keeps their rows)."""
    q = None                                   # survival probability (None: no roulette rule)
    if rule == "albedo":
        q = scene.bsdf_table.albedo(sp).amax(-1).clamp(0, 1)
    bs = sample_direction_from(scene, sp, direction, *u_dir)
    β = β * bs.weight
    η = η * bs.eta
    bad_w = nonfinite(β)
    bad_pdf = ~bad_w & ~torch.isfinite(bs.pdf)
    bad = bad_w | bad_pdf
    if rule == "throughput":
        q = (β.detach().amax(-1) * η * η).clamp(max=0.95)
    if q is not None:
        q = torch.where(rr.to(q.device, non_blocking=True), q, torch.ones_like(q))
        bad_q = ~bad & ~torch.isfinite(q)
        bad = bad | bad_q
        β, survive = roulette(β, q, u_rr)
    else:
        bad_q = torch.zeros_like(bad)
        survive = torch.ones_like(bad)
    survive = survive & (bs.pdf > 0) & (β.detach().amax(-1) > 0) & ~bad
    rays = spawn_ray(sp.si, bs.wi)
    rays = Rays(rays.o, rays.d, rays.tmin, torch.where(survive, rays.tmax, torch.full_like(rays.tmax, -1.0)))
    return bs.pdf, bs.is_delta, β, η, bad_w, bad_pdf, bad_q, bad, survive, rays

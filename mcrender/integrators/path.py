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

import torch

from ..errors import ConfigError
from ..estimators.direct import light_contribution, mean_over
from ..estimators.heuristics import mis_weight
from ..estimators.techniques import sample_direction
from ..geometry.interaction import spawn_ray
from ..registry import INTEGRATORS, Param
from ..samplers.base import Slot
from ..shading import ShadingPoint
from .base import RR_RULES, Integrator, depth_param, estimator_param
from .contract import LiStats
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
        render loop drops it); the path stops there.
        """
        cfg = self.estimator
        direction = cfg.direction or "bsdf"            # technique of the continuation
        nee = cfg.light is not None and not scene.lights.empty
        mis = nee and cfg.heuristic is not None
        one = mis and cfg.one_sample                   # one-sample MIS: one technique per vertex
        c_l = cfg.light_prob if one else float(cfg.n_light)       # light technique: count / prob.
        c_d = 1.0 - cfg.light_prob if one else 1.0                 # direction technique
        mis_kw = cfg.mis_options
        n = len(rays)
        dev, dt = rays.o.device, rays.o.dtype
        stats = (stats or LiStats()).begin(n, dev)
        nan3 = torch.full((1, 3), float("nan"), device=dev, dtype=dt)
        L = torch.zeros(n, 3, device=dev, dtype=dt)    # radiance of each camera sample
        β = torch.ones(n, 3, device=dev, dtype=dt)     # path throughput f cos / p products
        η = torch.ones(n, device=dev, dtype=dt)        # relative IOR crossed (roulette's η²)
        idx = torch.arange(n, device=dev)              # camera sample of each live path
        prev_p, prev_pdf = None, None                  # previous vertex and its direction pdf
        prev_delta = torch.ones(n, dtype=torch.bool, device=dev)  # previous lobe was a delta
        prev_dir = torch.ones(n, dtype=torch.bool, device=dev)    # ... and served as direction sample
        depth = 0
        while idx.numel():
            stats.rays_per_depth.append(idx.numel())
            si = scene.trace(rays)
            d = rays.d
            # ---------------------- emission found by the previous direction sample --------------
            Le = torch.where(si.valid[:, None], scene.lights.emitted(si, -d), scene.lights.environment(d))
            if depth > 0 and nee:
                if mis:
                    p_light = scene.lights.pdf_li(prev_p, d, si, mode=cfg.light)
                    w = mis_weight(pdf=prev_pdf, count=c_d, is_delta=prev_delta, other_pdfs=[p_light],
                                   other_counts=[c_l], heuristic=cfg.heuristic, **mis_kw)
                    if one:  # w_d / c_d where the direction technique was chosen; deltas always count
                        w = torch.where(prev_delta, torch.ones_like(w), torch.where(prev_dir, w / c_d, 0.0))
                else:  # light sampling alone: emission counts only behind delta lobes
                    w = prev_delta.to(dt)
                Le = Le * w[:, None]
            contrib = β * Le
            stats.check("emission", depth, contrib, idx, technique=direction)
            L.index_add_(0, idx, contrib)
            # ---------------------- continue? ----------------------
            if not self.continues(depth):
                if self.max_depth < 0:  # the safety cap of "unlimited": drop and count, never truncate
                    stats.count("depth_cap", depth, idx.numel())
                    stats.flagged.index_add_(0, idx, torch.ones_like(idx, dtype=torch.int32))
                    L.index_add_(0, idx, nan3.expand(idx.numel(), 3))
                break
            keep = si.valid & (β.detach().amax(-1) > 0)
            k = keep.nonzero()[:, 0]
            if k.numel() == 0:
                break
            if k.numel() < keep.numel():
                si, d, β, η, idx = si.index(k), d[k], β[k], η[k], idx[k]
            sp = ShadingPoint.make(si, -d, scene.material(si), Slot.of(idx, depth))
            m = len(sp)
            # ---------------------- next-event estimation (eq. 15) ----------------------
            pick_dir = torch.ones(m, dtype=torch.bool, device=dev)
            if nee and one:
                pick_dir = sampler.next_1d(m, "technique", sp.slot) >= c_l
                sub = (~pick_dir).nonzero()[:, 0]
                c = light_contribution(scene, sp.index(sub), sampler, cfg, n_light=c_l, n_dir=c_d) / c_l
                c = β[sub] * c
                stats.check("light_sample", depth, c, idx[sub], sp.mat[sub], f"light ({cfg.light})")
                L.index_add_(0, idx[sub], c)
            elif nee:
                nl = cfg.n_light
                c = light_contribution(scene, sp.repeat(nl), sampler, cfg, n_light=nl, n_dir=1.0 if mis else 0.0)
                c = β * mean_over(c, nl)
                stats.check("light_sample", depth, c, idx, sp.mat, f"light ({cfg.light})")
                L.index_add_(0, idx, c)
            # ---------------------- Russian roulette by albedo: decided before sampling ----------
            q = None                                   # survival probability (None: no roulette)
            if self.rr == "albedo" and depth >= self.rr_depth:
                q = scene.bsdf_table.albedo(sp).amax(-1).clamp(0, 1)
            # ---------------------- sample the continuation ----------------------
            bs = sample_direction(scene, sp, direction, sampler)
            β = β * bs.weight
            η = η * bs.eta
            bad = stats.check("bsdf_weight", depth, β, idx, sp.mat, direction)
            bad = bad | stats.check("bsdf_pdf", depth, torch.where(bad, 0.0, bs.pdf), idx, sp.mat, direction)
            if self.rr == "throughput" and depth >= self.rr_depth:
                q = (β.detach().amax(-1) * η * η).clamp(max=0.95)
            if q is not None:  # (a throughput already counted as non-finite is not counted again)
                bad = bad | stats.check("roulette", depth, torch.where(bad, 0.0, q), idx, sp.mat, self.rr)
                β, survive = roulette(β, q, sampler.next_1d(m, "roulette", sp.slot))
            else:
                survive = torch.ones(m, dtype=torch.bool, device=dev)
            # a non-finite throughput or roulette probability ends the path and voids its sample
            L.index_add_(0, idx, torch.where(bad[:, None], nan3, 0.0))
            survive = survive & (bs.pdf > 0) & (β.detach().amax(-1) > 0) & ~bad
            s = survive.nonzero()[:, 0]
            rays = spawn_ray(si, bs.wi)
            prev_p, prev_pdf, prev_delta, prev_dir = si.p, bs.pdf, bs.is_delta, pick_dir
            if s.numel() < survive.numel():
                rays, β, η, idx = rays.index(s), β[s], η[s], idx[s]
                prev_p, prev_pdf, prev_delta, prev_dir = prev_p[s], prev_pdf[s], prev_delta[s], prev_dir[s]
            depth += 1
        return L, stats.finish()

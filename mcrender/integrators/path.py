"""`path`: the notes' Algorithm 2 (Kajiya-style path tracing, no branching) with next-event
estimation and MIS, pure direction sampling, or pure light sampling; Russian roulette by the
surface albedo (the notes' rule, eq. 8-12) or by throughput (pbrt / Mitsuba:
q = min(max(β) η², 0.95) from rr_depth on). max_depth counts like Mitsuba 3.
"""
from __future__ import annotations

import torch

from ..errors import ConfigError
from ..estimators.direct import light_contribution
from ..estimators.heuristics import mis_weight
from ..estimators.techniques import sample_direction
from ..geometry.interaction import spawn_ray
from ..registry import INTEGRATORS, Param
from ..shading import ShadingPoint
from .base import RR_RULES, Integrator, depth_param, estimator_param
from .contract import LiStats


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
        self.rr, self.rr_depth = rr, rr_depth

    def describe(self):
        return {**super().describe(), "rr": self.rr, "rr_depth": self.rr_depth}

    def Li(self, scene, rays, sampler):
        """Radiance along camera rays (N, 3) and LiStats.

        Each loop iteration traces the current rays, adds the emission they found (MIS-weighted
        against light sampling from the previous vertex), then at the new vertices adds
        next-event estimation, samples the continuation and plays Russian roulette.
        """
        cfg = self.estimator
        direction = cfg.direction or "bsdf"            # technique of the continuation
        nee = cfg.light is not None and not scene.lights.empty
        mis = nee and cfg.heuristic is not None
        n = len(rays)
        dev, dt = rays.o.device, rays.o.dtype
        L = torch.zeros(n, 3, device=dev, dtype=dt)    # radiance of each camera sample
        β = torch.ones(n, 3, device=dev, dtype=dt)     # path throughput f cos / p products
        η = torch.ones(n, device=dev, dtype=dt)        # relative IOR crossed (roulette's η²)
        idx = torch.arange(n, device=dev)              # camera sample of each live path
        prev_p, prev_pdf = None, None                  # previous vertex and its direction pdf
        prev_delta = torch.ones(n, dtype=torch.bool, device=dev)  # previous lobe was a delta
        depth = 0
        stats = LiStats()
        while idx.numel():
            stats.rays_per_depth.append(idx.numel())
            si = scene.trace(rays)
            d = rays.d
            # ---------------------- emission found by the previous direction sample --------------
            Le = torch.where(si.valid[:, None], scene.lights.emitted(si, -d), scene.lights.environment(d))
            if depth > 0 and nee:
                if mis:
                    p_light = scene.lights.pdf_li(prev_p, d, si, mode=cfg.light)
                    w = mis_weight(pdf=prev_pdf, is_delta=prev_delta, other_pdfs=[p_light],
                                   other_counts=[1.0], heuristic=cfg.heuristic, **cfg.mis_options)
                else:  # light sampling alone: emission counts only behind delta lobes
                    w = prev_delta.to(dt)
                Le = Le * w[:, None]
            L = L.index_add(0, idx, β * Le)
            # ---------------------- continue? ----------------------
            if not self.continues(depth):
                break
            keep = si.valid & (β.detach().amax(-1) > 0)
            k = keep.nonzero()[:, 0]
            if k.numel() == 0:
                break
            if k.numel() < keep.numel():
                si, d, β, η, idx = si.index(k), d[k], β[k], η[k], idx[k]
            sp = ShadingPoint.make(si, -d, scene.material(si))
            # ---------------------- next-event estimation ----------------------
            if nee:
                c = light_contribution(scene, sp, sampler, cfg, n_light=1.0, n_dir=1.0 if mis else 0.0)
                L = L.index_add(0, idx, β * c)
            # ---------------------- Russian roulette by albedo: decided before sampling ----------
            q = None                                   # survival probability (None: no roulette)
            if self.rr == "albedo" and depth >= self.rr_depth:
                q = scene.bsdf_table.albedo(sp).amax(-1).clamp(0, 1)
            # ---------------------- sample the continuation ----------------------
            bs = sample_direction(scene, sp, direction, sampler)
            β = β * bs.weight
            η = η * bs.eta
            if self.rr == "throughput" and depth >= self.rr_depth:
                q = (β.detach().amax(-1) * η * η).clamp(max=0.95)
            if q is not None:
                survive = sampler.next_1d(len(sp)) < q
                β = β / torch.where(survive, q, torch.ones_like(q))[:, None]
            else:
                survive = torch.ones(len(sp), dtype=torch.bool, device=dev)
            survive = survive & (bs.pdf > 0) & (β.detach().amax(-1) > 0)
            s = survive.nonzero()[:, 0]
            rays = spawn_ray(si, bs.wi)
            prev_p, prev_pdf, prev_delta = si.p, bs.pdf, bs.is_delta
            if s.numel() < survive.numel():
                rays, β, η, idx = rays.index(s), β[s], η[s], idx[s]
                prev_p, prev_pdf, prev_delta = prev_p[s], prev_pdf[s], prev_delta[s]
            depth += 1
        return L, stats

"""`path`: the notes' Algorithm 2 (Kajiya-style path tracing, no branching) with next-event
estimation and MIS, pure direction sampling, or pure light sampling; Russian roulette by the
surface albedo (the notes' rule, eq. 8-12) or by throughput (pbrt / Mitsuba:
q = min(max(β) η², 0.95) from rr_depth on). max_depth counts like Mitsuba 3.
"""
from __future__ import annotations

import torch

from ..errors import ConfigError
from ..estimators.direct import light_contribution
from ..estimators.heuristics import mis_weights
from ..estimators.techniques import sample_direction
from ..geometry.interaction import spawn_ray
from .base import RR_RULES, Integrator


class PathIntegrator(Integrator):
    name = "path"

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
        cfg = self.estimator
        direction = cfg.direction or "bsdf"
        nee = cfg.light is not None and not scene.lights.empty
        mis = nee and cfg.heuristic is not None
        n = len(rays)
        dev, dt = rays.o.device, rays.o.dtype
        L = torch.zeros(n, 3, device=dev, dtype=dt)
        beta = torch.ones(n, 3, device=dev, dtype=dt)
        eta = torch.ones(n, device=dev, dtype=dt)
        idx = torch.arange(n, device=dev)  # which pixel sample each live path belongs to
        prev_p, prev_pdf = None, None  # previous vertex position and direction pdf (for MIS)
        prev_delta = torch.ones(n, dtype=torch.bool, device=dev)
        depth = 0
        traced = []
        while idx.numel():
            traced.append(idx.numel())
            si = scene.trace(rays)
            d = rays.d
            # -- emission found by the previous direction sample (or the camera ray)
            Le = torch.where(si.valid[:, None], scene.lights.emitted(si, -d), scene.lights.environment(d))
            if depth > 0 and nee:
                if mis:
                    p_light = scene.lights.pdf_li(prev_p, d, si, mode=cfg.light)
                    q_dir = torch.where(prev_delta, torch.full_like(prev_pdf, float("inf")), prev_pdf)
                    w = mis_weights(torch.stack([q_dir, p_light], -1), cfg.heuristic, cfg.beta, cfg.cutoff_alpha)[:, 0]
                else:  # light sampling alone: emission counts only behind delta lobes
                    w = prev_delta.to(dt)
                Le = Le * w.detach()[:, None]
            L = L.index_add(0, idx, beta * Le)
            # -- continue?
            if not self.continues(depth):
                break
            keep = si.valid & (beta.detach().amax(-1) > 0)
            k = keep.nonzero()[:, 0]
            if k.numel() == 0:
                break
            if k.numel() < keep.numel():
                si, d, beta, eta, idx = si.index(k), d[k], beta[k], eta[k], idx[k]
            wo = -d
            mat = scene.material(si)
            # -- next-event estimation
            if nee:
                c = light_contribution(scene, si, wo, mat, sampler, cfg, 1.0, 1.0 if mis else 0.0)
                L = L.index_add(0, idx, beta * c)
            # -- Russian roulette by albedo decides before sampling (the notes' Algorithm 2)
            q = None
            if self.rr == "albedo" and depth >= self.rr_depth:
                q = scene.bsdf_table.albedo(mat, si, wo).amax(-1).clamp(0, 1)
            bs = sample_direction(scene, si, wo, mat, direction, sampler)
            beta = beta * bs.weight
            eta = eta * bs.eta
            if self.rr == "throughput" and depth >= self.rr_depth:
                q = (beta.detach().amax(-1) * eta * eta).clamp(max=0.95)
            if q is not None:
                survive = sampler.next_1d(len(si)) < q
                beta = beta / torch.where(survive, q, torch.ones_like(q))[:, None]
            else:
                survive = torch.ones(len(si), dtype=torch.bool, device=dev)
            survive = survive & (bs.pdf > 0) & (beta.detach().amax(-1) > 0)
            s = survive.nonzero()[:, 0]
            rays = spawn_ray(si, bs.wi)
            prev_p, prev_pdf, prev_delta = si.p, bs.pdf, bs.is_delta
            if s.numel() < survive.numel():
                rays, beta, eta, idx = rays.index(s), beta[s], eta[s], idx[s]
                prev_p, prev_pdf, prev_delta = prev_p[s], prev_pdf[s], prev_delta[s]
            depth += 1
        self.stats = {"rays_per_depth": traced}
        return L

"""`distribution`: the notes' Algorithm 1, Cook-style distribution ray tracing. Every vertex adds
direct lighting (any estimator, light sampling by default) and branches into N directions sampled
with the BSDF, recursively to a fixed max_depth: cost grows as N^m with the recursion depth m, and
truncation makes it biased (the missing paths are longer than max_depth).
"""
from __future__ import annotations

import torch

from ..errors import ConfigError
from ..estimators.direct import emission_along, estimate_direct
from ..estimators.techniques import sample_direction
from .base import Integrator


class DistributionIntegrator(Integrator):
    name = "distribution"

    def __init__(self, estimator="light", max_depth: int = 3, branching: int = 4):
        super().__init__(estimator, max_depth)
        if max_depth < 1:
            raise ConfigError("distribution ray tracing needs a finite max_depth >= 1")
        if not isinstance(branching, int) or branching < 1:
            raise ConfigError(f"branching must be an integer >= 1, got {branching!r}")
        self.branching = branching

    def describe(self):
        return {**super().describe(), "branching": self.branching}

    def rays_per_sample_bound(self) -> int:
        return self.branching ** max(self.max_depth - 2, 0)

    def Li(self, scene, rays, sampler):
        cfg = self.estimator
        direction = cfg.direction or "bsdf"
        N = self.branching
        n = len(rays)
        si = scene.trace(rays)
        wo = -rays.d
        L = torch.where(si.valid[:, None], scene.lights.emitted(si, wo), scene.lights.environment(rays.d))
        beta = torch.ones(n, 3, device=L.device, dtype=L.dtype)
        owner = torch.arange(n, device=L.device)
        depth = 0
        traced = [n]
        # emission behind delta lobes is invisible to light sampling: the branches collect it
        collect_delta = cfg.dir_samples == 0
        while self.continues(depth):
            k = si.valid.nonzero()[:, 0]
            if k.numel() == 0:
                break
            si, wo, beta, owner = si.index(k), wo[k], beta[k], owner[k]
            L = L.index_add(0, owner, beta * estimate_direct(scene, si, wo, sampler, cfg))
            if not self.continues(depth + 1):
                break
            # branch: N children per vertex, each carrying β f cos / (N p)
            rep = torch.arange(len(si), device=L.device).repeat_interleave(N)
            si, wo, beta, owner = si.index(rep), wo[rep], beta[rep], owner[rep]
            mat = scene.material(si)
            bs = sample_direction(scene, si, wo, mat, direction, sampler)
            c, hit = emission_along(scene, si, wo, mat, bs, cfg, 1.0, 0.0)
            if collect_delta and bool(bs.is_delta.any()):
                L = L.index_add(0, owner, beta * torch.where(bs.is_delta[:, None], c, 0.0) / N)
            beta = beta * bs.weight / N
            traced.append(len(si))
            si, wo = hit, -bs.wi
            depth += 1
        self.stats = {"rays_per_depth": traced}
        return L

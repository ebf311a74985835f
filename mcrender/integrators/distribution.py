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
from ..registry import INTEGRATORS, Param
from ..samplers.base import Slot
from ..shading import ShadingPoint
from ..vecmath import rows_where
from .base import Integrator, depth_param, estimator_param
from .contract import LiStats


@INTEGRATORS.register
class DistributionIntegrator(Integrator):
    """Distribution ray tracing (Algorithm 1): direct lighting plus N branches per vertex."""

    name = "distribution"
    parameters = (estimator_param("light"), depth_param(3),
                  Param("branching", "int", 4, 1, None, doc="directions sampled per vertex"))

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

    def Li(self, scene, rays, sampler, stats=None):
        cfg = self.estimator
        direction = cfg.direction or "bsdf"   # technique of the branches
        N = self.branching                    # branches per vertex
        n = len(rays)
        si = scene.trace(rays)
        wo = -rays.d
        L = torch.where(si.valid[:, None], scene.lights.emitted(si, wo), scene.lights.environment(rays.d))
        β = torch.ones(n, 3, device=L.device, dtype=L.dtype)   # throughput of each branch
        owner = torch.arange(n, device=L.device)                 # camera sample of each branch
        copy = torch.zeros_like(owner)                           # branch number (sampler slot)
        depth = 0
        stats = (stats or LiStats()).begin(n, L.device)
        stats.rays_per_depth.append(n)
        # emission behind delta lobes is invisible to light sampling: the branches collect it
        collect_delta = cfg.dir_samples == 0
        while self.continues(depth):
            k = rows_where(si.valid)
            if k.numel() == 0:
                break
            si, wo, β, owner, copy = si.index(k), wo[k], β[k], owner[k], copy[k]
            # ---------------------- direct lighting at every vertex ----------------------
            sp = ShadingPoint.make(si, wo, scene.material(si), Slot.of(owner, depth, copy))
            c = β * estimate_direct(scene, sp, sampler, cfg)
            stats.check("direct", depth + 1, c, owner, sp.mat, cfg.describe())
            L = L.index_add(0, owner, c)
            if not self.continues(depth + 1):
                break
            # ---------------------- branch: N children per vertex, each β f cos / (N p) ----------
            sp, β, owner = sp.repeat(N), β.repeat_interleave(N, 0), owner.repeat_interleave(N)
            copy = sp.slot.copy
            bs = sample_direction(scene, sp, direction, sampler, ("branch_lobe", "branch_direction"))
            c, hit = emission_along(scene, sp, bs, cfg, n_dir=1.0, n_light=0.0)
            if collect_delta and bool(bs.is_delta.any()):
                L = L.index_add(0, owner, β * torch.where(bs.is_delta[:, None], c, 0.0) / N)
            β = β * bs.weight / N
            # a non-finite branch weight voids its camera sample (NaN), counted by depth
            bad = stats.check("bsdf_weight", depth + 1, β, owner, sp.mat, direction)
            L = L.index_add(0, owner, torch.where(bad[:, None], β, 0.0))
            β = torch.where(bad[:, None], 0.0, β)
            stats.rays_per_depth.append(len(sp))
            si, wo = hit, -bs.wi
            depth += 1
        return L, stats.finish()

"""`direct`: emission seen directly plus one bounce of direct lighting, with any estimator
(Mitsuba's `direct` when configured with n_light = emitter_samples, n_dir = bsdf_samples and
the power heuristic, without its delta-light sample-count bug)."""
from __future__ import annotations

import torch

from ..errors import ConfigError
from ..estimators.direct import closest_hits, estimate_direct
from ..registry import INTEGRATORS
from ..samplers.base import Slot
from ..shading import ShadingPoint
from ..types import Hits, take
from ..vecmath import add_rows, put, rows_where
from .base import Integrator, depth_param, estimator_param
from .contract import LiStats
from .path import _arrive, _EmissionWeight

# emission seen directly from the camera: weight 1 (no technique competes for it)
_UNWEIGHTED = _EmissionWeight(False, False, False, 0.0, 0.0, None, None, ())


@INTEGRATORS.register
class DirectIntegrator(Integrator):
    """Emission seen directly plus direct lighting at the first hit (any estimator)."""

    name = "direct"
    parameters = (estimator_param("mis"), depth_param(2))

    def __init__(self, estimator=None, max_depth: int = 2):
        super().__init__(estimator, max_depth)
        if max_depth not in (1, 2):
            raise ConfigError(f"the direct integrator stops after one bounce: max_depth must be 1 (emitters "
                              f"only) or 2, got {max_depth}; use 'path' for longer paths")

    def Li(self, scene, rays, sampler, stats=None):
        stats = (stats or LiStats()).begin(len(rays), rays.o.device)
        stats.rays_per_depth.append(len(rays))
        # ---------------------- emission seen directly ----------------------
        hits = closest_hits(scene, rays)
        if COMPACT_BEFORE_ARRIVE and self.continues(0) and isinstance(hits, Hits):
            # (the hit rows first: their vertices are built once, compact, and the rays that
            # escaped see the environment)
            idx = rows_where(hits.valid)
            if idx.numel() < len(rays):
                env = scene.lights.environment(rays.d).expand(len(rays), 3)
                if idx.numel():
                    si, Le, mat, frame, wo_local = _arrive(scene, rays.index(idx), hits.index(idx), None,
                                                           torch.tensor(True), _UNWEIGHTED)  # (fused)
                    # (a copy of the environment's values, in torch.where's dtype, written in
                    # place: never the environment's own tensor, which autograd may have saved)
                    L = torch.empty_like(env, dtype=torch.result_type(env, Le), memory_format=torch.contiguous_format)
                    L.copy_(env)
                    put(L, idx, Le)
                    sp = ShadingPoint(si, take(-rays.d, idx), mat, frame, wo_local, Slot.of(idx, 0))
                    return self._direct(scene, sp, sampler, stats, L, idx)
                return env.clone(memory_format=torch.contiguous_format), stats.finish()
        si, L, mat, frame, wo_local = _arrive(scene, rays, hits, None, torch.tensor(True), _UNWEIGHTED)  # (fused)
        if not self.continues(0):
            return L, stats.finish()
        # ---------------------- direct lighting at the first hit ----------------------
        idx = rows_where(si.valid)
        if idx.numel():
            sp = ShadingPoint(si.index(idx), take(-rays.d, idx), take(mat, idx), frame.index(idx),
                              take(wo_local, idx), Slot.of(idx, 0))
            return self._direct(scene, sp, sampler, stats, L, idx)
        return L, stats.finish()

    def _direct(self, scene, sp: ShadingPoint, sampler, stats, L, idx):
        """L (N, 3) plus the direct lighting at the shading points sp of its rows idx."""
        c = estimate_direct(scene, sp, sampler, self.estimator)
        stats.check("direct", 1, c, idx, sp.mat, self.estimator.describe())
        L = add_rows(L, idx, c)  # (L is this function's own: added in place)
        return L, stats.finish()


# The direct integrator's camera hits compacted before `_arrive` builds their vertices (rays that
# escape get the environment's radiance apart): the same image bit for bit. False (tests, A/B
# timings): every row's vertex is built, then the hits gathered out of them.
COMPACT_BEFORE_ARRIVE = True

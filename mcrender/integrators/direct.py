"""`direct`: emission seen directly plus one bounce of direct lighting, with any estimator
(Mitsuba's `direct` when configured with n_light = emitter_samples, n_dir = bsdf_samples and
the power heuristic, without its delta-light sample-count bug)."""
from __future__ import annotations

import torch

from ..estimators.direct import estimate_direct
from .base import Integrator


class DirectIntegrator(Integrator):
    name = "direct"

    def __init__(self, estimator=None, max_depth: int = 2):
        super().__init__(estimator, max_depth)

    def Li(self, scene, rays, sampler):
        si = scene.trace(rays)
        wo = -rays.d
        L = torch.where(si.valid[:, None], scene.lights.emitted(si, wo), scene.lights.environment(rays.d))
        if not self.continues(0):
            return L
        idx = si.valid.nonzero()[:, 0]
        if idx.numel():
            L = L.index_add(0, idx, estimate_direct(scene, si.index(idx), wo[idx], sampler, self.estimator))
        return L

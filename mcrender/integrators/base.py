"""Integrator interface: Li(scene, rays, sampler) -> (N, 3) radiance along camera rays."""
from __future__ import annotations

from ..errors import ConfigError
from ..estimators.config import EstimatorConfig, estimator_config

RR_RULES = ("throughput", "albedo", "none")
MAX_BOUNCES = 256  # hard cap for max_depth = -1, so pathological scenes still terminate


class Integrator:
    name = "integrator"

    def __init__(self, estimator=None, max_depth: int = -1):
        self.estimator: EstimatorConfig = estimator_config(estimator)
        if not isinstance(max_depth, int) or max_depth == 0 or max_depth < -1:
            raise ConfigError(f"max_depth must be -1 (unlimited) or >= 1, got {max_depth!r}")
        self.max_depth = max_depth
        self.stats = {}

    def continues(self, depth: int) -> bool:
        """Mitsuba's rule: a vertex at `depth` may spawn another when depth + 1 < max_depth."""
        limit = MAX_BOUNCES if self.max_depth < 0 else min(self.max_depth, MAX_BOUNCES)
        return depth + 1 < limit

    def rays_per_sample_bound(self) -> int:
        """Upper bound of the rays alive at once per camera sample (sizes render chunks)."""
        return 1

    def describe(self) -> dict:
        return {"type": self.name, "max_depth": self.max_depth, "estimator": self.estimator.__dict__}

"""Integrator interface and registry.

    L, stats = integrator.Li(scene, rays, sampler)   # (N, 3) radiance, LiStats

`scene` satisfies `contract.SceneLike`, `sampler` `contract.SamplerLike`. Integrators are
registered plugins (`mcrender.registry.INTEGRATORS`) with a parameter table, so YAML, the CLI and
studies read their names and options from one place.
"""
from __future__ import annotations

from ..errors import ConfigError
from ..estimators.config import EstimatorConfig, estimator_config
from ..registry import INTEGRATORS, Param, Plugin

RR_RULES = ("throughput", "albedo", "none")
# max_depth = -1 is unlimited: paths end by roulette or by escaping. This cap only guards against
# a scene that never lets them end; a path that reaches it is dropped and counted ('depth_cap').
MAX_BOUNCES = 1 << 16



def estimator_param(default: str) -> Param:
    return Param("estimator", "any", default, doc="estimator preset name or a mapping of EstimatorConfig fields")


def depth_param(default: int) -> Param:
    return Param("max_depth", "int", default, -1, None,
                 doc="Mitsuba's count: 1 = emitters only, 2 = direct lighting, -1 = unlimited")


class Integrator(Plugin):
    name = "integrator"

    def __init__(self, estimator=None, max_depth: int = -1):
        self.estimator: EstimatorConfig = estimator_config(estimator)
        if not isinstance(max_depth, int) or max_depth == 0 or max_depth < -1 or max_depth > MAX_BOUNCES:
            raise ConfigError(f"max_depth must be -1 (unlimited) or in [1, {MAX_BOUNCES}], got {max_depth!r}")
        self.max_depth = max_depth

    def Li(self, scene, rays, sampler, stats=None):
        """Radiance along `rays` (N, 3) and the LiStats of this call (`stats`, if given, is
        filled: it carries strict mode and the pixel of each ray for messages)."""
        raise NotImplementedError

    def continues(self, depth: int) -> bool:
        """Mitsuba's rule: a vertex at `depth` may spawn another when depth + 1 < max_depth."""
        return depth + 1 < (MAX_BOUNCES if self.max_depth < 0 else self.max_depth)

    def rays_per_sample_bound(self) -> int:
        """Upper bound of the rays alive at once per camera sample (sizes render chunks)."""
        return 1

    def describe(self) -> dict:
        return {"type": self.name, "max_depth": self.max_depth, "estimator": self.estimator.__dict__}


def make_integrator(spec=None, **overrides) -> Integrator:
    """From a name or a mapping {'type': 'path', 'max_depth': 8, 'estimator': 'mis', ...}."""
    if isinstance(spec, Integrator):
        return spec
    if spec is None:
        spec = "path"
    if isinstance(spec, str):
        spec = {"type": spec}
    if not isinstance(spec, dict):
        raise ConfigError(f"integrator must be a name or a mapping, got {type(spec).__name__}")
    spec = {**spec, **{k: v for k, v in overrides.items() if v is not None}}
    kind = spec.pop("type", "path")
    return INTEGRATORS.build(kind, spec)

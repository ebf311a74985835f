"""Integrators: direct, distribution (Algorithm 1), path (Algorithm 2)."""
from ..errors import ConfigError
from .base import Integrator  # noqa: F401
from .direct import DirectIntegrator
from .distribution import DistributionIntegrator
from .path import PathIntegrator

INTEGRATORS = {"direct": DirectIntegrator, "path": PathIntegrator, "distribution": DistributionIntegrator}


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
    if kind not in INTEGRATORS:
        raise ConfigError(f"unknown integrator {kind!r}; choose one of {', '.join(INTEGRATORS)}")
    cls = INTEGRATORS[kind]
    import inspect
    allowed = set(inspect.signature(cls.__init__).parameters) - {"self"}
    unknown = set(spec) - allowed
    if unknown:
        raise ConfigError(f"integrator '{kind}' has no option(s) {sorted(unknown)}; it takes {sorted(allowed)}")
    return cls(**spec)

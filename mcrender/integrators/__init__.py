"""Integrators: direct, distribution (Algorithm 1), path (Algorithm 2), registered in
`mcrender.registry.INTEGRATORS`."""
from ..registry import INTEGRATORS  # noqa: F401
from .base import Integrator, make_integrator  # noqa: F401
from .contract import LiStats, SamplerLike, SceneLike  # noqa: F401
from .direct import DirectIntegrator  # noqa: F401
from .distribution import DistributionIntegrator  # noqa: F401
from .path import PathIntegrator  # noqa: F401

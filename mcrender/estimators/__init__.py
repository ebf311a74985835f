"""Estimators of the lecture notes as importable tensor functions."""
from ..registry import HEURISTICS, PRESETS  # noqa: F401
from .config import EstimatorConfig, estimator_config, register_preset  # noqa: F401
from .direct import emission_along, estimate_direct, light_contribution  # noqa: F401
from .heuristics import balance, cutoff, maximum, mean, mis_weight, mis_weights, power  # noqa: F401
from .techniques import direction_pdf, sample_direction  # noqa: F401

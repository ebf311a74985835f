"""Estimators of the lecture notes as importable tensor functions."""
from .config import PRESETS, EstimatorConfig, estimator_config  # noqa: F401
from .direct import emission_along, estimate_direct, light_contribution  # noqa: F401
from .heuristics import HEURISTICS, balance, cutoff, maximum, mean, mis_weights, power  # noqa: F401
from .techniques import direction_pdf, sample_direction  # noqa: F401

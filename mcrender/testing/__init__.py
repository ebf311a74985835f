"""Statistical test helpers, usable from user code too."""
from .chi2 import ChiSquareResult, chi2_sphere_test, sidak_alpha  # noqa: F401

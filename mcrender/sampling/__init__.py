"""Sampling warps: each `sample_*(u) -> x` has a matching `pdf_*(x)`."""
from .discrete import DiscreteDistribution  # noqa: F401
from .frame import Frame, coordinate_system  # noqa: F401
from .warps import *  # noqa: F401,F403

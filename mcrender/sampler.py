"""Independent uniform random numbers, reproducible from (seed, stream) on a given device.

Kept for research code that imports `mcrender.sampler.Sampler`: it is the `independent`
sampler of `mcrender.samplers` (see there for stratified and Sobol).

Example:
    >>> s = Sampler(seed=3, stream=0)
    >>> u = s.next_2d(5)  # (5, 2)
"""
from __future__ import annotations

from .samplers import IndependentSampler as Sampler
from .samplers.base import _mix

__all__ = ["Sampler", "_mix"]

"""`independent`: uniform pseudo-random numbers, one generator per (seed, chunk).

The renderer's original sampler: purposes and slots are ignored, so its images depend on the
chunk size (a chunk's numbers come from one stream in call order).
"""
from __future__ import annotations

from ..registry import SAMPLERS
from .base import Sampler


@SAMPLERS.register
class IndependentSampler(Sampler):
    """Independent uniform numbers (torch's generator per seed and chunk)."""

    name = "independent"
    parameters = ()

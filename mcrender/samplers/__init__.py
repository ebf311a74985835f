"""Samplers: independent, stratified and Owen-scrambled Sobol, one registry (`SAMPLERS`).

`make_sampler(spec, seed, stream, device)` builds one from a name or {type: name, ...}.
See `base` for the contract and the dimension layout shared by every estimator.
"""
from __future__ import annotations

from ..errors import ConfigError
from ..registry import SAMPLERS
from .base import PER_BOUNCE, PURPOSES, Sampler, Slot, dimension
from .independent import IndependentSampler
from .sobol import SobolSampler
from .stratified import StratifiedSampler

__all__ = ["SAMPLERS", "Sampler", "Slot", "dimension", "PURPOSES", "PER_BOUNCE", "IndependentSampler",
           "SobolSampler", "StratifiedSampler", "make_sampler", "sampler_spec"]


def sampler_spec(spec, where=None, key="sampler") -> dict:
    """A checked {type: name, **params} from a name, a mapping or None (independent)."""
    if spec is None:
        return {"type": "independent"}
    if isinstance(spec, Sampler):
        return {"type": spec.name}
    if isinstance(spec, str):
        spec = {"type": spec}
    if not isinstance(spec, dict) or "type" not in spec:
        raise ConfigError(f"a sampler is a name or a mapping with 'type', got {spec!r}", where, key)
    params = {k: v for k, v in spec.items() if k != "type"}
    return {"type": spec["type"], **SAMPLERS.checked(spec["type"], params, where, key)}


def make_sampler(spec, seed: int = 0, stream: int = 0, device="cpu") -> Sampler:
    """A sampler of the given spec for one chunk (stream) of a render with `seed`."""
    s = sampler_spec(spec)
    cls = SAMPLERS.get(s.pop("type"))
    return cls(seed=seed, stream=stream, device=device, **s)

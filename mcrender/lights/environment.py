"""A constant environment (Mitsuba's `constant`): radiance L from every direction at infinity,
sampled uniformly over the sphere."""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..registry import EMITTERS, Param
from ..sampling.warps import INV_4PI, sample_uniform_sphere
from .base import Emitter


@EMITTERS.register
class ConstantEnvironment(Emitter):
    """Constant radiance from every direction."""

    name = "constant"
    is_environment = True  # seen by escaped rays; at most one per scene
    parameters = (Param("radiance", "rgb", 1.0, 0.0, None, doc="radiance of the sky", differentiable=True),)

    def __init__(self, radiance, name: str = "environment"):
        self.id = name
        self.radiance = self.param("radiance").tensor(radiance, f"environment '{name}'")

    @classmethod
    def from_params(cls, p, id: str = "environment"):
        return cls(p["radiance"], id)

    def power_for(self, scene_radius: float) -> float:
        r = scene_radius
        return math.pi * r * r * 4 * math.pi * float(self.radiance.detach().mean())

    def eval(self, d: Tensor) -> Tensor:
        """Radiance arriving along -d for escaped rays d (N, 3)."""
        return self.radiance.to(d.device).expand(d.shape[0], 3)

    def sample(self, u: Tensor, pmf: Tensor) -> dict:
        w = sample_uniform_sphere(u)
        p = pmf * INV_4PI
        return dict(wi=w, weight=self.radiance.to(u.dtype) / p[:, None], pdf=p,
                    dist=torch.full_like(p, math.inf))

    @staticmethod
    def pdf(d: Tensor, pmf: float) -> Tensor:
        """Solid-angle density of sample() producing d (N, 3), times the selection pmf."""
        return torch.full((d.shape[0],), pmf * INV_4PI, dtype=d.dtype, device=d.device)

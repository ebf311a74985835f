"""Point lights (Mitsuba's `point`): a Dirac delta in position, radiant intensity I [W/sr]."""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..registry import EMITTERS, Param
from .base import Emitter


@EMITTERS.register
class PointLight(Emitter):
    """An isotropic point light."""

    name = "point"
    is_delta = True
    stackable = True  # many point lights are sampled in one batched gather (sample_points)
    parameters = (Param("position", "point", (0.0, 0.0, 0.0), doc="position (world; in the scene's render frame after loading)",
                        differentiable=True),
                  Param("intensity", "rgb", 1.0, 0.0, None, doc="radiant intensity [W/sr]",
                        differentiable=True))

    def __init__(self, position, intensity, name: str = "point"):
        self.id = name
        self.position = self.param("position").tensor(position, f"point light '{name}'")
        self.intensity = self.param("intensity").tensor(intensity, f"point light '{name}'")

    @classmethod
    def from_params(cls, p, id: str = "point"):
        return cls(p["position"], p["intensity"], id)

    def power_for(self, scene_radius: float) -> float:
        return 4 * math.pi * float(self.intensity.detach().mean())

    def sample_from(self, x: Tensor) -> dict:
        """For points x (N, 3): the direction to the light and I / d² (per unit pdf); used when
        the scene mixes point lights with other delta emitters (no batched gather then)."""
        n = x.shape[0]
        return sample_points(x, self.position.to(x).expand(n, 3), self.intensity.to(x).expand(n, 3),
                             torch.ones(n, dtype=x.dtype, device=x.device))


def sample_points(x: Tensor, positions: Tensor, intensities: Tensor, pmf: Tensor) -> dict:
    """Direction to the chosen point lights from x (N, 3); weight I / (d² pmf)."""
    d = positions - x
    dist = d.norm(dim=-1).clamp_min(1e-30)
    wi = d / dist[:, None]
    weight = intensities / (dist * dist)[:, None] / pmf[:, None]
    return dict(wi=wi, weight=weight, pdf=pmf, dist=dist, delta=torch.ones_like(pmf, dtype=torch.bool),
                p=positions)

"""A directional light (Mitsuba's `directional`): irradiance E arriving from one direction, a
Dirac delta in direction, at infinity. It is also the worked example of an emitter plugin that
is not attached to a shape: such an emitter is a delta light and supplies `sample_from(x, u)`
(direction, Le / p, distance) and `power_for(scene_radius)`; LightSet dispatches to it."""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..registry import EMITTERS, Param
from .base import Emitter


@EMITTERS.register
class DirectionalLight(Emitter):
    """Parallel light of irradiance E (on a surface facing it) travelling along `direction`."""

    name = "directional"
    is_delta = True
    parameters = (Param("direction", "point", (0.0, 0.0, -1.0), doc="direction the light travels in",
                        differentiable=True),
                  Param("irradiance", "rgb", 1.0, 0.0, None, doc="irradiance [W/m²]", differentiable=True))

    def __init__(self, direction=(0.0, 0.0, -1.0), irradiance=1.0, name: str = "directional"):
        self.id = name
        self.direction = self.param("direction").tensor(direction, f"directional light '{name}'", dtype=torch.float32)
        if float(self.direction.detach().norm()) == 0:
            from ..errors import ParameterError
            raise ParameterError(f"directional light '{name}': 'direction' must not be zero")
        self.irradiance = self.param("irradiance").tensor(irradiance, f"directional light '{name}'")

    @classmethod
    def from_params(cls, p, id: str = "directional"):
        return cls(p["direction"], p["irradiance"], id)

    def power_for(self, scene_radius: float) -> float:
        """The power crossing the scene's bounding disk."""
        return math.pi * scene_radius * scene_radius * float(self.irradiance.detach().mean())

    def sample_from(self, x: Tensor) -> dict:
        """The (only) direction towards the light from points x (N, 3); weight E (per unit pdf)."""
        d = self.direction.to(x)
        wi = (-d / d.norm()).expand_as(x)
        n = x.shape[0]
        return dict(wi=wi, weight=self.irradiance.to(x).expand(n, 3), pdf=torch.ones(n, dtype=x.dtype, device=x.device),
                    dist=torch.full((n,), math.inf, dtype=x.dtype, device=x.device),
                    delta=torch.ones(n, dtype=torch.bool, device=x.device), p=x + wi)

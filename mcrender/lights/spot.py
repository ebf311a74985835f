"""A spot light (Mitsuba's `spot`): a point light of intensity I [W/sr] that shines along a
direction, full within `beam_width` of it, falling off linearly in angle to 0 at
`cutoff_angle` (Mitsuba's falloff curve). A Dirac delta in position: found only by light
sampling (`sample_from`)."""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..errors import ParameterError
from ..registry import EMITTERS, Param
from .base import Emitter


@EMITTERS.register
class SpotLight(Emitter):
    """I(ω) = intensity · falloff(angle between ω and the axis)."""

    name = "spot"
    is_delta = True
    parameters = (Param("position", "point", (0.0, 0.0, 0.0), doc="position (to_world's origin in XML)",
                        differentiable=True),
                  Param("direction", "point", (0.0, 0.0, 1.0), doc="axis the light shines along (to_world's +z)"),
                  Param("intensity", "rgb", 1.0, 0.0, None, doc="radiant intensity on the axis [W/sr]",
                        differentiable=True),
                  Param("cutoff_angle", "float", 20.0, 0.0, 180.0, doc="degrees: no light beyond"),
                  Param("beam_width", "float", None, 0.0, 180.0, doc="degrees: full intensity within (3/4 cutoff)"))

    def __init__(self, position=(0.0, 0.0, 0.0), direction=(0.0, 0.0, 1.0), intensity=1.0, cutoff_angle=20.0,
                 beam_width=None, name: str = "spot"):
        self.id = name
        who = f"spot light '{name}'"
        self.position = self.param("position").tensor(position, who)
        d = self.param("direction").tensor(direction, who, dtype=torch.float32)
        if float(d.norm()) == 0:
            raise ParameterError(f"{who}: 'direction' must not be zero")
        self.direction = d / d.norm()
        self.intensity = self.param("intensity").tensor(intensity, who)
        self.cutoff = math.radians(float(cutoff_angle))
        self.beam = math.radians(float(beam_width)) if beam_width is not None else 0.75 * self.cutoff
        if not 0 < self.cutoff or self.beam > self.cutoff:
            raise ParameterError(f"{who}: need 0 < beam_width <= cutoff_angle, got {math.degrees(self.beam):.4g} "
                                 f"and {math.degrees(self.cutoff):.4g}")

    @classmethod
    def from_params(cls, p, id: str = "spot"):
        return cls(p["position"], p["direction"], p["intensity"], p["cutoff_angle"], p["beam_width"], id)

    def falloff(self, cos_t: Tensor) -> Tensor:
        """1 inside the beam, linear in angle to 0 at the cutoff, 0 beyond."""
        ramp = (self.cutoff - torch.acos(cos_t.clamp(-1, 1))) / max(self.cutoff - self.beam, 1e-30)
        f = torch.where(cos_t >= math.cos(self.beam), torch.ones_like(cos_t), ramp)
        return torch.where(cos_t > math.cos(self.cutoff), f, torch.zeros_like(cos_t))

    def power_for(self, scene_radius: float) -> float:
        # ∫ falloff dω: the full beam plus the linear ramp, by a 256-point midpoint rule in angle
        t = self.beam + (torch.arange(256, dtype=torch.float64) + 0.5) / 256 * (self.cutoff - self.beam)
        ramp = float(((self.cutoff - t) / max(self.cutoff - self.beam, 1e-30) * torch.sin(t)).mean()) * (self.cutoff - self.beam)
        return 2 * math.pi * (1 - math.cos(self.beam) + ramp) * float(self.intensity.detach().mean())

    def sample_from(self, x: Tensor) -> dict:
        """For points x (N, 3): the direction to the light and I falloff / d² (per unit pdf)."""
        n = x.shape[0]
        pos = self.position.to(x)
        d = pos - x
        dist = d.norm(dim=-1).clamp_min(1e-30)
        wi = d / dist[:, None]
        cos_t = -(wi * self.direction.to(x)).sum(-1)  # the angle of the emitted direction to the axis
        w = self.intensity.to(x) * (self.falloff(cos_t) / (dist * dist))[:, None]
        return dict(wi=wi, weight=w, pdf=torch.ones(n, dtype=x.dtype, device=x.device), dist=dist,
                    delta=torch.ones(n, dtype=torch.bool, device=x.device), p=pos.expand(n, 3))

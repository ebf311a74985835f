"""What every emitter shares: the light sample record and the parameter plumbing."""
from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from ..errors import ParameterError
from ..registry import Plugin


@dataclass(frozen=True)
class LightSample:
    """wi: (N, 3) unit direction to the light; weight: (N, 3) = Le / pdf (0 if invalid);
    pdf: (N,) solid-angle density incl. selection (the selection pmf for delta lights);
    dist: (N,) distance (inf for the environment); is_delta: (N,) bool;
    p, n: (N, 3) light point and its normal (n = 0 for point lights and the environment)."""

    wi: Tensor
    weight: Tensor
    pdf: Tensor
    dist: Tensor
    is_delta: Tensor
    p: Tensor
    n: Tensor
    eps: Tensor | None = None  # (N,) rounding-error bound of p along n (area lights)


class Emitter(Plugin):
    """Base of the emitter plugins: differentiable parameters by name, `params()` / `set_param`.

    Subclasses set `name` (the registry name), `parameters` and the instance's `id` (its name in
    the scene, used for parameter names such as "<id>.intensity")."""

    id: str = "emitter"
    is_delta = False        # a Dirac delta (a point, a direction): found only by light sampling
    is_environment = False  # at infinity, seen by escaped rays (eval, sample, pdf)
    stackable = False

    def params(self) -> dict:
        return {p.name: getattr(self, p.name) for p in self.parameters if p.differentiable}

    def set_param(self, key: str, value: Tensor) -> None:
        if key not in self.params():
            raise ParameterError(f"emitter '{self.id}' has no parameter {key!r}; it has {sorted(self.params())}")
        setattr(self, key, self.param(key).tensor(value, f"emitter '{self.id}'", value.device
                                                  if hasattr(value, "device") else "cpu"))

    def power_for(self, scene_radius: float) -> float:
        """Emitted power, for power-proportional light selection."""
        raise NotImplementedError

    def sample_from(self, x: Tensor) -> dict:
        """A delta emitter not attached to a shape: for points x (N, 3) the direction to the
        light and its contribution, dict(wi, weight = Le / p, pdf (1), dist (inf at infinity),
        delta (True), p (a point on the shadow ray's far end))."""
        raise NotImplementedError

"""What estimators and integrators may ask of a scene and of a sampler, written down.

Any object with these members can be rendered: `mcrender.scene.Scene` is one; a test double or
a research scene representation can be another. `Integrator.Li` returns its radiance together
with `LiStats` (never through state on the integrator), so one integrator object may serve
several renders, threads or ranks.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Protocol, runtime_checkable

from torch import Tensor

from ..types import Interaction, Rays


@runtime_checkable
class SamplerLike(Protocol):
    """Uniform random numbers in [0, 1): next_1d(n) -> (n,), next_2d(n) -> (n, 2)."""

    def next_1d(self, n: int) -> Tensor: ...

    def next_2d(self, n: int) -> Tensor: ...


@runtime_checkable
class SceneLike(Protocol):
    """The scene queries of the estimators and integrators.

    trace(rays) -> Interaction (differentiable, valid = hit); occluded(rays) -> (N,) bool;
    material(si) -> (N,) material index; bsdf_table: BSDFTable (eval / pdf / eval_pdf / sample /
    albedo over ShadingPoints); lights: LightSet (sample_li, pdf_li, emitted, environment, empty).
    """

    bsdf_table: object
    lights: object

    def trace(self, rays: Rays) -> Interaction: ...

    def occluded(self, rays: Rays) -> Tensor: ...

    def material(self, si: Interaction) -> Tensor: ...


@dataclass
class LiStats:
    """Statistics of one Li call: rays traced at each depth (camera rays at depth 0);
    discarded: cause -> number of values a guard zeroed or dropped."""

    rays_per_depth: List[int] = field(default_factory=list)
    discarded: Dict[str, int] = field(default_factory=dict)

    def count(self, cause: str, n: int) -> None:
        if n:
            self.discarded[cause] = self.discarded.get(cause, 0) + int(n)

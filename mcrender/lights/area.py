"""Area emitters on triangle meshes (Mitsuba's `area`): one-sided, emitting on the side of the
geometric normal. A point on a triangle is sampled uniformly by area (eq. 5, converted to solid
angle with the Jacobian |x - y|² / cos θy) or uniformly in the triangle's solid angle (Arvo
1995; float32, cancellation-free, see mcrender.sampling.spherical_triangle); solid-angle
sampling falls back to area sampling for triangles that subtend less than `MIN_SOLID_ANGLE`
(where the two densities agree to 1e-6 and area sampling is cheaper), and `pdf_triangles`
applies the same rule to the same solid angle.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..geometry.interaction import error_bound
from ..registry import EMITTERS, Param
from ..sampling.spherical_triangle import sample_spherical_triangle, solid_angle
from ..sampling.warps import sample_uniform_triangle
from ..vecmath import cross, dot
from .base import Emitter

MIN_SOLID_ANGLE = 1e-6
# how a point on an area light is sampled: 'area' (uniform by area, eq. 5), 'solid_angle' (by the
# solid angle the element subtends: spherical triangles, sphere cones), 'native' (each kind its
# own, as Mitsuba: triangles by area, analytic spheres by their cone)
SAMPLING_MODES = ("area", "solid_angle", "native")


@EMITTERS.register
class AreaEmitter(Emitter):
    """Radiance on the front side of a shape's triangles: constant, or a texture looked up at
    the point's uv (sampled by area or solid angle as a constant one: unbiased, not
    importance-sampled by the texture)."""

    name = "area"
    parameters = (Param("radiance", "rgb", 1.0, 0.0, None, doc="emitted radiance", differentiable=True,
                        texture=True),)

    def __init__(self, shape: int, radiance, name: str = "area", base_dir=None):
        from ..textures import is_texture_spec, make_texture
        self.shape = shape  # shape id in the triangle soup
        self.id = name
        self.texture = None
        if is_texture_spec(radiance):
            from ..bsdf.base import check_texture_range
            self.texture = make_texture(radiance, key=f"emitter '{name}'.radiance",
                                        base_dir=base_dir if isinstance(radiance, dict) and radiance.get("type") == "bitmap" else None)
            check_texture_range(self.texture, self.param("radiance"), f"emitter '{name}'")
            self.radiance = self.texture.mean_as("rgb")  # for light selection by power
        else:
            self.radiance = self.param("radiance").tensor(radiance, f"emitter '{name}'")

    @classmethod
    def from_params(cls, p, shape: int = -1, id: str = "area", base_dir=None):
        return cls(shape, p["radiance"], id, base_dir)

    @property
    def emission(self):
        """What a shape stores: the radiance tensor, or the texture."""
        return self.texture if self.texture is not None else self.radiance

    def power_of(self, area: float) -> float:
        return area * math.pi * float(self.radiance.detach().mean())


def triangle_frame(v0: Tensor, v1: Tensor, v2: Tensor, by_components: bool = False):
    """Area (N,) and unit normal (N, 3) of triangles (winding order).

    by_components: the cross product written out by components inside a fused stage
    (vecmath.cross), as the light sample's triangles take it (the Cornell box's light stage:
    98 -> 77 ns per row, 2-core CPU). Elsewhere torch.cross stays: written out by components in
    the hit point's interaction and ray-triangle code as well, their stage went 35 -> 40 ns per
    row, and with the two forms mixed there (this density's and the interaction's products of
    the same vertices, which inductor otherwise computes once) 35 -> 65."""
    cr = cross(v1 - v0, v2 - v0) if by_components else torch.cross(v1 - v0, v2 - v0, dim=-1)
    A = 0.5 * cr.norm(dim=-1)
    return A, cr / (2 * A).clamp_min(1e-30)[:, None]


def sample_triangles(x: Tensor, v0: Tensor, v1: Tensor, v2: Tensor, radiance: Tensor, pmf: Tensor,
                     u: Tensor, mode: str) -> dict:
    """A point on each chosen triangle seen from x (N, 3), by area or by solid angle.

    radiance: (N, 3) of the triangle's emitter; pmf: (N,) probability of having chosen it.
    radiance may also be a function of the sampled barycentrics (b0 (N,), b (N, 2)) -> (N, 3)
    (textured emitters).
    Returns the fields of a LightSample (without is_delta)."""
    A, ny = triangle_frame(v0, v1, v2, by_components=True)
    use_sa, any_sa = None, False
    if mode == "solid_angle":
        omega = solid_angle(x.detach(), v0.detach(), v1.detach(), v2.detach())
        use_sa = omega > MIN_SOLID_ANGLE
        # (a fused stage computes both samples: no host sync)
        any_sa = torch.compiler.is_compiling() or bool(use_sa.any())
    # area sampling (eq. 5): barycentrics uniform on the triangle
    b = sample_uniform_triangle(u)
    if any_sa:
        w_sa, omega_sa = sample_spherical_triangle(x.detach(), v0.detach(), v1.detach(), v2.detach(), u)
        # the sampled direction meets the triangle at barycentrics b_sa (a detached decision)
        b = torch.where(use_sa[:, None], barycentrics_along(x.detach(), w_sa, v0.detach(), v1.detach(),
                                                            v2.detach()), b)
    # the light point is re-expressed on the (differentiable) triangle at fixed barycentrics, so
    # both techniques are differentiable in area measure: the geometry moves with x and the vertices
    b0 = 1 - b[:, 0] - b[:, 1]
    if callable(radiance):
        radiance = radiance(b0.detach(), b.detach())
    y = b0[:, None] * v0 + b[:, 0:1] * v1 + b[:, 1:2] * v2
    d = y - x
    dist = d.norm(dim=-1).clamp_min(1e-30)
    wi = d / dist[:, None]
    cos_y = -dot(ny, wi)
    # the area → solid angle Jacobian |x - y|² / cos θy (differentiable)
    jac = dist * dist / cos_y.clamp_min(1e-30)
    # area sampling: p_ω = p_A |x - y|² / cos θy, with p_A = pmf / A (differentiable: a Jacobian)
    pdf = pmf / A.clamp_min(1e-30) * jac
    if any_sa:
        # solid angle: p_ω = pmf / Ω, detached; its area-measure density p_ω cos θy / d² is held
        # fixed, so Le / p_ω carries the derivative of the Jacobian like area sampling does
        pdf = torch.where(use_sa, pmf / omega_sa.clamp_min(1e-30) * (jac / jac.detach()), pdf)
    # NaN passes these tests on purpose: it reaches the contribution and is counted there
    ok = ~(cos_y <= 0) & (A > 0) & ~(pdf <= 0)
    weight = torch.where(ok[:, None], radiance / pdf.clamp_min(1e-30)[:, None], 0.0)
    pdf = torch.where(ok, pdf.detach(), torch.zeros_like(pdf.detach()))
    return dict(wi=wi, weight=weight, pdf=pdf, dist=dist, p=y, n=ny,
                eps=error_bound(b0, b[:, 0], b[:, 1], v0.detach(), v1.detach(), v2.detach(), ny.detach()))


def barycentrics_along(x: Tensor, w: Tensor, v0: Tensor, v1: Tensor, v2: Tensor) -> Tensor:
    """(b1, b2) (N, 2) of the point where the rays x + t w meet the triangles' planes."""
    e1, e2 = v1 - v0, v2 - v0
    p = torch.cross(w, e2, dim=-1)
    det = dot(e1, p)
    det = torch.where(det.abs() < 1e-30, torch.full_like(det, 1e-30), det)
    s = x - v0
    b1 = dot(s, p) / det
    q = torch.cross(s, e1, dim=-1)
    b2 = dot(w, q) / det
    # a direction sampled inside the spherical triangle lands inside: clamp the round-off
    b1, b2 = b1.clamp(0, 1), b2.clamp(0, 1)
    over = (b1 + b2 - 1).clamp_min(0)
    return torch.stack([b1 - over / 2, b2 - over / 2], -1)


def pdf_triangles(x: Tensor, wi: Tensor, y: Tensor, v0: Tensor, v1: Tensor, v2: Tensor, pmf: Tensor,
                  mode: str) -> Tensor:
    """Solid-angle density of `sample_triangles` producing the point y (seen from x along wi)."""
    A, ny = triangle_frame(v0, v1, v2)
    cos_y = -dot(ny, wi)
    d2 = (y - x).pow(2).sum(-1)
    p = pmf / A.clamp_min(1e-30) * d2 / cos_y.clamp_min(1e-30)
    if mode == "solid_angle":
        omega = solid_angle(x, v0, v1, v2)
        p = torch.where(omega > MIN_SOLID_ANGLE, pmf / omega.clamp_min(1e-30), p)
    return torch.where((cos_y > 0) & (A > 0), p, torch.zeros_like(p))

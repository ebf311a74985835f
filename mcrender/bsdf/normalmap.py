"""Normal mapping (Mitsuba's `normalmap`): a nested material evaluated in a shading frame whose
normal comes from a texture, n = normalize(2 c - 1) in the surface's frame (x along ∂p/∂u, y,
z = the shading normal), the tangent following ∂p/∂u. As in Mitsuba:

- a direction counts only where it lies on the same side of the perturbed and of the
  unperturbed shading normal (no light leaks through the surface from a tilted normal);
- `flip_invalid_normals` (default true): a normal the viewer sees from behind is mirrored in
  the tangent plane, n = (-n_x, -n_y, n_z);
- `use_shadowing_function` (default true): the response is attenuated by the microfacet
  shadowing term of Estevez et al. (Ray Tracing Gems 2019) against the bump terminator,
  G = 2 / (1 + sqrt(1 + α² tan² θ)), α² = min(1, tan² θ_n / 8), θ the direction's angle to
  the unperturbed normal and θ_n the perturbed normal's.
"""
from __future__ import annotations

import torch

from ..registry import BSDFS, Param
from ..sampling.frame import Frame
from ..vecmath import dot
from .base import BSDF, BSDFSample


@BSDFS.register
class NormalMap(BSDF):
    """A nested BSDF under a texture of tangent-space normals (use raw, linear texels)."""

    name = "normalmap"
    parameters = (Param("normalmap", "rgb", None, 0.0, 1.0, doc="texture of normals, c = (n + 1) / 2 (raw)",
                        differentiable=True, texture=True),
                  Param("flip_invalid_normals", "bool", True, doc="mirror normals the viewer sees from behind"),
                  Param("use_shadowing_function", "bool", True, doc="Estevez et al.'s bump-terminator term"),
                  Param("bsdf", "bsdf", doc="the nested material"))
    examples = ()
    # it perturbs the shading point's frame, so it has no local-frame methods: the registry's
    # local contract skips it, tests/bsdf/test_normalmap.py checks it (χ², eval / pdf, MIS)
    local_contract = False
    anisotropic = True  # needs the tangent frame (∂p/∂u)

    def __init__(self, inner: BSDF, normalmap, flip_invalid_normals=True, use_shadowing_function=True, device="cpu"):
        self.inner = inner
        self.flip, self.shadowing = bool(flip_invalid_normals), bool(use_shadowing_function)
        self.has_delta, self.has_smooth = inner.has_delta, inner.has_smooth
        self._init_params({"normalmap": normalmap}, device)

    @classmethod
    def from_params(cls, p):
        from . import build_bsdf
        if p["normalmap"] is None:
            from ..errors import ParameterError
            raise ParameterError("normalmap: needs a 'normalmap' texture")
        return cls(build_bsdf(p["bsdf"]), p["normalmap"], p["flip_invalid_normals"], p["use_shadowing_function"])

    def to(self, device):
        super().to(device)
        self.inner.to(device)
        return self

    @property
    def param_names(self):
        return super().param_names + tuple(f"bsdf.{k}" for k in self.inner.param_names)

    def params(self):
        out = super().params()
        out.update({f"bsdf.{k}": v for k, v in self.inner.params().items()})
        return out

    def set_param(self, key, value):
        if key.startswith("bsdf."):
            self.inner.set_param(key[5:], value)
            return
        super().set_param(key, value)

    # -- the perturbed frame ---------------------------------------------------------------------
    def _normal(self, sp):
        """The perturbed normal in the unperturbed shading frame, (N, 3) unit."""
        c = self.at(sp).normalmap
        c = c.expand(sp.rows, 3) if c.dim() == 1 else c
        n = 2 * c.to(sp.wo.dtype) - 1
        if self.flip:
            back = (sp.wo_local[:, 2] * dot(sp.wo_local, n)) <= 0
            n = torch.where(back[:, None], n * torch.tensor([-1.0, -1.0, 1.0], dtype=n.dtype, device=n.device), n)
        return torch.nn.functional.normalize(n, dim=-1)

    def _frame(self, sp) -> Frame:
        self._n_loc = n_loc = self._normal(sp)
        return Frame.from_normal_tangent(sp.frame.to_world(n_loc), sp.frame.s)

    def _shadowing(self, wl):
        """Estevez et al.'s term for directions wl (N, 3) in the unperturbed frame."""
        n = self._n_loc
        tan2 = lambda v: (v[:, 0] ** 2 + v[:, 1] ** 2) / (v[:, 2] ** 2).clamp_min(1e-30)  # noqa: E731
        a2 = (0.125 * tan2(n)).clamp_max(1.0)
        return 2 / (1 + (1 + a2 * tan2(wl)).sqrt())

    def _same_side(self, sp, wi, wi_p):
        return (sp.to_local(wi)[:, 2] * wi_p[:, 2]) > 0

    def eval(self, sp, wi):
        f, _ = self.eval_pdf(sp, wi)
        return f

    def pdf(self, sp, wi):
        return self.eval_pdf(sp, wi)[1]

    def eval_pdf(self, sp, wi):
        fr = self._frame(sp)
        wo_p, wi_p = fr.to_local(sp.wo), fr.to_local(wi)
        f, p = self.inner.at(sp).eval_pdf_local(wo_p, wi_p)
        ok = self._same_side(sp, wi, wi_p)
        if self.shadowing:
            f = f * self._shadowing(sp.to_local(wi))[:, None]
        return torch.where(ok[:, None], f, 0.0), torch.where(ok, p, 0.0)

    def sample(self, sp, u1, u2) -> BSDFSample:
        """The nested material sampled in the perturbed frame. With gradients wanted, smooth
        samples are re-weighted as eval / stopgrad(pdf) in the attached frame (so the normal map
        and the shading normal get their derivatives, as BSDF.sample does), and delta
        directions are re-derived in it."""
        fr = self._frame(sp)
        inner = self.inner.at(sp)
        wo_p = fr.to_local(sp.wo)
        s = inner.sample_local(wo_p.detach(), u1, u2)
        wi = Frame(fr.s.detach(), fr.t.detach(), fr.n.detach()).to_world(s.wi).detach()
        ok = (s.pdf > 0) & self._same_side(sp, wi, s.wi)
        shadow = (lambda w: self._shadowing(sp.to_local(w))[:, None]) if self.shadowing else (lambda w: 1.0)  # noqa: E731
        weight = s.weight * shadow(wi)
        if torch.is_grad_enabled() and self._needs_grad(sp):
            smooth = ok & ~s.is_delta
            f, _ = self.eval_pdf(sp, wi)
            weight = torch.where(smooth[:, None], f / torch.where(smooth, s.pdf, torch.ones_like(s.pdf))[:, None].detach(),
                                 weight)
            wl = inner.delta_direction_local(wo_p, s) if self.has_delta else None
            if wl is not None:
                wi = torch.where(s.is_delta[:, None], fr.to_world(wl), wi)
                weight = torch.where(s.is_delta[:, None], inner.sample_local(wo_p, u1, u2).weight * shadow(wi), weight)
        return BSDFSample(wi, torch.where(ok[:, None], weight, 0.0), torch.where(ok, s.pdf, 0.0),
                          s.is_delta, s.eta)

    def albedo(self, sp):
        fr = self._frame(sp)
        return self.inner.at(sp).albedo_local(fr.to_local(sp.wo)).detach()

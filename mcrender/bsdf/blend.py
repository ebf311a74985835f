"""A linear blend of two BSDFs (Mitsuba's `blendbsdf`): f = (1 - w) f₀ + w f₁.

Sampling picks BSDF 1 with probability w (else 0) and samples it, reusing the lobe number
rescaled. A smooth direction is weighted by the blend's own eval / pdf, where the pdf is the
mixture (1 - w) p₀ + w p₁ of the two smooth densities (the density the direction was drawn
from), so light sampling and MIS see one consistent BSDF; a delta direction keeps the chosen
BSDF's weight (blend and choice probabilities cancel).
"""
from __future__ import annotations

import copy

import torch

from ..registry import BSDFS, Param
from .base import BSDF, BSDFSample


def refuse_world_space_inner(inner: BSDF, owner: str) -> None:
    """Materials that work on the shading point's frame (normalmap) cannot be nested inside a
    local-frame wrapper: put the wrapper inside them instead."""
    if not getattr(inner, "local_contract", True):
        from ..errors import ParameterError
        raise ParameterError(f"{owner}: a nested '{inner.name}' must be the outermost material "
                             f"(put the {owner} inside the {inner.name} instead)")


@BSDFS.register
class BlendBSDF(BSDF):
    """f = (1 - weight) · bsdf_0 + weight · bsdf_1."""

    name = "blendbsdf"
    parameters = (
        Param("weight", "float", 0.5, 0.0, 1.0, doc="share of the second BSDF", differentiable=True,
              texture=True),
        Param("bsdf_0", "bsdf", doc="the first nested material"),
        Param("bsdf_1", "bsdf", doc="the second nested material"),
    )
    examples = ({"weight": 0.3, "bsdf_0": {"type": "diffuse", "reflectance": 0.6},
                 "bsdf_1": {"type": "roughconductor", "alpha": 0.2, "distribution": "ggx"}},)

    def __init__(self, bsdf_0: BSDF, bsdf_1: BSDF, weight=0.5, device="cpu"):
        for b in (bsdf_0, bsdf_1):
            refuse_world_space_inner(b, self.name)
        self.parts = (bsdf_0, bsdf_1)
        self._init_params({"weight": weight}, device)
        self.has_delta = bsdf_0.has_delta or bsdf_1.has_delta
        self.has_smooth = bsdf_0.has_smooth or bsdf_1.has_smooth

    @classmethod
    def from_params(cls, p):
        from . import build_bsdf
        return cls(build_bsdf(p["bsdf_0"]), build_bsdf(p["bsdf_1"]), p["weight"])

    # -- parameters: the blend's weight and the nested ones, prefixed --------------------------
    @property
    def param_names(self):
        return BSDF.param_names.fget(self) + tuple(f"bsdf_{i}.{k}" for i, b in enumerate(self.parts)
                                                   for k in b.param_names)

    def params(self):
        out = BSDF.params(self)  # the weight, or its texture's tensors ('weight.data')
        for i, b in enumerate(self.parts):
            out.update({f"bsdf_{i}.{k}": v for k, v in b.params().items()})
        return out

    def set_param(self, key, value):
        if key.startswith("bsdf_") and "." in key:
            i, rest = key.split(".", 1)
            self.parts[int(i[5:])].set_param(rest, value)
            return
        super().set_param(key, value)

    def to(self, device):
        self.weight = self.weight.to(device)
        for b in self.parts:
            b.to(device)
        return self

    # -- local frame ---------------------------------------------------------------------------
    def _col(self):
        """The weight as a column for RGB values: () or (N, 1) (a texture)."""
        w = self.weight
        return w if w.dim() == 0 else w[:, None]

    def at(self, sp):
        b = super().at(sp)  # the weight
        parts = tuple(p.at(sp) for p in self.parts)
        if b is self and all(q is p for q, p in zip(parts, self.parts)):
            return self
        b = copy.copy(b)
        b.parts = parts
        return b

    def eval_local(self, wo, wi):
        w = self._col()
        return (1 - w) * self.parts[0].eval_local(wo, wi) + w * self.parts[1].eval_local(wo, wi)

    def pdf_local(self, wo, wi):
        w = self.weight.detach()
        return (1 - w) * self.parts[0].pdf_local(wo, wi) + w * self.parts[1].pdf_local(wo, wi)

    def eval_pdf_local(self, wo, wi):
        (f0, p0), (f1, p1) = (b.eval_pdf_local(wo, wi) for b in self.parts)
        w, wd = self._col(), self.weight.detach()
        return (1 - w) * f0 + w * f1, (1 - wd) * p0 + wd * p1

    def sample_local(self, wo, u1, u2):
        w = self.weight.detach().to(u1.dtype).expand_as(u1)
        second = u1 >= 1 - w
        # the lobe number, rescaled within the chosen BSDF's share
        u_in = torch.where(second, (u1 - (1 - w)) / w.clamp_min(1e-30), u1 / (1 - w).clamp_min(1e-30)).clamp(0, 1 - 2 ** -24)
        s0, s1 = (b.sample_local(wo, u_in, u2) for b in self.parts)
        pick = lambda a, b: torch.where(second.view(-1, *([1] * (a.dim() - 1))), b, a)  # noqa: E731
        wi, delta = pick(s0.wi, s1.wi), pick(s0.is_delta, s1.is_delta)
        valid = pick(s0.pdf, s1.pdf) > 0
        f, p = self.eval_pdf_local(wo, wi)
        p = p.detach()
        smooth = valid & ~delta & (p > 0)
        w_smooth = f / torch.where(smooth, p, torch.ones_like(p))[:, None]
        # a delta sample: the chosen part's weight times c / stopgrad(c), c its blend coefficient
        # (1 in value; it carries ∂/∂weight through the discrete choice)
        c = torch.where(second, self.weight.expand_as(u1), 1 - self.weight.expand_as(u1))
        w_delta = pick(s0.weight, s1.weight) * (c / c.detach().clamp_min(1e-30))[:, None]
        weight = torch.where(smooth[:, None], w_smooth, torch.where((valid & delta)[:, None], w_delta, 0.0))
        pdf = torch.where(smooth, p, torch.where(valid & delta, pick(s0.pdf, s1.pdf), torch.zeros_like(p)))
        return BSDFSample(wi, weight, pdf, delta, pick(s0.eta, s1.eta))

    def delta_direction_local(self, wo, s):
        ws = [b.delta_direction_local(wo, s) for b in self.parts]
        if all(x is None for x in ws):
            return None
        # each part answers for the rows whose direction it produced (its own test on s.wi)
        return ws[1] if ws[0] is None else ws[0] if ws[1] is None else torch.where(
            ((ws[0].detach() - s.wi).norm(dim=-1, keepdim=True) < 1e-4), ws[0], ws[1])

    def albedo_local(self, wo):
        w = self._col().detach()
        return (1 - w) * self.parts[0].albedo_local(wo) + w * self.parts[1].albedo_local(wo)


@BSDFS.register
class NullBSDF(BSDF):
    """Passes light straight through (Mitsuba's `null`): a delta transmission wi = -wo of
    weight 1 (the ray continues as if the surface were not there; the crossing counts as a
    bounce, as in Mitsuba)."""

    name = "null"
    has_delta, has_smooth = True, False
    parameters = ()

    def eval_local(self, wo, wi):
        return wo.new_zeros(wo.shape[0], 3)

    def pdf_local(self, wo, wi):
        return wo.new_zeros(wo.shape[0])

    def sample_local(self, wo, u1, u2):
        n = wo.shape[0]
        ok = wo[:, 2] != 0
        return BSDFSample(-wo, ok[:, None].to(wo.dtype).expand(n, 3), ok.to(wo.dtype),
                          torch.ones(n, dtype=torch.bool, device=wo.device), torch.ones_like(wo[:, 0]))

    def delta_direction_local(self, wo, s):
        return -wo

    def albedo_local(self, wo):
        return torch.ones(wo.shape[0], 3, dtype=wo.dtype, device=wo.device)


@BSDFS.register
class MaskBSDF(BlendBSDF):
    """Opacity (Mitsuba's `mask`): the nested material with probability `opacity`, else the
    surface is passed through (`null`). Shadow rays are blocked by masked surfaces, as in
    Mitsuba: light behind a mask arrives by the paths that pass through it (BSDF sampling),
    which stays unbiased; a cut-out leaf is a textured opacity of 0 and 1."""

    name = "mask"
    parameters = (
        Param("opacity", "float", 0.5, 0.0, 1.0, doc="probability of the nested material", differentiable=True,
              texture=True),
        Param("bsdf", "bsdf", doc="the nested material"),
    )
    examples = ({"opacity": 0.4, "bsdf": {"type": "diffuse", "reflectance": 0.7}},)

    def __init__(self, bsdf: BSDF, opacity=0.5, device="cpu"):
        refuse_world_space_inner(bsdf, self.name)
        self.parts = (NullBSDF(), bsdf)
        self._init_params({"opacity": opacity}, device)
        self.has_delta, self.has_smooth = True, bsdf.has_smooth

    @classmethod
    def from_params(cls, p):
        from . import build_bsdf
        return cls(build_bsdf(p["bsdf"]), p["opacity"])

    # the blend's weight is the opacity
    @property
    def weight(self):
        return self.opacity

    @weight.setter
    def weight(self, v):
        self.opacity = v

    @property
    def param_names(self):
        base = tuple(f"opacity.{k}" for k in self.textures["opacity"].params()) if "opacity" in self.textures \
            else ("opacity",)
        return base + tuple(f"bsdf.{k}" for k in self.parts[1].param_names)

    def params(self):
        out = {f"opacity.{k}": v for k, v in self.textures["opacity"].params().items()} if "opacity" in self.textures \
            else {"opacity": self.opacity}
        out.update({f"bsdf.{k}": v for k, v in self.parts[1].params().items()})
        return out

    def set_param(self, key, value):
        if key.startswith("bsdf."):
            self.parts[1].set_param(key[5:], value)
            return
        BSDF.set_param(self, key, value)

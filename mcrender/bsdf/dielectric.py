"""Smooth dielectric interface (Mitsuba's `dielectric`): delta reflection with probability F,
delta refraction otherwise (Snell's law; the notes' "lom svetla"), and `twosided`.

Radiance crossing the interface is scaled by η_ti² (Mitsuba's radiance mode). Weights are
F/stopgrad(F) and (1-F)/stopgrad(1-F), so gradients with respect to the IOR survive the
discrete choice.
"""
from __future__ import annotations

import copy

import torch

from ..errors import ParameterError
from ..registry import BSDFS, Param
from .base import BSDF, BSDFSample, DeltaBSDF, reflect_local
from .fresnel import fresnel_dielectric

# Mitsuba's named indices of refraction
IOR = {"vacuum": 1.0, "helium": 1.00004, "hydrogen": 1.00013, "air": 1.000277, "carbon dioxide": 1.00045,
       "water": 1.333, "acetone": 1.36, "ethanol": 1.361, "carbon tetrachloride": 1.461, "glycerol": 1.4729,
       "benzene": 1.501, "silicone oil": 1.52045, "bromine": 1.661, "water ice": 1.31, "fused quartz": 1.458,
       "pyrex": 1.47, "acrylic glass": 1.49, "polypropylene": 1.49, "bk7": 1.5046, "sodium chloride": 1.544,
       "amber": 1.55, "pet": 1.575, "diamond": 2.419}


# the parameters of the smooth and the thin dielectric (Mitsuba's names and defaults)
DIELECTRIC_PARAMS = (
    Param("int_ior", "ior", "bk7", 1e-6, None, doc="interior IOR (number or name)", differentiable=True),
    Param("ext_ior", "ior", "air", 1e-6, None, doc="exterior IOR (number or name)", differentiable=True),
    Param("specular_reflectance", "rgb", 1.0, 0.0, 1.0, differentiable=True, texture=True),
    Param("specular_transmittance", "rgb", 1.0, 0.0, 1.0, differentiable=True, texture=True),
)


def ior_value(v):
    """A number, or one of Mitsuba's named indices of refraction."""
    if isinstance(v, str):
        if v.lower() not in IOR:
            raise ParameterError(f"unknown IOR name {v!r}; known: {', '.join(sorted(IOR))}")
        return IOR[v.lower()]
    return v


@BSDFS.register
class SmoothDielectric(DeltaBSDF):
    """Smooth glass-like interface: Fresnel-weighted delta reflection and refraction."""

    name = "dielectric"
    parameters = DIELECTRIC_PARAMS
    examples = ({}, {"int_ior": 1.33, "ext_ior": 1.0})

    def __init__(self, int_ior=1.5046, ext_ior=1.000277, specular_reflectance=1.0,
                 specular_transmittance=1.0, device="cpu"):
        self._init_params({"int_ior": ior_value(int_ior), "ext_ior": ior_value(ext_ior),
                           "specular_reflectance": specular_reflectance,
                           "specular_transmittance": specular_transmittance}, device)

    @property
    def eta(self):
        return self.int_ior / self.ext_ior

    @staticmethod
    def _refract(wo, cos_t, eta_ti):
        wt = torch.stack([-eta_ti * wo[:, 0], -eta_ti * wo[:, 1], cos_t], -1)
        return wt / wt.norm(dim=-1, keepdim=True).clamp_min(1e-30)

    def delta_direction_local(self, wo, s):
        _, cos_t, eta_ti = fresnel_dielectric(wo[:, 2], self.eta)
        reflected = (s.wi[:, 2] * wo[:, 2].detach()) > 0
        return torch.where(reflected[:, None], reflect_local(wo), self._refract(wo, cos_t, eta_ti))

    def sample_local(self, wo, u1, u2):
        F, cos_t, eta_ti = fresnel_dielectric(wo[:, 2], self.eta)
        Fd = F.detach()
        refl = u1 < Fd
        wi = torch.where(refl[:, None], reflect_local(wo), self._refract(wo, cos_t.detach(), eta_ti.detach()))
        one = torch.ones_like(F)
        w_r = F / torch.where(Fd > 0, Fd, one)
        w_t = (1 - F) / torch.where(Fd < 1, 1 - Fd, one) * eta_ti * eta_ti
        weight = torch.where(refl[:, None], w_r[:, None] * self.specular_reflectance,
                             w_t[:, None] * self.specular_transmittance)
        n = wo.shape[0]
        eta_cross = torch.where(refl, one, 1 / eta_ti.detach())
        pdf = torch.where(refl, Fd, 1 - Fd)
        ok = pdf > 0
        weight = torch.where(ok[:, None], weight, 0.0)
        return BSDFSample(wi, weight, torch.where(ok, one, 0 * one),
                          torch.ones(n, dtype=torch.bool, device=wo.device), eta_cross)

    def albedo_local(self, wo):
        return torch.ones(wo.shape[0], 3, dtype=wo.dtype, device=wo.device)


@BSDFS.register
class TwoSided(BSDF):
    """Makes a one-sided BSDF reflect on both sides (Mitsuba's `twosided`)."""

    name = "twosided"
    parameters = (Param("bsdf", "bsdf", doc="the nested material"),)
    examples = ({"bsdf": {"type": "diffuse", "reflectance": 0.7}},
                {"bsdf": {"type": "roughconductor", "alpha": 0.5}})

    def __init__(self, inner: BSDF):
        from .blend import refuse_world_space_inner
        refuse_world_space_inner(inner, self.name)
        self.inner = inner
        self.has_delta, self.has_smooth = inner.has_delta, inner.has_smooth

    @classmethod
    def from_params(cls, p):
        from . import build_bsdf
        return cls(build_bsdf(p["bsdf"]))

    def at(self, sp):
        inner = self.inner.at(sp)
        if inner is self.inner:
            return self
        b = copy.copy(self)
        b.inner = inner
        return b

    @property
    def param_names(self):
        return self.inner.param_names

    def params(self):
        return self.inner.params()

    def set_param(self, key, value):
        self.inner.set_param(key, value)

    def to(self, device):
        self.inner.to(device)
        return self

    @staticmethod
    def _flip(w, flip):
        return torch.where(flip[:, None], w * torch.tensor([1.0, 1.0, -1.0], dtype=w.dtype, device=w.device), w)

    def eval_local(self, wo, wi):
        f = wo[:, 2] < 0
        return self.inner.eval_local(self._flip(wo, f), self._flip(wi, f))

    def pdf_local(self, wo, wi):
        f = wo[:, 2] < 0
        return self.inner.pdf_local(self._flip(wo, f), self._flip(wi, f))

    def eval_pdf_local(self, wo, wi):
        f = wo[:, 2] < 0
        return self.inner.eval_pdf_local(self._flip(wo, f), self._flip(wi, f))

    def sample_local(self, wo, u1, u2):
        f = wo[:, 2] < 0
        s = self.inner.sample_local(self._flip(wo, f), u1, u2)
        return BSDFSample(self._flip(s.wi, f), s.weight, s.pdf, s.is_delta, s.eta)

    def delta_direction_local(self, wo, s):
        f = wo[:, 2].detach() < 0
        inner = BSDFSample(self._flip(s.wi, f), s.weight, s.pdf, s.is_delta, s.eta)
        w = self.inner.delta_direction_local(self._flip(wo, f), inner)
        return None if w is None else self._flip(w, f)

    def albedo_local(self, wo):
        f = wo[:, 2] < 0
        return self.inner.albedo_local(self._flip(wo, f))


@BSDFS.register
class ThinDielectric(DeltaBSDF):
    """A thin dielectric sheet (Mitsuba's `thindielectric`, a window pane): delta reflection and
    straight-through delta transmission, with the sheet's internal reflections summed in closed
    form, R = F + (1 - F)² F / (1 - F²) = 2F / (1 + F), T = 1 - R; both sides alike."""

    name = "thindielectric"
    parameters = DIELECTRIC_PARAMS
    examples = ({"int_ior": 1.8, "specular_transmittance": [0.9, 0.6, 0.3]},)

    def __init__(self, int_ior=1.5046, ext_ior=1.000277, specular_reflectance=1.0,
                 specular_transmittance=1.0, device="cpu"):
        self._init_params({"int_ior": ior_value(int_ior), "ext_ior": ior_value(ext_ior),
                           "specular_reflectance": specular_reflectance,
                           "specular_transmittance": specular_transmittance}, device)

    def _R(self, cos_o):
        F, _, _ = fresnel_dielectric(cos_o.abs(), self.int_ior / self.ext_ior)
        return 2 * F / (1 + F)

    def delta_direction_local(self, wo, s):
        reflected = (s.wi[:, 2] * wo[:, 2].detach()) > 0
        return torch.where(reflected[:, None], reflect_local(wo), -wo)

    def sample_local(self, wo, u1, u2):
        R = self._R(wo[:, 2])
        Rd = R.detach()
        refl = u1 < Rd
        one = torch.ones_like(R)
        w_r = R / torch.where(Rd > 0, Rd, one)
        w_t = (1 - R) / torch.where(Rd < 1, 1 - Rd, one)
        weight = torch.where(refl[:, None], w_r[:, None] * self.specular_reflectance,
                             w_t[:, None] * self.specular_transmittance)
        pdf = torch.where(refl, Rd, 1 - Rd)
        ok = (pdf > 0) & (wo[:, 2] != 0)
        n = wo.shape[0]
        return BSDFSample(torch.where(refl[:, None], reflect_local(wo), -wo), torch.where(ok[:, None], weight, 0.0),
                          ok.to(wo.dtype), torch.ones(n, dtype=torch.bool, device=wo.device), one.detach())

    def albedo_local(self, wo):
        R = self._R(wo[:, 2]).detach()[:, None]
        return R * self.specular_reflectance.detach() + (1 - R) * self.specular_transmittance.detach()

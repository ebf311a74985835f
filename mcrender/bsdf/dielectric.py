"""Smooth dielectric interface: delta reflection with probability F, delta refraction otherwise
(Snell's law; the notes' "lom svetla"). Radiance crossing the interface is scaled by η_ti²
(Mitsuba's radiance mode). Weights are F/stopgrad(F) and (1-F)/stopgrad(1-F), so gradients with
respect to the IOR survive the discrete choice.
"""
from __future__ import annotations

import torch

from .base import BSDF, BSDFSample, as_param, reflect_local
from .fresnel import fresnel_dielectric


class SmoothDielectric(BSDF):
    name = "dielectric"
    has_delta = True
    has_smooth = False
    param_names = ("int_ior", "ext_ior", "specular_reflectance", "specular_transmittance")

    def __init__(self, int_ior=1.5046, ext_ior=1.000277, specular_reflectance=1.0,
                 specular_transmittance=1.0, device="cpu"):
        self.int_ior = as_param(int_ior, "int_ior", 1, 1e-6, None, device, owner="dielectric")
        self.ext_ior = as_param(ext_ior, "ext_ior", 1, 1e-6, None, device, owner="dielectric")
        self.specular_reflectance = as_param(specular_reflectance, "specular_reflectance", 3, 0, 1, device, owner="dielectric")
        self.specular_transmittance = as_param(specular_transmittance, "specular_transmittance", 3, 0, 1, device, owner="dielectric")

    @property
    def eta(self):
        return self.int_ior / self.ext_ior

    def eval_local(self, wo, wi):
        return torch.zeros(wo.shape[0], 3, dtype=wo.dtype, device=wo.device)

    def pdf_local(self, wo, wi):
        return torch.zeros(wo.shape[0], dtype=wo.dtype, device=wo.device)

    def sample_local(self, wo, u1, u2):
        F, cos_t, eta_ti = fresnel_dielectric(wo[:, 2], self.eta)
        Fd = F.detach()
        refl = u1 < Fd
        wr = reflect_local(wo)
        wt = torch.stack([-eta_ti.detach() * wo[:, 0], -eta_ti.detach() * wo[:, 1], cos_t.detach()], -1)
        wt = wt / wt.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        wi = torch.where(refl[:, None], wr, wt)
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


class TwoSided(BSDF):
    """Makes a one-sided BSDF reflect on both sides (Mitsuba's `twosided`)."""

    name = "twosided"

    def __init__(self, inner: BSDF):
        self.inner = inner
        self.has_delta, self.has_smooth = inner.has_delta, inner.has_smooth
        self.param_names = inner.param_names

    @property
    def params(self):
        return self.inner.params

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

    def sample_local(self, wo, u1, u2):
        f = wo[:, 2] < 0
        s = self.inner.sample_local(self._flip(wo, f), u1, u2)
        return BSDFSample(self._flip(s.wi, f), s.weight, s.pdf, s.is_delta, s.eta)

    def albedo_local(self, wo):
        f = wo[:, 2] < 0
        return self.inner.albedo_local(self._flip(wo, f))

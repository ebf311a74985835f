"""Conductors: GGX rough conductor (Walter et al. 2007, separable Smith masking, VNDF sampling)
and the smooth (perfect mirror) conductor. Fresnel: complex IOR, or none (F = 1).
"""
from __future__ import annotations

import torch

from ..sampling.ggx import ggx_d, ggx_g1, ggx_pdf_visible, ggx_sample_visible
from .albedo_table import lookup, tabulate_albedo
from .base import BSDF, BSDFSample, as_param, reflect_local, smooth_sample_result
from .fresnel import fresnel_conductor


class _ConductorFresnel:
    def _init_fresnel(self, eta, k, specular_reflectance, device, owner):
        self.specular_reflectance = as_param(specular_reflectance, "specular_reflectance", 3, 0, 1, device, owner=owner)
        self.use_fresnel = eta is not None
        self.eta = as_param(eta if eta is not None else 0.0, "eta", 3, 0, None, device, owner=owner)
        self.k = as_param(k if k is not None else 1.0, "k", 3, 0, None, device, owner=owner)

    def fresnel(self, cos_i):
        if not self.use_fresnel:  # Mitsuba's material="none": a 100% reflector
            return self.specular_reflectance.expand(cos_i.shape[0], 3)
        return fresnel_conductor(cos_i, self.eta, self.k) * self.specular_reflectance


class RoughConductor(BSDF, _ConductorFresnel):
    """f = F(wi·h) D(h) G1(wo) G1(wi) / (4 cos θo cos θi); α in [1e-4, 1] (isotropic GGX)."""

    name = "roughconductor"
    param_names = ("alpha", "eta", "k", "specular_reflectance")

    def __init__(self, alpha=0.1, eta=None, k=None, specular_reflectance=1.0, device="cpu"):
        self.alpha = as_param(alpha, "alpha", 1, 1e-4, 1.0, device, owner="roughconductor")
        self._init_fresnel(eta, k, specular_reflectance, device, "roughconductor")
        self._table = None

    def _invalidate(self):
        self._table = None

    def _h(self, wo, wi):
        h = wo + wi
        return h / h.norm(dim=-1, keepdim=True).clamp_min(1e-30)

    def eval_local(self, wo, wi):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        h = self._h(wo, wi)
        a = self.alpha
        D = ggx_d(h, a)
        G = ggx_g1(wo, h, a) * ggx_g1(wi, h, a)
        F = self.fresnel((wi * h).sum(-1))
        val = F * (D * G / (4 * wo[:, 2].clamp_min(1e-30)))[:, None]
        return torch.where(ok[:, None], val, 0.0)

    def pdf_local(self, wo, wi):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        h = self._h(wo, wi)
        a = self.alpha.detach()
        # VNDF: p(wi) = p(h | wo) / (4 wo·h) = G1(wo) D(h) / (4 cos θo)
        p = ggx_pdf_visible(wo, h, a) / (4 * (wo * h).sum(-1).clamp_min(1e-30))
        return torch.where(ok, p, 0.0)

    def sample_local(self, wo, u1, u2):
        a = self.alpha.detach()
        up = torch.tensor([0.0, 0.0, 1.0], dtype=wo.dtype, device=wo.device)
        m = ggx_sample_visible(torch.where(wo[:, 2:3] > 0, wo, up), u2, a)
        wi = 2 * (wo * m).sum(-1, keepdim=True) * m - wo
        wi = wi / wi.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        return smooth_sample_result(self, wo, wi, (wo[:, 2] > 0) & (wi[:, 2] > 0))

    def albedo_local(self, wo):
        if self._table is None:
            self._table = tabulate_albedo(lambda w, u1, u2: self.sample_local(w, u1, u2).weight,
                                          device=self.alpha.device)
        return lookup(self._table, wo[:, 2])


class SmoothConductor(BSDF, _ConductorFresnel):
    """Perfect mirror (Dirac delta reflection) with conductor Fresnel or none."""

    name = "conductor"
    has_delta = True
    has_smooth = False
    param_names = ("eta", "k", "specular_reflectance")

    def __init__(self, eta=None, k=None, specular_reflectance=1.0, device="cpu"):
        self._init_fresnel(eta, k, specular_reflectance, device, "conductor")

    def eval_local(self, wo, wi):
        return torch.zeros(wo.shape[0], 3, dtype=wo.dtype, device=wo.device)

    def pdf_local(self, wo, wi):
        return torch.zeros(wo.shape[0], dtype=wo.dtype, device=wo.device)

    def sample_local(self, wo, u1, u2):
        ok = wo[:, 2] > 0
        w = torch.where(ok[:, None], self.fresnel(wo[:, 2]), 0.0)
        n = wo.shape[0]
        return BSDFSample(reflect_local(wo), w, ok.to(wo.dtype), torch.ones(n, dtype=torch.bool, device=wo.device),
                          torch.ones(n, dtype=wo.dtype, device=wo.device))

    def albedo_local(self, wo):
        return torch.where((wo[:, 2] > 0)[:, None], self.fresnel(wo[:, 2]).detach(), 0.0)

"""Energy-normalized modified Phong (Lafortune & Willems 1994):
f = kd/π + ks (n+2)/(2π) cos^n α, α the angle between wi and the mirror direction of wo.
Sampled as a mixture: cosine hemisphere with probability ∝ mean(kd), the power-cosine lobe
around the mirror direction with probability ∝ mean(ks). Lobe samples below the surface fail.
"""
from __future__ import annotations

import math

import torch

from ..errors import ParameterError
from ..registry import BSDFS, Param
from ..sampling.frame import Frame
from ..sampling.warps import sample_cosine_hemisphere, sample_power_cosine
from ..vecmath import dot
from .albedo_table import lookup, tabulate_albedo
from .base import BSDF, reflect_local, smooth_sample_result


@BSDFS.register
class Phong(BSDF):
    """Energy-normalized modified Phong: a diffuse and a power-cosine specular lobe."""

    name = "phong"
    parameters = (
        Param("diffuse_reflectance", "rgb", 0.5, 0.0, 1.0, doc="kd", differentiable=True),
        Param("specular_reflectance", "rgb", 0.2, 0.0, 1.0, doc="ks (kd + ks <= 1)", differentiable=True),
        Param("exponent", "float", 30.0, 0.0, None, doc="Phong exponent n", differentiable=True),
    )
    examples = tuple({"diffuse_reflectance": 0.3, "specular_reflectance": 0.6, "exponent": n}
                     for n in (1.0, 10.0, 100.0, 1000.0))

    def __init__(self, diffuse_reflectance=0.5, specular_reflectance=0.2, exponent=30.0, device="cpu"):
        self._init_params({"diffuse_reflectance": diffuse_reflectance,
                           "specular_reflectance": specular_reflectance, "exponent": exponent}, device)
        if bool(((self.diffuse_reflectance + self.specular_reflectance).detach() > 1 + 1e-6).any()):
            raise ParameterError("phong: diffuse_reflectance + specular_reflectance must be <= 1 "
                                 "per channel (energy conservation)")
        self._table = None

    def _invalidate(self):
        self._table = None

    def _spec_prob(self):
        kd = self.diffuse_reflectance.detach().mean()
        ks = self.specular_reflectance.detach().mean()
        tot = kd + ks
        return (ks / tot) if tot > 0 else torch.zeros_like(tot)

    @staticmethod
    def _cos_alpha(wo, wi):
        """(both above the surface, 1 - cos α) with 1 - cos α = |wi - r|² / 2 (no cancellation
        near the mirror direction r, where a lobe of exponent 1e5 lives)."""
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        d = wi - reflect_local(wo)
        return ok, (0.5 * dot(d, d)).clamp(0, 1)

    @staticmethod
    def _cos_pow(t, n):
        """cos^n α from t = 1 - cos α: exp(n log1p(-t)); 0 beyond 90° (t = 1), 1 for n = 0."""
        lobe = torch.exp(n * torch.log1p(-t.clamp(max=1 - 1e-7)))
        return torch.where(t < 1, lobe, (n == 0).to(t.dtype) * torch.ones_like(t))

    def _lobe(self, wo, wi):
        """(both above the surface, cos^n α), differentiable in the exponent."""
        ok, t = self._cos_alpha(wo, wi)
        return ok, self._cos_pow(t, self.exponent)

    def _eval(self, ok, lobe, wi):
        n = self.exponent
        spec = (n + 2) / (2 * math.pi) * lobe
        f = self.diffuse_reflectance / math.pi + self.specular_reflectance * spec[:, None]
        return torch.where(ok[:, None], f * wi[:, 2:3], 0.0)

    def _pdf(self, ok, lobe, wi):
        n = self.exponent.detach()
        ps = self._spec_prob()
        p = (1 - ps) * wi[:, 2] / math.pi + ps * (n + 1) / (2 * math.pi) * lobe.detach()
        return torch.where(ok, p, 0.0)

    def eval_local(self, wo, wi):
        return self._eval(*self._lobe(wo, wi), wi)

    def pdf_local(self, wo, wi):
        return self._pdf(*self._lobe(wo, wi), wi)

    def eval_pdf_local(self, wo, wi):
        ok, lobe = self._lobe(wo, wi)  # shared: cos^n of the angle to the mirror direction
        return self._eval(ok, lobe, wi), self._pdf(ok, lobe, wi)

    def sample_local(self, wo, u1, u2):
        ps = self._spec_prob()
        lobe = Frame.from_normal(reflect_local(wo)).to_world(sample_power_cosine(u2, self.exponent.detach()))
        wi = torch.where((u1 < ps)[:, None], lobe, sample_cosine_hemisphere(u2))
        return smooth_sample_result(self, wo, wi, (wo[:, 2] > 0) & (wi[:, 2] > 0))

    def albedo_local(self, wo):
        if self._table is None:
            # ρ_spec(μo) for ks = 1: the lobe integral clipped by the horizon
            n = float(self.exponent.detach())
            dev = self.exponent.device

            def spec_weight(w, u1, u2):
                wi = Frame.from_normal(reflect_local(w)).to_world(sample_power_cosine(u2, n))
                return ((n + 2) / (n + 1) * wi[:, 2].clamp_min(0))[:, None].expand(-1, 3)

            self._table = tabulate_albedo(spec_weight, device=dev)
        kd = self.diffuse_reflectance.detach()
        ks = self.specular_reflectance.detach()
        return torch.where((wo[:, 2] > 0)[:, None], kd + ks * lookup(self._table, wo[:, 2]), 0.0)

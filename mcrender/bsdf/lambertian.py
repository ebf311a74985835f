"""Lambertian diffuse reflection, f = R / π (one-sided): Mitsuba's `diffuse`."""
from __future__ import annotations

import math

import torch

from ..registry import BSDFS, Param
from ..sampling.warps import sample_cosine_hemisphere
from .base import BSDF, BSDFSample


@BSDFS.register
class Lambertian(BSDF):
    """Ideal diffuse reflector f = R / π, sampled by the cosine-weighted hemisphere."""

    name = "diffuse"
    parameters = (Param("reflectance", "rgb", 0.5, 0.0, 1.0, doc="albedo R", differentiable=True, texture=True),)
    examples = ({"reflectance": [0.2, 0.5, 0.8]},)

    def __init__(self, reflectance=0.5, device="cpu"):
        self._init_params({"reflectance": reflectance}, device)

    def merge_key(self):
        return ()  # diffuse materials differ only in their reflectance

    def eval_local(self, wo, wi):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        return torch.where(ok[:, None], self.reflectance / math.pi * wi[:, 2:3], 0.0)

    def pdf_local(self, wo, wi):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        return torch.where(ok, wi[:, 2] / math.pi, 0.0)

    def sample_local(self, wo, u1, u2):
        wi = sample_cosine_hemisphere(u2)
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        pdf = torch.where(ok, wi[:, 2] / math.pi, 0.0)
        # f cos / pdf = R exactly; written directly so it stays exact and differentiable
        w = torch.where(ok[:, None], self.reflectance.expand(wo.shape[0], 3), 0.0)
        n = wo.shape[0]
        return BSDFSample(wi, w, pdf, torch.zeros(n, dtype=torch.bool, device=wo.device),
                          torch.ones(n, dtype=wo.dtype, device=wo.device))

    def albedo_local(self, wo):
        return torch.where((wo[:, 2] > 0)[:, None], self.reflectance.detach(), 0.0)

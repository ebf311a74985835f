"""Conductors: rough conductor with the GGX (Walter et al. 2007) or Beckmann microfacet
distribution (separable Smith masking; visible-normal or all-normal sampling) and the smooth
(perfect mirror) conductor, Mitsuba's `roughconductor` and `conductor`.
Fresnel: complex IOR (eta, k as RGB), or none (Mitsuba's material = "none": F = 1).
"""
from __future__ import annotations

import torch

from ..errors import ParameterError
from ..registry import BSDFS, Param
from ..vecmath import dot
from .albedo_table import lookup, tabulate_albedo
from .base import BSDF, BSDFSample, DeltaBSDF, reflect_local, smooth_sample_result
from .fresnel import fresnel_conductor
from .microfacet import Microfacet

FRESNEL_PARAMS = (
    Param("material", "str", "none", doc="named metal (Au, Ag, Al, Cu, Cr, ... as Mitsuba's RGB variants; "
                                          "'none': F = 1) or give eta and k"),
    Param("eta", "rgb", None, 0.0, None, doc="real part of the IOR (RGB); absent: no Fresnel", differentiable=True),
    Param("k", "rgb", None, 0.0, None, doc="imaginary part of the IOR (RGB)", differentiable=True),
    Param("specular_reflectance", "rgb", 1.0, 0.0, 1.0, doc="scale of the reflectance", differentiable=True,
          texture=True),
)


class _ConductorFresnel(BSDF):
    def _init_fresnel(self, eta, k, specular_reflectance, device):
        if (eta is None) != (k is None):
            raise ParameterError(f"{self.name}: needs both 'eta' and 'k' (or neither, for F = 1)")
        self.use_fresnel = eta is not None
        self._init_params({"eta": 0.0 if eta is None else eta, "k": 1.0 if k is None else k,
                           "specular_reflectance": specular_reflectance}, device)

    @classmethod
    def from_params(cls, p):
        p = dict(p)
        mat = p.pop("material")
        if mat != "none" and (p["eta"] is not None or p["k"] is not None):
            raise ParameterError(f"conductor: give either material ({mat!r}) or eta and k, not both")
        if mat != "none":
            from .conductor_presets import CONDUCTORS, conductor_preset
            preset = conductor_preset(mat)
            if preset is None:
                raise ParameterError(f"{cls.name}: unknown material {mat!r}; known: none, {', '.join(CONDUCTORS)}")
            p["eta"], p["k"] = preset
        return cls(**p)

    def fresnel(self, cos_i):
        if not self.use_fresnel:  # Mitsuba's material="none": a 100% reflector
            return self.specular_reflectance.expand(cos_i.shape[0], 3)
        return fresnel_conductor(cos_i, self.eta, self.k) * self.specular_reflectance


@BSDFS.register
class RoughConductor(_ConductorFresnel):
    """f = F(wi·h) D(h) G1(wo) G1(wi) / (4 cos θo cos θi); α in [1e-4, 1], isotropic or
    anisotropic (alpha_u along ∂p/∂u, alpha_v across: the shading frame then follows the
    surface's uv parameterisation, as in Mitsuba); GGX or Beckmann (Mitsuba's default), sampled
    by visible normals or by D(m) cos θm."""

    name = "roughconductor"
    parameters = (
        Param("alpha", "float", None, 1e-4, 1.0, doc="roughness (isotropic; 0.1 unless alpha_u/alpha_v)",
              differentiable=True, texture=True),
        Param("alpha_u", "float", None, 1e-4, 1.0, doc="anisotropic roughness along ∂p/∂u (with alpha_v)",
              differentiable=True, texture=True),
        Param("alpha_v", "float", None, 1e-4, 1.0, doc="anisotropic roughness along ∂p/∂v (with alpha_u)",
              differentiable=True, texture=True),
        Param("distribution", "str", "beckmann", choices=("beckmann", "ggx"),
              doc="microfacet distribution (Mitsuba's default: beckmann)"),
        Param("sample_visible", "bool", True, doc="visible-normal sampling (else D(m) cos θm)"),
    ) + FRESNEL_PARAMS
    examples = tuple({"alpha": a, "distribution": "ggx"} for a in (0.01, 0.1, 0.5, 1.0)) + \
        ({"alpha": 0.3, "distribution": "ggx", "eta": [0.2, 0.92, 1.1], "k": [3.9, 2.45, 2.14]},
         {"alpha": 0.3, "distribution": "ggx", "sample_visible": False},
         {"alpha": 0.4, "distribution": "beckmann"},
         {"alpha": 0.4, "distribution": "beckmann", "sample_visible": False},
         {"alpha_u": 0.05, "alpha_v": 0.4, "distribution": "ggx"},
         {"alpha_u": 0.3, "alpha_v": 0.08, "distribution": "beckmann"})

    def __init__(self, alpha=None, eta=None, k=None, specular_reflectance=1.0, device="cpu",
                 distribution="beckmann", sample_visible=True, alpha_u=None, alpha_v=None):
        self.mf = Microfacet(distribution, sample_visible, self.name)
        self.distribution, self.sample_visible = self.mf.distribution, self.mf.sample_visible
        if (alpha_u is None) != (alpha_v is None):
            raise ParameterError(f"{self.name}: anisotropic roughness needs both alpha_u and alpha_v")
        if alpha_u is not None and alpha is not None:
            raise ParameterError(f"{self.name}: give either alpha or alpha_u and alpha_v, not both")
        self.anisotropic = alpha_u is not None
        self.alpha = self.alpha_u = self.alpha_v = None
        if self.anisotropic:
            self._init_params({"alpha_u": alpha_u, "alpha_v": alpha_v}, device)
        else:
            self._init_params({"alpha": 0.1 if alpha is None else alpha}, device)
        self._init_fresnel(eta, k, specular_reflectance, device)
        self._table = None

    # its albedo comes from a table of its own parameters (a merged copy would carry the first's)
    albedo_merges = False

    def merge_key(self):
        return self.distribution, self.sample_visible, self.anisotropic, self.use_fresnel

    @property
    def sampling_iterates(self) -> bool:
        return self.mf.sampling_iterates(self.anisotropic)

    def _invalidate(self):
        self._table = None

    def _prepare_constants(self):
        self.albedo_local(torch.tensor([[0.0, 0.0, 1.0]], device=self.specular_reflectance.device))  # the table

    def _a(self, detach: bool = False):
        """α, or the pair (α_u, α_v)."""
        d = (lambda t: t.detach()) if detach else (lambda t: t)  # noqa: E731
        return (d(self.alpha_u), d(self.alpha_v)) if self.anisotropic else d(self.alpha)

    @staticmethod
    def _half(wo, wi):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        h = wo + wi
        return ok, h / h.norm(dim=-1, keepdim=True).clamp_min(1e-30)

    def _eval(self, ok, h, wo, wi):
        a = self._a()
        D = self.mf.d(h, a)
        G = self.mf.g1(wo, h, a) * self.mf.g1(wi, h, a)
        F = self.fresnel(dot(wi, h))
        val = F * (D * G / (4 * wo[:, 2].clamp_min(1e-30)))[:, None]
        return torch.where(ok[:, None], val, 0.0)

    def _pdf(self, ok, h, wo):
        # p(wi) = p(h | wo) / (4 wo·h); visible normals: = G1(wo) D(h) / (4 cos θo)
        p = self.mf.pdf(wo, h, self._a(True)) / (4 * dot(wo, h).clamp_min(1e-30))
        return torch.where(ok, p, 0.0)

    def eval_local(self, wo, wi):
        ok, h = self._half(wo, wi)
        return self._eval(ok, h, wo, wi)

    def pdf_local(self, wo, wi):
        ok, h = self._half(wo, wi)
        return self._pdf(ok, h, wo)

    def eval_pdf_local(self, wo, wi):
        ok, h = self._half(wo, wi)  # shared: the half vector
        return self._eval(ok, h, wo, wi), self._pdf(ok, h, wo)

    def sample_local(self, wo, u1, u2):
        a = self._a(True)
        up = torch.tensor([0.0, 0.0, 1.0], dtype=wo.dtype, device=wo.device)
        m = self.mf.sample(torch.where(wo[:, 2:3] > 0, wo, up), u2, a)
        wi = 2 * dot(wo, m, keepdim=True) * m - wo
        wi = wi / wi.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        return smooth_sample_result(self, wo, wi, (wo[:, 2] > 0) & (wi[:, 2] > 0))

    def albedo_local(self, wo):
        if self._table is None:
            self._table = tabulate_albedo(lambda w, u1, u2: self.sample_local(w, u1, u2).weight,
                                          device=self.specular_reflectance.device)
        return lookup(self._table, wo[:, 2])


@BSDFS.register
class SmoothConductor(_ConductorFresnel, DeltaBSDF):
    """Perfect mirror (Dirac delta reflection) with conductor Fresnel or none."""

    name = "conductor"
    parameters = FRESNEL_PARAMS
    examples = ({}, {"eta": [0.2, 0.9, 1.1], "k": [3.9, 2.4, 2.2]})

    def __init__(self, eta=None, k=None, specular_reflectance=1.0, device="cpu"):
        self._init_fresnel(eta, k, specular_reflectance, device)

    def merge_key(self):
        return (self.use_fresnel,)

    def delta_direction_local(self, wo, s):
        return reflect_local(wo)

    def sample_local(self, wo, u1, u2):
        ok = wo[:, 2] > 0
        w = torch.where(ok[:, None], self.fresnel(wo[:, 2]), 0.0)
        n = wo.shape[0]
        return BSDFSample(reflect_local(wo), w, ok.to(wo.dtype), torch.ones(n, dtype=torch.bool, device=wo.device),
                          torch.ones(n, dtype=wo.dtype, device=wo.device))

    def albedo_local(self, wo):
        return torch.where((wo[:, 2] > 0)[:, None], self.fresnel(wo[:, 2]).detach(), 0.0)

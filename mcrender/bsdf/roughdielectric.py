"""Rough dielectric interface (Mitsuba's `roughdielectric`; Walter et al. 2007): microfacet
reflection and refraction, Beckmann or GGX, both sides of the surface.

With wo the direction to the viewer and η_e the relative IOR of the side wi lies on (η =
int/ext when wo is outside, 1/η inside; 1 for reflection), the generalised half vector
m = ±normalize(wo + η_e wi) (turned to the upper hemisphere) gives

    reflection:    f cos θi = F(wo·m) D(m) G1(wo) G1(wi) / (4 |cos θo|)
    transmission:  f cos θi = (1 - F) D G1(wo) G1(wi) |wo·m| |wi·m| / (|cos θo| (wo·m + η_e wi·m)²)

which already includes the 1/η_e² scaling of radiance crossing the interface (Mitsuba's
radiance mode). Sampling: a microfacet normal for wo (turned up) by visible normals (or
D(m) cos θm), reflection with probability F(wo·m), refraction otherwise; the density is the
normal's times F or 1 - F times the Jacobian, 1 / (4 |wi·m|) or η_e² |wi·m| / (wo·m + η_e wi·m)².
Weights are eval / pdf (re-evaluated, detached pdf), so gradients reach the reflectances.
α (or α_u, α_v: anisotropic along ∂p/∂u, as roughconductor) and the IORs are plain numbers
(not differentiable) here.
"""
from __future__ import annotations

import torch

from ..registry import BSDFS, Param
from ..vecmath import dot
from .albedo_table import lookup, tabulate_albedo
from .base import BSDF, BSDFSample
from .dielectric import ior_value
from .fresnel import fresnel_dielectric
from .microfacet import Microfacet


@BSDFS.register
class RoughDielectric(BSDF):
    """Microfacet glass: rough reflection and refraction."""

    name = "roughdielectric"
    has_delta = False
    parameters = (
        Param("alpha", "float", None, 1e-4, 1.0, doc="roughness (isotropic; 0.1 unless alpha_u/alpha_v)"),
        Param("alpha_u", "float", None, 1e-4, 1.0, doc="anisotropic roughness along ∂p/∂u (with alpha_v)"),
        Param("alpha_v", "float", None, 1e-4, 1.0, doc="anisotropic roughness along ∂p/∂v (with alpha_u)"),
        Param("distribution", "str", "beckmann", choices=("beckmann", "ggx"),
              doc="microfacet distribution (Mitsuba's default: beckmann)"),
        Param("sample_visible", "bool", True, doc="visible-normal sampling (else D(m) cos θm)"),
        Param("int_ior", "ior", "bk7", 1e-6, None, doc="interior IOR (number or name)"),
        Param("ext_ior", "ior", "air", 1e-6, None, doc="exterior IOR (number or name)"),
        Param("specular_reflectance", "rgb", 1.0, 0.0, 1.0, differentiable=True, texture=True),
        Param("specular_transmittance", "rgb", 1.0, 0.0, 1.0, differentiable=True, texture=True),
    )
    examples = ({"alpha": 0.3, "distribution": "ggx", "int_ior": 1.5, "ext_ior": 1.0},
                {"alpha_u": 0.1, "alpha_v": 0.4, "int_ior": 1.33, "ext_ior": 1.0})

    def __init__(self, alpha=None, distribution="beckmann", sample_visible=True, int_ior=1.5046, ext_ior=1.000277,
                 specular_reflectance=1.0, specular_transmittance=1.0, device="cpu", alpha_u=None, alpha_v=None):
        from ..errors import ParameterError
        if (alpha_u is None) != (alpha_v is None):
            raise ParameterError(f"{self.name}: anisotropic roughness needs both alpha_u and alpha_v")
        if alpha_u is not None and alpha is not None:
            raise ParameterError(f"{self.name}: give either alpha or alpha_u and alpha_v, not both")
        self.anisotropic = alpha_u is not None
        self.alpha = (float(alpha_u), float(alpha_v)) if self.anisotropic else float(0.1 if alpha is None else alpha)
        self.mf = Microfacet(distribution, sample_visible, self.name)
        self.int_ior, self.ext_ior = float(ior_value(int_ior)), float(ior_value(ext_ior))
        self.eta = self.int_ior / self.ext_ior
        self._init_params({"specular_reflectance": specular_reflectance,
                           "specular_transmittance": specular_transmittance}, device)
        self._tables = None

    def _a(self, x):
        """α (a tensor), or the pair (α_u, α_v) along the shading frame's tangent and bitangent."""
        if self.anisotropic:
            return tuple(torch.tensor(a, dtype=x.dtype, device=x.device) for a in self.alpha)
        return torch.tensor(self.alpha, dtype=x.dtype, device=x.device)

    # -- the shared geometry of eval and pdf -----------------------------------------------------
    def _half(self, wo, wi):
        """(reflect, η_e, m) for direction pairs: m the generalised half vector, m_z >= 0."""
        reflect = wo[:, 2] * wi[:, 2] > 0
        eta_e = torch.where(reflect, torch.ones_like(wo[:, 2]),
                            torch.where(wo[:, 2] > 0, torch.full_like(wo[:, 2], self.eta),
                                        torch.full_like(wo[:, 2], 1 / self.eta)))
        m = wo + wi * eta_e[:, None]
        m = m / m.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        m = torch.where(m[:, 2:3] < 0, -m, m)
        return reflect, eta_e, m

    def eval_pdf_local(self, wo, wi):
        reflect, eta_e, m = self._half(wo, wi)
        a = self._a(wo)
        cos_o = wo[:, 2]
        om, im = dot(wo, m), dot(wi, m)
        D = self.mf.d(m, a)
        G = self.mf.g1(wo, m, a) * self.mf.g1(wi, m, a)
        F = fresnel_dielectric(om, self.eta)[0]
        denom = om + eta_e * im
        f_r = self.specular_reflectance * (F * D * G / (4 * cos_o.abs().clamp_min(1e-30)))[:, None]
        f_t = self.specular_transmittance * ((1 - F) * D * G * (om * im).abs() /
                                             (cos_o.abs() * denom * denom).clamp_min(1e-30))[:, None]
        # a pair is possible only when both directions lie on m's consistent sides
        ok = (cos_o != 0) & (wi[:, 2] != 0) & (om * cos_o > 0) & (im * wi[:, 2] > 0)
        f = torch.where(ok[:, None], torch.where(reflect[:, None], f_r, f_t), 0.0)
        # density of m for wo turned up, times the lobe choice, times the Jacobian
        s = torch.where(cos_o < 0, -1.0, 1.0)[:, None]
        p_m = self.mf.pdf(wo * s, m, a)
        jac = torch.where(reflect, 1 / (4 * im.abs()).clamp_min(1e-30),
                          eta_e * eta_e * im.abs() / (denom * denom).clamp_min(1e-30))
        Fd = F.detach()
        pdf = torch.where(ok, p_m * torch.where(reflect, Fd, 1 - Fd) * jac, 0.0)
        return f, pdf.detach()

    def eval_local(self, wo, wi):
        return self.eval_pdf_local(wo, wi)[0]

    def pdf_local(self, wo, wi):
        return self.eval_pdf_local(wo, wi)[1]

    def sample_local(self, wo, u1, u2):
        s = torch.where(wo[:, 2:3] < 0, -1.0, 1.0)
        m = self.mf.sample(wo * s, u2, self._a(wo.double())).to(wo.dtype)
        om = dot(wo, m)
        F, cos_t, eta_ti = fresnel_dielectric(om, self.eta)
        refl = u1 < F
        wr = 2 * om[:, None] * m - wo
        wt = (eta_ti * om + cos_t)[:, None] * m - eta_ti[:, None] * wo
        wi = torch.where(refl[:, None], wr, wt)
        wi = wi / wi.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        side_ok = torch.where(refl, wi[:, 2] * wo[:, 2] > 0, wi[:, 2] * wo[:, 2] < 0)
        f, pdf = self.eval_pdf_local(wo, wi)
        valid = side_ok & ~(pdf <= 0) & (wo[:, 2] != 0)  # a NaN pdf gives a NaN weight, which is counted
        weight = torch.where(valid[:, None], f / torch.where(valid, pdf, torch.ones_like(pdf))[:, None], 0.0)
        eta = torch.where(refl, torch.ones_like(om), 1 / eta_ti)
        n = wo.shape[0]
        return BSDFSample(wi.detach(), weight, torch.where(valid, pdf, 0.0),
                          torch.zeros(n, dtype=torch.bool, device=wo.device), eta.detach())

    # -- albedo (both sides) -------------------------------------------------------------------------
    def _prepare_constants(self):
        self.albedo_local(torch.tensor([[0.0, 0.0, 1.0]], device=self.specular_reflectance.device))

    def albedo_local(self, wo):
        if self._tables is None:
            dev = self.specular_reflectance.device
            flip = torch.tensor([1.0, 1.0, -1.0], device=dev)
            out = tabulate_albedo(lambda w, a, b: self.sample_local(w, a, b).weight, device=dev)
            inside = tabulate_albedo(lambda w, a, b: self.sample_local(w * flip, a, b).weight, device=dev)
            self._tables = (out, inside)
        out, inside = (t.to(wo.device) for t in self._tables)
        return torch.where((wo[:, 2] >= 0)[:, None], lookup(out, wo[:, 2]), lookup(inside, -wo[:, 2]))

    @property
    def sampling_iterates(self) -> bool:
        return self.mf.sampling_iterates(self.anisotropic)

    def _invalidate(self):
        self._tables = None

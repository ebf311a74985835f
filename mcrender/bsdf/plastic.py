"""Plastics: a diffuse base under a dielectric coating (Mitsuba's `plastic` and `roughplastic`).

`plastic` (smooth coating): a delta specular reflection F(θo) and a diffuse lobe

    f_d cos θi = ρ' / π · (1/η²) (1 - F(θo)) (1 - F(θi)) cos θi,

ρ' = ρ / (1 - F_dr) (or ρ / (1 - ρ F_dr) with `nonlinear`: the base's own albedo shapes the
inter-reflections under the coating), F_dr = 2 ∫ F_int(μ) μ dμ the coating's diffuse
reflectance seen from inside (η_int/η_ext = η; total internal reflection included).
`roughplastic` (rough coating): a microfacet specular lobe F D G1 G1 / (4 cos θo) and the
same diffuse lobe with 1 - F replaced by the rough coating's transmittance T(μ) and F_dr by its
internal reflectance R_int (tabulated once per roughness and IOR, Mitsuba's model).

Differences from Mitsuba, on purpose: F_dr and R_int are integrals computed by quadrature to
~1e-8 (Mitsuba uses a polynomial fit for F_dr, 0.08% off at η = 1.49, and a 64-point Riemann sum for R_int, about 1%
apart from the integral); T(μ) is computed on a finer grid. Both are front-side only (wrap them in
`twosided`). Lobe choice: specular with probability P_s ∝ (1 - T(θo)) w_s against T(θo)(1 - w_s),
w_s = mean(specular) / (mean(diffuse) + mean(specular)), as Mitsuba.
Gradients: ρ and the specular reflectance are differentiable; α and the IORs are not (the tables
are not differentiated), so they are plain numbers here.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..registry import BSDFS, Param
from ..sampling.warps import sample_cosine_hemisphere
from ..vecmath import dot
from .base import BSDF, BSDFSample, reflect_local
from .dielectric import ior_value
from .fresnel import fresnel_dielectric
from .microfacet import Microfacet

PLASTIC_PARAMS = (
    Param("diffuse_reflectance", "rgb", 0.5, 0.0, 1.0, doc="albedo of the base", differentiable=True,
          texture=True),
    Param("specular_reflectance", "rgb", 1.0, 0.0, 1.0, doc="scale of the coating's reflection", differentiable=True,
          texture=True),
    Param("int_ior", "ior", "polypropylene", 1e-6, None, doc="coating IOR (number or name)"),
    Param("ext_ior", "ior", "air", 1e-6, None, doc="exterior IOR (number or name)"),
    Param("nonlinear", "bool", False, doc="ρ / (1 - ρ F_dr) instead of ρ / (1 - F_dr)"),
)


def _gauss_legendre01(n: int):
    x, w = np.polynomial.legendre.leggauss(n)
    return torch.from_numpy((x + 1) / 2), torch.from_numpy(w / 2)


def diffuse_fresnel_reflectance(eta: float, n: int = 512) -> float:
    """F_dr = 2 ∫₀¹ F(μ) μ dμ for light arriving from inside a dielectric with η = η_int/η_ext,
    by composite Gauss–Legendre on both sides of the critical angle (F jumps to 1 there)."""
    mu_c = math.sqrt(max(0.0, 1 - 1 / (eta * eta))) if eta > 1 else 0.0  # TIR below μ_c
    total = mu_c * mu_c  # F = 1 on [0, μ_c]: 2 ∫ μ dμ
    x, w = _gauss_legendre01(n)
    mu = mu_c + (1 - mu_c) * x
    F, _, _ = fresnel_dielectric(-mu.double(), torch.tensor(eta, dtype=torch.float64))
    return total + float(2 * (F * mu * w).sum() * (1 - mu_c))


class _Plastic(BSDF):
    has_delta = False

    def _init_plastic(self, diffuse_reflectance, specular_reflectance, int_ior, ext_ior, nonlinear, device):
        self.int_ior, self.ext_ior = float(ior_value(int_ior)), float(ior_value(ext_ior))
        self.eta = self.int_ior / self.ext_ior
        self.nonlinear = bool(nonlinear)
        self._init_params({"diffuse_reflectance": diffuse_reflectance,
                           "specular_reflectance": specular_reflectance}, device)

    @property
    def spec_weight(self):
        """mean(specular) / (mean(diffuse) + mean(specular)): () or (N,) for textures."""
        d = self.diffuse_reflectance.detach().mean(-1)
        s = self.specular_reflectance.detach().mean(-1)
        return torch.where(d + s > 0, s / (d + s).clamp_min(1e-30), torch.zeros_like(s))

    def _rho(self, r_int):
        rho = self.diffuse_reflectance
        return rho / (1 - rho * r_int) if self.nonlinear else rho / (1 - r_int)

    def _p_spec(self, t_o):
        """Probability of the specular lobe given the coating's transmittance toward wo."""
        w = self.spec_weight
        ps, pd = (1 - t_o) * w, t_o * (1 - w)
        return ps / (ps + pd).clamp_min(1e-30)

    def _diffuse(self, wo, wi, t_o, t_i, r_int):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        val = self._rho(r_int) * ((t_o * t_i) / (math.pi * self.eta ** 2) * wi[:, 2])[:, None]
        return ok, torch.where(ok[:, None], val, 0.0)


@BSDFS.register
class Plastic(_Plastic):
    """Smooth plastic: Fresnel-weighted delta reflection over a diffuse base."""

    name = "plastic"
    parameters = PLASTIC_PARAMS
    has_delta = True
    examples = ({"diffuse_reflectance": [0.8, 0.3, 0.1], "int_ior": 1.9, "nonlinear": True},)

    def __init__(self, diffuse_reflectance=0.5, specular_reflectance=1.0, int_ior=1.49, ext_ior=1.000277,
                 nonlinear=False, device="cpu"):
        self._init_plastic(diffuse_reflectance, specular_reflectance, int_ior, ext_ior, nonlinear, device)
        self.fdr_int = diffuse_fresnel_reflectance(self.eta)
        self._fdr_ext()  # (a constant of eta: made here, not on a merged copy or inside a trace)

    def merge_key(self):
        return self.int_ior, self.ext_ior, self.nonlinear

    def _F(self, cos):
        return fresnel_dielectric(cos.clamp_min(0), self.eta)[0]

    def eval_local(self, wo, wi):
        return self._diffuse(wo, wi, 1 - self._F(wo[:, 2]), 1 - self._F(wi[:, 2]), self.fdr_int)[1]

    def pdf_local(self, wo, wi):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        p = (1 - self._p_spec(1 - self._F(wo[:, 2]))) * wi[:, 2] / math.pi
        return torch.where(ok, p, 0.0)

    def sample_local(self, wo, u1, u2):
        Fo = self._F(wo[:, 2])
        ps = self._p_spec(1 - Fo).detach()
        spec = u1 < ps
        front = wo[:, 2] > 0
        wi_d = sample_cosine_hemisphere(u2)
        wi = torch.where(spec[:, None], reflect_local(wo), wi_d)
        f = self.eval_local(wo, wi)
        p = self.pdf_local(wo, wi).detach()
        w_d = f / torch.where(p > 0, p, torch.ones_like(p))[:, None]
        w_s = self.specular_reflectance * (Fo / ps.clamp_min(1e-30))[:, None]
        ok = front & torch.where(spec, ps > 0, p > 0)
        weight = torch.where(ok[:, None], torch.where(spec[:, None], w_s, w_d), 0.0)
        pdf = torch.where(ok, torch.where(spec, torch.ones_like(p), p), torch.zeros_like(p))
        one = torch.ones_like(p)
        return BSDFSample(wi, weight, pdf, spec & ok, one)

    def delta_direction_local(self, wo, s):
        return reflect_local(wo)

    def albedo_local(self, wo):
        Fo = self._F(wo[:, 2]).detach()[:, None]
        rho = self._rho(self.fdr_int).detach()
        # ∫ (1 - F(θi)) cos θi dωi / π = 1 - F_dr,ext (F_dr,ext: the coating seen from outside)
        t_avg = 1 - self._fdr_ext()
        d = rho * (1 - Fo) * t_avg / self.eta ** 2
        return torch.where((wo[:, 2] > 0)[:, None], Fo * self.specular_reflectance.detach() + d, 0.0)

    def _fdr_ext(self) -> float:
        if not hasattr(self, "_fdr_ext_v"):
            x, w = _gauss_legendre01(512)
            F = fresnel_dielectric(x.double(), torch.tensor(self.eta, dtype=torch.float64))[0]
            self._fdr_ext_v = float(2 * (F * x * w).sum())
        return self._fdr_ext_v


@BSDFS.register
class RoughPlastic(_Plastic):
    """Rough plastic: microfacet coating (Beckmann or GGX) over a diffuse base."""

    name = "roughplastic"
    parameters = (
        Param("alpha", "float", 0.1, 1e-4, 1.0, doc="roughness of the coating (isotropic)"),
        Param("distribution", "str", "beckmann", choices=("beckmann", "ggx"),
              doc="microfacet distribution (Mitsuba's default: beckmann)"),
        Param("sample_visible", "bool", True, doc="visible-normal sampling (else D(m) cos θm)"),
    ) + PLASTIC_PARAMS
    examples = ({"alpha": 0.3, "diffuse_reflectance": [0.9, 0.5, 0.2], "nonlinear": True},)

    MU = 64  # entries of the transmittance table, μ = k / 63
    # its albedo comes from a table of its own reflectances (a merged copy would carry the first's)
    albedo_merges = False

    def __init__(self, alpha=0.1, diffuse_reflectance=0.5, specular_reflectance=1.0, int_ior=1.49,
                 ext_ior=1.000277, nonlinear=False, distribution="beckmann", sample_visible=True, device="cpu"):
        self.alpha = float(alpha)
        self.mf = Microfacet(distribution, sample_visible, self.name)
        self._init_plastic(diffuse_reflectance, specular_reflectance, int_ior, ext_ior, nonlinear, device)
        self._tables(device)

    @property
    def sampling_iterates(self) -> bool:
        return self.mf.sampling_iterates()

    def merge_key(self):
        # the coating's tables depend on these alone; the reflectances may differ per point
        return self.alpha, self.mf.distribution, self.mf.sample_visible, self.int_ior, self.ext_ior, self.nonlinear

    # -- the coating's tables (Mitsuba's model, by quadrature) ---------------------------------
    def _coating(self, mu, eta, n):
        """For incident cosines mu (M,): E over visible normals m of (G1(refracted) (1 - F),
        F G1(reflected)): transmittance and reflectance of a rough interface of relative IOR η,
        on an n x n Gauss–Legendre grid."""
        x, w = _gauss_legendre01(n)
        u = torch.cartesian_prod(x, x)
        wq = torch.outer(w, w).reshape(-1)
        M, S = mu.shape[0], u.shape[0]
        v = torch.stack([(1 - mu * mu).clamp_min(0).sqrt(), torch.zeros_like(mu), mu], -1).repeat_interleave(S, 0)
        a = torch.tensor(self.alpha, dtype=torch.float64)
        m = self.mf.sample(v, u.repeat(M, 1), a, visible=True).double()
        c = dot(v, m)
        F, cos_t, eta_ti = fresnel_dielectric(c, torch.tensor(eta, dtype=torch.float64))
        wt = -eta_ti[:, None] * v + (eta_ti * c + cos_t)[:, None] * m  # refracted through m (cos_t < 0)
        wt = wt / wt.norm(dim=-1, keepdim=True).clamp_min(1e-300)
        wr = 2 * c[:, None] * m - v
        g_t = torch.where(wt[:, 2] < 0, self.mf.g1(wt, m, a), torch.zeros_like(c))
        g_r = torch.where(wr[:, 2] > 0, self.mf.g1(wr, m, a), torch.zeros_like(c))
        T = ((1 - F) * g_t * wq.repeat(M)).view(M, S).sum(1)
        R = (F * g_r * wq.repeat(M)).view(M, S).sum(1)
        return T, R

    def _tables(self, device):
        mu = torch.linspace(0, 1, self.MU, dtype=torch.float64).clamp_min(1e-6)
        T, _ = self._coating(mu, self.eta, 48)
        self.t_table = T.float().to(device)
        x, w = _gauss_legendre01(48)
        _, R = self._coating(x.clamp_min(1e-6), 1 / self.eta, 96)
        self.r_int = float(2 * (R * x * w).sum())

    def _T(self, cos):
        x = cos.clamp(0, 1) * (self.MU - 1)
        i = x.floor().long().clamp(0, self.MU - 2)
        f = x - i.to(x.dtype)
        t = self.t_table.to(cos.device)
        return t[i] * (1 - f) + t[i + 1] * f

    # -- lobes ---------------------------------------------------------------------------------
    def _spec(self, wo, wi):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        h = wo + wi
        h = h / h.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        a = torch.tensor(self.alpha, dtype=wo.dtype, device=wo.device)
        D = self.mf.d(h, a)
        G = self.mf.g1(wo, h, a) * self.mf.g1(wi, h, a)
        F = fresnel_dielectric(dot(wo, h).clamp_min(0), self.eta)[0]
        val = self.specular_reflectance * (F * D * G / (4 * wo[:, 2].clamp_min(1e-30)))[:, None]
        p = self.mf.pdf(wo, h, a) / (4 * dot(wo, h).clamp_min(1e-30))
        return torch.where(ok[:, None], val, 0.0), torch.where(ok, p, 0.0)

    def eval_pdf_local(self, wo, wi):
        fs, ps_dir = self._spec(wo, wi)
        t_o = self._T(wo[:, 2])
        ok, fd = self._diffuse(wo, wi, t_o, self._T(wi[:, 2]), self.r_int)
        P = self._p_spec(t_o)
        pdf = torch.where(ok, P * ps_dir + (1 - P) * wi[:, 2] / math.pi, 0.0)
        return fs + fd, pdf

    def eval_local(self, wo, wi):
        return self.eval_pdf_local(wo, wi)[0]

    def pdf_local(self, wo, wi):
        return self.eval_pdf_local(wo, wi)[1]

    def sample_local(self, wo, u1, u2):
        from .base import smooth_sample_result
        P = self._p_spec(self._T(wo[:, 2])).detach()
        spec = u1 < P
        up = torch.tensor([0.0, 0.0, 1.0], dtype=wo.dtype, device=wo.device)
        v = torch.where(wo[:, 2:3] > 0, wo, up)
        m = self.mf.sample(v, u2, torch.tensor(self.alpha, dtype=torch.float64)).to(wo.dtype)
        wr = 2 * dot(wo, m, keepdim=True) * m - wo
        wi = torch.where(spec[:, None], wr / wr.norm(dim=-1, keepdim=True).clamp_min(1e-30),
                         sample_cosine_hemisphere(u2))
        return smooth_sample_result(self, wo, wi, (wo[:, 2] > 0) & (wi[:, 2] > 0))

    def albedo_local(self, wo):
        if getattr(self, "_alb", None) is None:
            from .albedo_table import tabulate_albedo
            self._alb = tabulate_albedo(lambda w, a, b: self.sample_local(w, a, b).weight,
                                        device=self.diffuse_reflectance.device)
        from .albedo_table import lookup
        return lookup(self._alb, wo[:, 2])

    def _invalidate(self):
        self._alb = None

    def _prepare_constants(self):
        self.albedo_local(torch.tensor([[0.0, 0.0, 1.0]], device=self.t_table.device))  # the table

    def to(self, device):
        super().to(device)
        self.t_table = self.t_table.to(device)
        return self

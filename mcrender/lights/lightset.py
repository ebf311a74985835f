"""All emitters of a scene behind one sampling interface.

Every emissive triangle, point light and the environment is one *element* of a single discrete
distribution: P(element) = P(emitter) · P(element | emitter), with P(emitter) uniform or
proportional to power, and triangles of one area emitter chosen proportionally to their area.

Area emitters are one-sided (they emit on the side of the geometric normal, like Mitsuba's
`area`). A triangle is sampled either uniformly by area (eq. 5, converted to solid angle with
the Jacobian |x - y|² / cos θy) or uniformly in its solid angle (Arvo 1995); solid-angle
sampling falls back to area sampling for triangles that subtend less than `MIN_SOLID_ANGLE`
(where the spherical formulas lose precision), and `pdf_li` applies the same rule.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional

import torch
from torch import Tensor

from ..errors import ParameterError
from ..geometry.mesh import TriangleSoup
from ..sampling.discrete import DiscreteDistribution
from ..sampling.spherical_triangle import sample_spherical_triangle, solid_angle
from ..sampling.warps import INV_4PI, sample_uniform_sphere, sample_uniform_triangle
from ..types import Interaction

MIN_SOLID_ANGLE = 1e-6
SAMPLING_MODES = ("area", "solid_angle")
SELECTION = ("uniform", "power")
KIND_TRI, KIND_POINT, KIND_ENV = 0, 1, 2


@dataclass
class AreaEmitter:
    shape: int  # shape id in the triangle soup
    radiance: Tensor  # (3,)
    name: str = "area"


@dataclass
class PointLight:
    position: Tensor  # (3,)
    intensity: Tensor  # (3,) radiant intensity [W/sr]
    name: str = "point"


@dataclass
class ConstantEnvironment:
    radiance: Tensor  # (3,)
    name: str = "envmap"


@dataclass(frozen=True)
class LightSample:
    """wi: (N, 3) unit direction to the light; weight: (N, 3) = Le / pdf (0 if invalid);
    pdf: (N,) solid-angle density incl. selection (the selection pmf for delta lights);
    dist: (N,) distance (inf for the environment); is_delta: (N,) bool;
    p, n: (N, 3) light point and its normal (n = 0 for point lights and the environment)."""

    wi: Tensor
    weight: Tensor
    pdf: Tensor
    dist: Tensor
    is_delta: Tensor
    p: Tensor
    n: Tensor


def _check_rgb(x, what):
    t = torch.as_tensor(x, dtype=torch.float32) if not torch.is_tensor(x) else x
    if t.numel() == 1:
        t = t.reshape(1).expand(3).clone()
    if t.shape != (3,) or not bool(torch.isfinite(t.detach()).all()) or bool((t.detach() < 0).any()):
        raise ParameterError(f"{what} must be a finite, non-negative RGB triple, got {t.tolist()}")
    return t


class LightSet:
    def __init__(self, soup: TriangleSoup, area: List[AreaEmitter] = (), points: List[PointLight] = (),
                 env: Optional[ConstantEnvironment] = None, selection: str = "uniform",
                 mode: str = "solid_angle", scene_radius: float = 1.0):
        if selection not in SELECTION:
            raise ParameterError(f"light selection must be one of {SELECTION}, got {selection!r}")
        if mode not in SAMPLING_MODES:
            raise ParameterError(f"light sampling mode must be one of {SAMPLING_MODES}, got {mode!r}")
        self.area, self.points, self.env = list(area), list(points), env
        for e in self.area:
            e.radiance = _check_rgb(e.radiance, f"emitter '{e.name}': radiance")
        for p in self.points:
            p.intensity = _check_rgb(p.intensity, f"point light '{p.name}': intensity")
        if env is not None:
            env.radiance = _check_rgb(env.radiance, f"environment '{env.name}': radiance")
        self.selection, self.mode, self.scene_radius = selection, mode, scene_radius
        self.soup = soup
        self.device = soup.v0.device
        self.rebuild()

    @property
    def empty(self) -> bool:
        return self.n_elements == 0

    @property
    def has_delta(self) -> bool:
        return len(self.points) > 0

    @property
    def has_area(self) -> bool:
        return len(self.area) > 0

    def rebuild(self, soup: Optional[TriangleSoup] = None):
        """Recompute the element tables (call after emitter geometry or radiance changed)."""
        if soup is not None:
            self.soup = soup
        soup, dev = self.soup, self.device
        F = len(soup)
        tri_ids, tri_emitter, weights = [], [], []
        emitter_power = []
        areas = 0.5 * torch.cross(soup.v1 - soup.v0, soup.v2 - soup.v0, dim=-1).norm(dim=-1).detach()
        for k, e in enumerate(self.area):
            ids = (soup.shape_id == e.shape).nonzero()[:, 0]
            a = areas[ids]
            if ids.numel() == 0:
                raise ParameterError(f"emitter '{e.name}' is attached to a shape without triangles")
            tri_ids.append(ids)
            tri_emitter.append(torch.full_like(ids, k))
            total = a.sum()
            weights.append(a / total if total > 0 else torch.full_like(a, 1.0 / a.numel()))
            emitter_power.append(float(total) * math.pi * float(e.radiance.detach().mean()))
        for p in self.points:
            emitter_power.append(4 * math.pi * float(p.intensity.detach().mean()))
        if self.env is not None:
            r = self.scene_radius
            emitter_power.append(math.pi * r * r * 4 * math.pi * float(self.env.radiance.detach().mean()))
        n_emit = len(emitter_power)
        self.n_elements = 0
        self.tri_to_elem = torch.full((F,), -1, dtype=torch.long, device=dev)
        if n_emit == 0:
            return
        pe = torch.tensor(emitter_power, dtype=torch.float64)
        if self.selection == "uniform" or float(pe.sum()) <= 0:
            pe = torch.ones(n_emit, dtype=torch.float64)
        pe = pe / pe.sum()
        self.emitter_pmf = pe
        kinds, elem_pmf, elem_ref = [], [], []
        for k in range(len(self.area)):
            kinds.append(torch.full((tri_ids[k].numel(),), KIND_TRI))
            elem_pmf.append(pe[k] * weights[k].double().cpu())
            elem_ref.append(tri_ids[k].cpu())
        off = len(self.area)
        for j in range(len(self.points)):
            kinds.append(torch.tensor([KIND_POINT]))
            elem_pmf.append(pe[off + j].reshape(1))
            elem_ref.append(torch.tensor([j]))
        if self.env is not None:
            kinds.append(torch.tensor([KIND_ENV]))
            elem_pmf.append(pe[-1].reshape(1))
            elem_ref.append(torch.tensor([0]))
        self.kind = torch.cat(kinds).to(dev)
        self.ref = torch.cat(elem_ref).to(dev)
        pmf = torch.cat(elem_pmf)
        self.dist = DiscreteDistribution(pmf.float().to(dev))
        self.n_elements = pmf.numel()
        if tri_ids:
            all_tris = torch.cat(tri_ids)
            self.tri_to_elem[all_tris] = torch.arange(all_tris.numel(), device=dev)
            self.tri_emitter = torch.full((F,), -1, dtype=torch.long, device=dev)
            self.tri_emitter[all_tris] = torch.cat(tri_emitter)
        self.env_pmf = float(pe[-1]) if self.env is not None else 0.0

    # -- emission ---------------------------------------------------------------------
    def radiance_table(self) -> Tensor:
        return torch.stack([e.radiance for e in self.area]).to(self.device)

    def emitted(self, si: Interaction, wo: Tensor) -> Tensor:
        """Le(si, wo) for surface hits, (N, 3) (0 off emitters and on their back side)."""
        out = wo.new_zeros(wo.shape[0], 3)
        if not self.area or len(si) == 0:
            return out
        prim = si.prim.clamp_min(0)
        em = torch.where(si.valid, self.tri_emitter[prim], torch.full_like(prim, -1))
        front = (si.ng * wo).sum(-1) > 0
        ok = (em >= 0) & front
        L = self.radiance_table()[em.clamp_min(0)]
        return torch.where(ok[:, None], L, out)

    def environment(self, d: Tensor) -> Tensor:
        """Radiance of escaped rays, (N, 3)."""
        if self.env is None:
            return d.new_zeros(d.shape[0], 3)
        return self.env.radiance.to(d.device).expand(d.shape[0], 3)

    # -- sampling -----------------------------------------------------------------------
    def sample_li(self, si: Interaction, u_sel: Tensor, u: Tensor, mode: Optional[str] = None) -> LightSample:
        """Sample a direction towards a light from the points si (detached geometry choices)."""
        mode = mode or self.mode
        n = len(si)
        dev, dt = si.p.device, si.p.dtype
        wi = torch.zeros(n, 3, dtype=dt, device=dev)
        weight = torch.zeros(n, 3, dtype=dt, device=dev)
        pdf = torch.zeros(n, dtype=dt, device=dev)
        dist = torch.zeros(n, dtype=dt, device=dev)
        delta = torch.zeros(n, dtype=torch.bool, device=dev)
        py = torch.zeros(n, 3, dtype=dt, device=dev)
        ny = torch.zeros(n, 3, dtype=dt, device=dev)
        if self.empty or n == 0:
            return LightSample(wi, weight, pdf, dist, delta, py, ny)
        e = self.dist.sample(u_sel)
        pmf = self.dist.pmf(e).to(dt)
        if not self.points and self.env is None:  # only area lights: no per-kind split
            r = self._sample_triangles(si.p, self.ref[e], pmf, u, mode)
            return LightSample(r["wi"], r["weight"], r["pdf"], r["dist"], delta, r["p"], r["n"])
        kind = self.kind[e]
        out = dict(wi=wi, weight=weight, pdf=pdf, dist=dist, delta=delta, p=py, n=ny)

        def put(idx, **vals):
            for k, v in vals.items():
                out[k] = out[k].index_put((idx,), v)

        tri = (kind == KIND_TRI).nonzero()[:, 0]
        if tri.numel():
            put(tri, **self._sample_triangles(si.p[tri], self.ref[e[tri]], pmf[tri], u[tri], mode))
        pts = (kind == KIND_POINT).nonzero()[:, 0]
        if pts.numel():
            put(pts, **self._sample_points(si.p[pts], self.ref[e[pts]], pmf[pts]))
        env = (kind == KIND_ENV).nonzero()[:, 0]
        if env.numel():
            w = sample_uniform_sphere(u[env])
            p_env = pmf[env] * INV_4PI
            put(env, wi=w, weight=self.env.radiance.to(dt) / p_env[:, None], pdf=p_env,
                dist=torch.full_like(p_env, math.inf))
        return LightSample(out["wi"], out["weight"], out["pdf"], out["dist"], out["delta"], out["p"], out["n"])

    def _tri(self, t):
        s = self.soup
        return s.v0[t], s.v1[t], s.v2[t]

    def _sample_triangles(self, x, t, pmf, u, mode):
        v0, v1, v2 = self._tri(t)
        cr = torch.cross(v1 - v0, v2 - v0, dim=-1)
        A = 0.5 * cr.norm(dim=-1)
        ny = cr / (2 * A).clamp_min(1e-30)[:, None]
        radiance = self.radiance_table()[self.tri_emitter[t]]
        use_sa = torch.zeros_like(pmf, dtype=torch.bool)
        if mode == "solid_angle":
            omega = solid_angle(x.detach(), v0.detach(), v1.detach(), v2.detach())
            use_sa = omega > MIN_SOLID_ANGLE
        # area sampling (eq. 5): y uniform on the triangle, differentiable in the vertices
        b = sample_uniform_triangle(u)
        y = (1 - b[:, 0] - b[:, 1])[:, None] * v0 + b[:, 0:1] * v1 + b[:, 1:2] * v2
        if bool(use_sa.any()):
            w_sa, omega_sa = sample_spherical_triangle(x.detach(), v0.detach(), v1.detach(), v2.detach(), u)
            # the point where the sampled direction meets the triangle's plane
            denom = (ny.detach() * w_sa).sum(-1)
            tt = (ny.detach() * (v0.detach() - x.detach())).sum(-1) / torch.where(denom.abs() < 1e-30, torch.full_like(denom, 1e-30), denom)
            y_sa = x.detach() + tt[:, None] * w_sa
            y = torch.where(use_sa[:, None], y_sa, y)
        d = y - x
        dist = d.norm(dim=-1).clamp_min(1e-30)
        wi = d / dist[:, None]
        cos_y = -(ny * wi).sum(-1)
        front = cos_y > 0
        # area-measure pdf converted to solid angle: p_ω = p_A |x - y|² / cos θy
        pdf_area = pmf / A.clamp_min(1e-30) * dist * dist / cos_y.clamp_min(1e-30)
        if bool(use_sa.any()):
            pdf_sa = pmf / omega_sa.clamp_min(1e-30)
            pdf = torch.where(use_sa, pdf_sa, pdf_area)
        else:
            pdf = pdf_area
        ok = front & (A > 0) & torch.isfinite(pdf) & (pdf > 0)
        # Le / p: for area samples p is a Jacobian of the barycentric parametrization, so the
        # geometry (dist², cos θy, A) stays differentiable; solid-angle pdfs are built detached
        weight = torch.where(ok[:, None], radiance / pdf.clamp_min(1e-30)[:, None], 0.0)
        pdf_d = pdf.detach()
        pdf = torch.where(ok, pdf_d, torch.zeros_like(pdf_d))
        # wi is detached for solid-angle samples (built from detached inputs) and a
        # differentiable geometry term for area samples
        return dict(wi=wi, weight=weight, pdf=pdf, dist=dist, p=y, n=ny)

    def _sample_points(self, x, j, pmf):
        pos = torch.stack([p.position for p in self.points]).to(x)[j]
        inten = torch.stack([p.intensity for p in self.points]).to(x)[j]
        d = pos - x
        dist = d.norm(dim=-1).clamp_min(1e-30)
        wi = d / dist[:, None]
        weight = inten / (dist * dist)[:, None] / pmf[:, None]
        return dict(wi=wi, weight=weight, pdf=pmf, dist=dist,
                    delta=torch.ones_like(pmf, dtype=torch.bool), p=pos)

    # -- densities of directions found by other techniques ---------------------------------------
    def pdf_li(self, si, wi: Tensor, hit: Interaction, mode: Optional[str] = None) -> Tensor:
        """Solid-angle density with which sample_li from the points si (an Interaction, or just
        their positions (N, 3)) would produce the rays along wi that found `hit` (invalid
        entries = escaped rays, which may hit the environment). Detached, (N,)."""
        mode = mode or self.mode
        with torch.no_grad():
            n = wi.shape[0]
            out = wi.new_zeros(n)
            if self.empty or n == 0:
                return out
            if self.env is not None:
                out = torch.where(~hit.valid, torch.full_like(out, self.env_pmf * INV_4PI), out)
            if not self.area:
                return out
            prim = hit.prim.clamp_min(0)
            elem = torch.where(hit.valid, self.tri_to_elem[prim], torch.full_like(prim, -1))
            idx = (elem >= 0).nonzero()[:, 0]
            if idx.numel() == 0:
                return out
            t = prim[idx]
            pmf = self.dist.pmf(elem[idx]).to(wi.dtype)
            x = (si if torch.is_tensor(si) else si.p)[idx].detach()
            v0, v1, v2 = (v.detach() for v in self._tri(t))
            cr = torch.cross(v1 - v0, v2 - v0, dim=-1)
            A = 0.5 * cr.norm(dim=-1)
            ny = cr / (2 * A).clamp_min(1e-30)[:, None]
            cos_y = -(ny * wi[idx]).sum(-1)
            d2 = (hit.p[idx].detach() - x).pow(2).sum(-1)
            p = pmf / A.clamp_min(1e-30) * d2 / cos_y.clamp_min(1e-30)
            if mode == "solid_angle":
                omega = solid_angle(x, v0, v1, v2)
                p = torch.where(omega > MIN_SOLID_ANGLE, pmf / omega.clamp_min(1e-30), p)
            p = torch.where((cos_y > 0) & (A > 0), p, torch.zeros_like(p))
            return out.index_put((idx,), p)

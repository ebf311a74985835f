"""Which light: one discrete distribution over every emitter *element* (each emissive triangle,
each point light, the environment), apart from where on the light the sample lands (the
per-kind modules), as pbrt-v4's light samplers keep it.

P(element) = P(emitter) · P(element | emitter), with P(emitter) uniform or proportional to power,
and triangles of one area emitter chosen proportionally to their area.

`sample(u_sel, u)` picks the emitter with u_sel and the triangle inside an area emitter with the
first coordinate of the point sample u, rescaled into [0, 1) for the point (Mitsuba's "sample
reuse"): the 2D point sample then covers the whole emitter, so a stratified or Sobol
pattern stays stratified over it instead of being paired at random with a separate triangle
choice. The rescaled coordinate keeps 24 - log2(1 / P(triangle | emitter)) bits of a float32 u,
so reuse is limited to emitters whose every triangle has P >= 2^-12 (12 bits left, e.g. up to
4096 equal triangles); larger meshes pick the triangle with the rest of u_sel, as before.
"""
from __future__ import annotations

import math
from typing import List, Optional

import torch
from torch import Tensor

from ..errors import ParameterError
from ..geometry.mesh import TriangleSoup
from ..sampling.discrete import DiscreteDistribution, search_right
from .area import AreaEmitter
from .environment import ConstantEnvironment
from .point import PointLight

SELECTION = ("uniform", "power")
KIND_TRI, KIND_POINT, KIND_ENV, KIND_SPHERE = 0, 1, 2, 3


class LightSelector:
    """kind: (E,) element kind; ref: (E,) triangle id / point-light index / 0;
    dist: the element distribution; tri_to_elem, tri_emitter: (F,) per triangle of the soup
    (-1 off emitters); env_pmf: probability of the environment element."""

    def __init__(self, soup: TriangleSoup, area: List[AreaEmitter], points: List[PointLight],
                 env: Optional[ConstantEnvironment], selection: str, scene_radius: float,
                 spheres=None, sphere_emitters=()):
        if selection not in SELECTION:
            raise ParameterError(f"light selection must be one of {SELECTION}, got {selection!r}")
        dev = soup.v0.device
        F = len(soup) + (spheres.n if spheres is not None else 0)  # prims: triangles, then spheres
        self.tri_to_elem = torch.full((F,), -1, dtype=torch.long, device=dev)
        self.tri_emitter = torch.full((F,), -1, dtype=torch.long, device=dev)
        self.n_elements, self.env_pmf = 0, 0.0
        self.emitter_pmf = torch.zeros(0, dtype=torch.float64)  # (emitters,): none yet
        areas = 0.5 * torch.cross(soup.v1 - soup.v0, soup.v2 - soup.v0, dim=-1).norm(dim=-1).detach()
        tri_ids, weights, power = [], [], []
        for e in area:
            ids = (soup.shape_id == e.shape).nonzero()[:, 0]
            if ids.numel() == 0:
                raise ParameterError(f"emitter '{e.id}' is attached to a shape without triangles")
            a = areas[ids]
            total = a.sum()
            tri_ids.append(ids)
            weights.append(a / total if total > 0 else torch.full_like(a, 1.0 / a.numel()))
            power.append(e.power_of(float(total)))
        for k, radiance, _ in sphere_emitters:  # one element per analytic sphere
            power.append(float(spheres.radius[k]) ** 2 * 4 * math.pi * math.pi * float(radiance.detach().mean()))
        power += [p.power_for(scene_radius) for p in points]
        if env is not None:
            power.append(env.power_for(scene_radius))
        if not power:
            return
        pe = torch.tensor(power, dtype=torch.float64)
        if selection == "uniform" or float(pe.sum()) <= 0:
            pe = torch.ones(len(power), dtype=torch.float64)
        pe = pe / pe.sum()
        self.emitter_pmf = pe
        kinds, pmf, ref = [], [], []
        for k, ids in enumerate(tri_ids):
            kinds.append(torch.full((ids.numel(),), KIND_TRI))
            pmf.append(pe[k] * weights[k].double().cpu())
            ref.append(ids.cpu())
        n_sph = len(sphere_emitters)
        for j, (k, _, _) in enumerate(sphere_emitters):
            kinds.append(torch.tensor([KIND_SPHERE]))
            pmf.append(pe[len(area) + j].reshape(1))
            ref.append(torch.tensor([k]))
        for j in range(len(points)):
            kinds.append(torch.tensor([KIND_POINT]))
            pmf.append(pe[len(area) + n_sph + j].reshape(1))
            ref.append(torch.tensor([j]))
        if env is not None:
            kinds.append(torch.tensor([KIND_ENV]))
            pmf.append(pe[-1].reshape(1))
            ref.append(torch.tensor([0]))
            self.env_pmf = float(pe[-1])
        self.kind = torch.cat(kinds).to(dev)
        self.ref = torch.cat(ref).to(dev)
        table = torch.cat(pmf)
        self.dist = DiscreteDistribution(table.float().to(dev))
        self.n_elements = table.numel()
        # emitter level: emitter k owns the elements [start[k], end[k]) of the element table
        sizes = torch.tensor([ids.numel() for ids in tri_ids] + [1] * (len(power) - len(tri_ids)))
        self.end = torch.cumsum(sizes, 0).to(dev)
        self.start = self.end - sizes.to(dev)
        self.emitter_dist = DiscreteDistribution(pe.float().to(dev))
        ecdf = self.emitter_dist.cdf.to(dev)
        self.ecdf_prev = torch.cat([ecdf.new_zeros(1), ecdf[:-1]])
        self.epmf = ecdf - self.ecdf_prev
        cdf = self.dist.cdf.to(dev)
        self.cdf = cdf
        self.cdf_prev = torch.cat([cdf.new_zeros(1), cdf[:-1]])
        # sample reuse where every triangle of the emitter keeps 12 bits of the point coordinate
        min_p = [float(w.min()) for w in weights] + [1.0] * (len(power) - len(tri_ids))
        self.reuse = torch.tensor([m >= 2.0 ** -12 for m in min_p], device=dev)
        n_tri_elems = 0
        if tri_ids:
            all_tris = torch.cat(tri_ids)
            n_tri_elems = all_tris.numel()
            self.tri_to_elem[all_tris] = torch.arange(all_tris.numel(), device=dev)
            self.tri_emitter[all_tris] = torch.cat([torch.full_like(ids, k) for k, ids in enumerate(tri_ids)])
        for j, (k, _, _) in enumerate(sphere_emitters):  # the sphere's prim is F_triangles + k
            self.tri_to_elem[spheres.offset + k] = n_tri_elems + j
            self.tri_emitter[spheres.offset + k] = len(area) + j

    def sample(self, u_sel: Tensor, u: Tensor):
        """(element (N,) int64, point sample (N, 2)): the emitter by u_sel, the element inside it
        by u[:, 0] (rescaled for the point, see the module docstring)."""
        k = self.emitter_dist.sample(u_sel)
        s, e = self.start[k], self.end[k]
        lo, hi = self.cdf_prev[s], self.cdf[e - 1]
        reuse = self.reuse[k]
        # the coordinate that picks the element inside emitter k: u[:, 0], or what is left of u_sel
        rest = (u_sel.detach().to(torch.float64) - self.ecdf_prev[k]) / self.epmf[k].clamp_min(1e-300)
        w = torch.where(reuse, u[:, 0].to(torch.float64), rest.clamp(0, 1))
        v = torch.minimum(lo + w * (hi - lo), torch.nextafter(hi, lo))  # never the end: a 0-width last element
        i = search_right(self.cdf, v)
        i = torch.minimum(torch.maximum(i, s), e - 1)
        width = self.cdf[i] - self.cdf_prev[i]
        x = ((v - self.cdf_prev[i]) / torch.where(width > 0, width, torch.ones_like(width))).clamp(0, 1 - 2 ** -24)
        use = reuse & ((e - s) > 1)  # one-element emitters, and the large meshes, keep u as it is
        u = torch.stack([torch.where(use, x.to(u.dtype), u[:, 0]), u[:, 1]], -1)
        return i, u

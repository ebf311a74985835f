"""Which light: one discrete distribution over every emitter *element* (each emissive triangle,
each point light, the environment), apart from where on the light the sample lands (the
per-kind modules), as pbrt-v4's light samplers keep it.

P(element) = P(emitter) · P(element | emitter), with P(emitter) uniform or proportional to power,
and triangles of one area emitter chosen proportionally to their area.
"""
from __future__ import annotations

from typing import List, Optional

import torch

from ..errors import ParameterError
from ..geometry.mesh import TriangleSoup
from ..sampling.discrete import DiscreteDistribution
from .area import AreaEmitter
from .environment import ConstantEnvironment
from .point import PointLight

SELECTION = ("uniform", "power")
KIND_TRI, KIND_POINT, KIND_ENV = 0, 1, 2


class LightSelector:
    """kind: (E,) element kind; ref: (E,) triangle id / point-light index / 0;
    dist: the element distribution; tri_to_elem, tri_emitter: (F,) per triangle of the soup
    (-1 off emitters); env_pmf: probability of the environment element."""

    def __init__(self, soup: TriangleSoup, area: List[AreaEmitter], points: List[PointLight],
                 env: Optional[ConstantEnvironment], selection: str, scene_radius: float):
        if selection not in SELECTION:
            raise ParameterError(f"light selection must be one of {SELECTION}, got {selection!r}")
        dev = soup.v0.device
        F = len(soup)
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
        for j in range(len(points)):
            kinds.append(torch.tensor([KIND_POINT]))
            pmf.append(pe[len(area) + j].reshape(1))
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
        if tri_ids:
            all_tris = torch.cat(tri_ids)
            self.tri_to_elem[all_tris] = torch.arange(all_tris.numel(), device=dev)
            self.tri_emitter[all_tris] = torch.cat([torch.full_like(ids, k) for k, ids in enumerate(tri_ids)])

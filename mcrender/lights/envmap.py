"""An environment map (Mitsuba's `envmap`): radiance at infinity from an equirectangular image,
importance-sampled.

A direction d (world) is mapped to the emitter's frame by the inverse of `to_world` and then to
image coordinates as in Mitsuba: u = atan2(x, -z) / 2π (mod 1), v = acos(y) / π (y up, row 0
at the zenith). Radiance is the bilinear lookup of the image times `scale`, with Mitsuba's texel
positions: columns centred at (i + 1/2) / W (u wraps), rows at j / (H - 1), the first and last
row at the poles.

Sampling: a piecewise-constant density over the texel cells, uniform in solid angle inside a
cell (uniform in φ and cos θ), so p(ω) = P_cell / Ω_cell. P_cell ∝ Ω_cell times the largest
luminance among the cell's texel and its 8 neighbours: a bilinear lookup anywhere in the cell
mixes only those texels, so the density is positive wherever the radiance is (no energy is
lost to cells that bilinear interpolation lights). `mis_compensation` (Karlík et al. 2019)
subtracts the mean first, P ∝ Ω max(0, Y - mean(Y)) (uniform where that is 0 everywhere): the
density then covers only the bright part, so it is meant for MIS with BSDF sampling — an
estimator that samples lights alone is refused with it (see `check_estimator`).
"""
from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import Tensor

from ..errors import ConfigError, ParameterError
from ..registry import EMITTERS, Param
from ..vecmath import matmul_small
from .base import Emitter

LUM = (0.212671, 0.715160, 0.072169)


@EMITTERS.register
class EnvironmentMap(Emitter):
    """Equirectangular environment map, importance-sampled by luminance × solid angle."""

    name = "envmap"
    is_environment = True
    parameters = (
        Param("filename", "str", None, doc="EXR (linear) or PNG/JPEG (sRGB-decoded), relative to the scene"),
        Param("data", "any", None, doc="(H, W, 3) radiance tensor instead of a file (Python)"),
        Param("scale", "float", 1.0, 0.0, None, doc="radiance scale", differentiable=True),
        Param("to_world", "any", None, doc="4x4 transform (rotation) of the map"),
        Param("mis_compensation", "bool", False, doc="sample max(0, Y - mean Y) (for MIS only)"),
    )

    def __init__(self, filename=None, data=None, scale=1.0, to_world=None, mis_compensation=False,
                 name: str = "environment", base_dir=None):
        self.id = name
        if (filename is None) == (data is None):
            raise ParameterError(f"envmap '{name}': give exactly one of 'filename' and 'data'")
        if data is None:
            from ..io import read_image
            path = Path(filename)
            if base_dir is not None and not path.is_absolute():
                path = Path(base_dir) / path
            data = read_image(path)
        data = torch.as_tensor(data, dtype=torch.float32)
        if data.dim() != 3 or data.shape[2] != 3 or data.shape[0] < 2 or data.shape[1] < 2:
            raise ParameterError(f"envmap '{name}': image must be (H >= 2, W >= 2, 3), got {tuple(data.shape)}")
        if not bool(torch.isfinite(data).all()) or bool((data < 0).any()):
            raise ParameterError(f"envmap '{name}': radiance must be finite and >= 0")
        self.data = data
        self.scale = self.param("scale").tensor(scale, f"envmap '{name}'")
        m = torch.eye(4, dtype=torch.float64) if to_world is None else torch.as_tensor(to_world, dtype=torch.float64)
        if m.shape != (4, 4):
            raise ParameterError(f"envmap '{name}': to_world must be 4x4, got {tuple(m.shape)}")
        R = m[:3, :3]
        if not torch.allclose(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-5):
            raise ParameterError(f"envmap '{name}': to_world must be a rotation (no scale or shear)")
        self.R = R.float()  # local -> world
        self.mis_compensation = bool(mis_compensation)
        self._build()

    @classmethod
    def from_params(cls, p, id: str = "environment", base_dir=None):
        return cls(**p, name=id, base_dir=base_dir)

    def params(self) -> dict:
        return {"scale": self.scale, "data": self.data}

    def set_param(self, key, value):
        if key == "data":
            self.data = value
            self._build()
            return
        super().set_param(key, value)

    # -- tables ----------------------------------------------------------------------------
    def _build(self):
        H, W, _ = self.data.shape
        d = self.data.detach().double()
        Y = d @ torch.tensor(LUM, dtype=torch.float64)
        if self.mis_compensation:
            Y = (Y - Y.mean()).clamp_min(0)
            if float(Y.max()) <= 0:
                Y = torch.ones_like(Y)
        # the largest value among each texel and its neighbours (u wraps, v clamps)
        pad = torch.cat([Y[:1], Y, Y[-1:]], 0)
        pad = torch.cat([pad[:, -1:], pad, pad[:, :1]], 1)
        nb = torch.stack([pad[1 + dy:1 + dy + H, 1 + dx:1 + dx + W] for dy in (-1, 0, 1) for dx in (-1, 0, 1)]).amax(0)
        # cell solid angles: rows between θ_j = π j / H and θ_j+1
        cos_t = torch.cos(torch.arange(H + 1, dtype=torch.float64) * math.pi / H)
        omega = ((cos_t[:-1] - cos_t[1:]) * 2 * math.pi / W)[:, None].expand(H, W)
        w = nb * omega
        if float(w.sum()) <= 0:  # an all-black map: nothing to sample (pdf 0, radiance 0)
            w = omega.clone()
        self.cell_omega = omega.contiguous()
        P = w / w.sum()
        self.P = P
        row = P.sum(1)
        self.row_cdf = torch.cat([row.new_zeros(1), row.cumsum(0)])
        self.row_cdf[-1] = 1.0
        cond = P / row.clamp_min(1e-300)[:, None]
        self.col_cdf = torch.cat([cond.new_zeros(H, 1), cond.cumsum(1)], 1)
        self.col_cdf[:, -1] = 1.0
        self.cos_t = cos_t
        self._power = float((d.mean(-1) * omega).sum())  # ∫ L dω (mean over RGB)

    def power_for(self, scene_radius: float) -> float:
        r = scene_radius
        return math.pi * r * r * self._power * float(self.scale.detach())

    # -- mapping ---------------------------------------------------------------------------
    def _uv(self, d: Tensor):
        loc = matmul_small(d, self.R.to(d.device, d.dtype))  # world -> local: R^T d (rows: d · columns of R)
        u = torch.remainder(torch.atan2(loc[:, 0], -loc[:, 2]) / (2 * math.pi), 1.0)
        v = torch.acos(loc[:, 1].clamp(-1, 1)) / math.pi
        return u, v

    def eval(self, d: Tensor) -> Tensor:
        """Radiance arriving along -d for escaped rays d (N, 3): bilinear, u wrapping."""
        H, W, _ = self.data.shape
        u, v = self._uv(d.detach())
        x, y = u * W - 0.5, v * (H - 1)  # texel centres in u; rows 0 and H-1 at the poles (Mitsuba)
        x0, y0 = torch.floor(x), torch.floor(y)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        x0, y0 = x0.long(), y0.long()
        img = self.data.to(d.device)

        def tex(xi, yi):
            return img[yi.clamp(0, H - 1), torch.remainder(xi, W)]
        L = ((1 - fx) * (1 - fy) * tex(x0, y0) + fx * (1 - fy) * tex(x0 + 1, y0)
             + (1 - fx) * fy * tex(x0, y0 + 1) + fx * fy * tex(x0 + 1, y0 + 1))
        return L.to(d.dtype) * self.scale.to(d.device, d.dtype)

    def _cell(self, d: Tensor):
        H, W, _ = self.data.shape
        u, v = self._uv(d)
        return (v * H).long().clamp(0, H - 1), (u * W).long().clamp(0, W - 1)

    def pdf(self, d: Tensor, pmf) -> Tensor:
        """Solid-angle density of sample() producing d (N, 3), times the selection pmf."""
        j, i = self._cell(d.detach())
        P, om = self.P.to(d.device), self.cell_omega.to(d.device)
        return (P[j, i] / om[j, i]).to(d.dtype) * pmf

    def sample(self, u: Tensor, pmf: Tensor) -> dict:
        H, W, _ = self.data.shape
        dev = u.device
        ud = u.double()
        rc, cc = self.row_cdf.to(dev), self.col_cdf.to(dev)
        j = (torch.searchsorted(rc, ud[:, 1:2].contiguous(), right=True)[:, 0] - 1).clamp(0, H - 1)
        i = (torch.searchsorted(cc[j], ud[:, 0:1].contiguous(), right=True)[:, 0] - 1).clamp(0, W - 1)
        # the remainders of u inside the chosen row and column, uniform in [0, 1)
        tv = ((ud[:, 1] - rc[j]) / (rc[j + 1] - rc[j]).clamp_min(1e-300)).clamp(0, 1)
        tu = ((ud[:, 0] - cc[j, i]) / (cc[j, i + 1] - cc[j, i]).clamp_min(1e-300)).clamp(0, 1)
        ct = self.cos_t.to(dev)
        cos_theta = ct[j] + tv * (ct[j + 1] - ct[j])  # uniform in cos θ within the row
        sin_theta = (1 - cos_theta * cos_theta).clamp_min(0).sqrt()
        # (the azimuth's sine and cosine in u's precision, as the direction it becomes: float64
        # sin and cos are scalar calls per lane in a fused stage's vector code)
        phi = (2 * math.pi * (i.double() + tu) / W).to(u.dtype)
        loc = torch.stack([sin_theta * torch.sin(phi).double(), cos_theta, -sin_theta * torch.cos(phi).double()], -1)
        wi = matmul_small(loc, self.R.double().to(dev).T).to(u.dtype)
        wi = wi / wi.norm(dim=-1, keepdim=True)
        p = (self.P.to(dev)[j, i] / self.cell_omega.to(dev)[j, i]).to(u.dtype) * pmf
        L = self.eval(wi)
        ok = p > 0
        weight = torch.where(ok[:, None], L / torch.where(ok, p, torch.ones_like(p))[:, None], 0.0)
        return dict(wi=wi, weight=weight, pdf=torch.where(ok, p, 0.0), dist=torch.full_like(p, math.inf))

    def check_estimator(self, uses_bsdf_sampling: bool, where=None) -> None:
        """MIS compensation zeroes the density where the map is dim: only an estimator that
        also samples the BSDF (MIS) covers those directions."""
        if self.mis_compensation and not uses_bsdf_sampling:
            raise ConfigError(f"envmap '{self.id}' uses mis_compensation, which samples only the bright part of "
                              "the map: the estimator must combine light and BSDF sampling (MIS); "
                              "switch mis_compensation off for light sampling alone", where)

"""The texture contract and the uv transform shared by every texture."""
from __future__ import annotations

import torch
from torch import Tensor

from ..errors import ParameterError
from ..registry import Plugin
from ..vecmath import matmul_small

# Rec. 709 luminance: a colour texture bound to a scalar parameter gives its luminance (Mitsuba)
LUMINANCE = (0.212671, 0.715160, 0.072169)


def uv_matrix(m) -> Tensor:
    """A 2D affine uv transform as a (2, 3) float64 matrix, from None (identity), a (3, 3)
    or (4, 4) matrix (Mitsuba's to_uv: its x/y rows and translation column), or 6 numbers."""
    if m is None:
        return torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=torch.float64)
    t = torch.as_tensor(m, dtype=torch.float64)
    if t.shape == (4, 4):
        return torch.stack([t[0, [0, 1, 3]], t[1, [0, 1, 3]]])
    if t.shape == (3, 3):
        return t[:2]
    if t.numel() == 6:
        return t.reshape(2, 3)
    raise ParameterError(f"to_uv must be a 3x3 or 4x4 matrix (or 6 numbers), got shape {tuple(t.shape)}")


def value_as_float(v: Tensor) -> Tensor:
    """One value (C,) as a float parameter's: its grey level (C = 1), else its luminance."""
    return v[0] if v.numel() == 1 else (v * torch.tensor(LUMINANCE, dtype=v.dtype, device=v.device)).sum()


class Texture(Plugin):
    """eval(uv (N, 2)) -> (N, C) values, C = `channels`; `mean()` (C,) over [0, 1]²."""

    name = "texture"
    channels = 3

    def _set_transform(self, to_uv):
        self.to_uv = uv_matrix(to_uv)

    def transform(self, uv: Tensor) -> Tensor:
        m = self.to_uv.to(uv.device, uv.dtype)
        return matmul_small(uv, m[:, :2].T) + m[:, 2]

    def eval(self, uv: Tensor) -> Tensor:
        raise NotImplementedError

    def eval_as(self, uv: Tensor, ptype: str) -> Tensor:
        """Values for a parameter of type 'rgb' ((N, 3): grey replicated) or 'float' ((N,):
        luminance of a colour)."""
        v = self.eval(uv)
        if ptype == "float":
            return v[:, 0] if v.shape[1] == 1 else matmul_small(v, torch.tensor(LUMINANCE, dtype=v.dtype, device=v.device))
        return v.expand(-1, 3) if v.shape[1] == 1 else v

    def mean(self) -> Tensor:
        raise NotImplementedError

    def value_range(self) -> tuple:
        """(min, max) over every value the texture can take."""
        raise NotImplementedError

    def mean_as(self, ptype: str) -> Tensor:
        v = self.mean()
        if ptype == "float":
            return value_as_float(v)
        return v.expand(3).clone() if v.numel() == 1 else v

    # parameters (tensors) by name; subclasses list theirs
    def params(self) -> dict:
        return {}

    def set_param(self, key: str, value: Tensor) -> None:
        if key not in self.params():
            raise ParameterError(f"texture '{self.name}' has no parameter {key!r}; it has {sorted(self.params())}")
        setattr(self, key, value)

    def to(self, device):
        for k, v in self.params().items():
            setattr(self, k, v.to(device))
        return self

"""4x4 transforms: translate, scale, rotate (axis-angle, degrees), look-at, matrices."""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..camera import look_at
from ..errors import ParameterError

DT = torch.float64


def translate(v) -> Tensor:
    m = torch.eye(4, dtype=DT)
    m[:3, 3] = torch.as_tensor(v, dtype=DT)
    return m


def scale(v) -> Tensor:
    v = torch.as_tensor(v, dtype=DT)
    if v.numel() == 1:
        v = v.reshape(1).expand(3)
    return torch.diag(torch.cat([v, torch.ones(1, dtype=DT)]))


def rotate(axis, angle_deg: float) -> Tensor:
    a = torch.as_tensor(axis, dtype=DT)
    if a.norm() == 0:
        raise ParameterError("rotate: axis must be non-zero")
    a = a / a.norm()
    t = math.radians(angle_deg)
    c, s = math.cos(t), math.sin(t)
    x, y, z = a.tolist()
    r = torch.tensor([[c + x * x * (1 - c), x * y * (1 - c) - z * s, x * z * (1 - c) + y * s],
                      [y * x * (1 - c) + z * s, c + y * y * (1 - c), y * z * (1 - c) - x * s],
                      [z * x * (1 - c) - y * s, z * y * (1 - c) + x * s, c + z * z * (1 - c)]], dtype=DT)
    m = torch.eye(4, dtype=DT)
    m[:3, :3] = r
    return m


def matrix(values) -> Tensor:
    m = torch.as_tensor(values, dtype=DT)
    if m.numel() == 16:
        m = m.reshape(4, 4)
    elif m.numel() == 9:
        m3 = m.reshape(3, 3)
        m = torch.eye(4, dtype=DT)
        m[:3, :3] = m3
    else:
        raise ParameterError(f"matrix needs 9 or 16 values, got {m.numel()}")
    if not bool(torch.isfinite(m).all()):
        raise ParameterError("matrix contains NaN or Inf")
    return m


__all__ = ["translate", "scale", "rotate", "matrix", "look_at"]

"""Perspective pinhole camera with Mitsuba 3's `perspective` conventions.

Camera space: +z looks forward, +x points left and +y up (Mitsuba's look-at frame is
[left, up, forward]); image x grows to the right and image y downwards. A box pixel filter is a
uniform jitter inside the pixel; other filters (mcrender.filters) splat samples onto the
pixels they cover, or draw the jitter from the filter (filter importance sampling). Rays start at the near clip plane, as in Mitsuba.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .errors import ParameterError
from .filters import FILTER_SAMPLING, make_filter
from .fused import fused
from .types import Rays
from .vecmath import matmul_small

FOV_AXES = ("x", "y", "diagonal", "smaller", "larger")
MAX_SIDE, MAX_PIXELS = 1 << 16, 1 << 28  # a 16K x 16K film holds 12 GiB of float64 sums


def look_at(origin, target, up, dtype=torch.float64) -> Tensor:
    """4x4 camera-to-world matrix (columns: left, up, forward, origin), as Mitsuba's look_at."""
    o, t, u = (torch.as_tensor(x, dtype=dtype) for x in (origin, target, up))
    fwd = t - o
    fwd = fwd / fwd.norm()
    left = torch.linalg.cross(u, fwd)
    if left.norm() < 1e-12:
        raise ParameterError("look_at: 'up' is parallel to the viewing direction")
    left = left / left.norm()
    new_up = torch.linalg.cross(fwd, left)
    m = torch.eye(4, dtype=dtype)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, new_up, fwd, o
    return m


def x_fov(fov: float, fov_axis: str, width: int, height: int) -> float:
    """Horizontal field of view in degrees for Mitsuba's fov/fov_axis pair."""
    if fov_axis not in FOV_AXES:
        raise ParameterError(f"fov_axis must be one of {FOV_AXES}, got {fov_axis!r}")
    if not (0 < fov < 180):
        raise ParameterError(f"fov must be in (0, 180) degrees, got {fov}")
    aspect = width / height
    if fov_axis == "smaller":
        fov_axis = "y" if aspect > 1 else "x"
    elif fov_axis == "larger":
        fov_axis = "x" if aspect > 1 else "y"
    t = math.tan(math.radians(fov) / 2)
    if fov_axis == "x":
        return fov
    if fov_axis == "y":
        return math.degrees(2 * math.atan(t * aspect))
    return math.degrees(2 * math.atan(t * aspect / math.sqrt(1 + aspect * aspect)))


@dataclass
class PerspectiveCamera:
    """to_world: (4, 4) camera-to-world matrix (may require grad: camera pose parameter)."""

    to_world: Tensor
    fov: float = 45.0
    fov_axis: str = "x"
    width: int = 256
    height: int = 256
    near_clip: float = 1e-2
    far_clip: float = 1e4
    rfilter: object = None  # pixel reconstruction filter (mcrender.filters; None: box)
    filter_sampling: str = "splat"  # 'splat' (Mitsuba's hdrfilm) or 'importance' (see filters)

    def __post_init__(self):
        self.rfilter = make_filter(self.rfilter)
        if self.filter_sampling not in FILTER_SAMPLING:
            raise ParameterError(f"filter_sampling must be one of {list(FILTER_SAMPLING)}, got {self.filter_sampling!r}")
        if self.width < 1 or self.height < 1:
            raise ParameterError(f"image size must be positive, got {self.width}x{self.height}")
        if max(self.width, self.height) > MAX_SIDE or self.width * self.height > MAX_PIXELS:
            raise ParameterError(f"image size {self.width}x{self.height} is beyond {MAX_SIDE} pixels a side or "
                                 f"{MAX_PIXELS} pixels in all (the film alone would need "
                                 f"{self.width * self.height * 48 / 2**30:.3g} GiB)")
        self.fov_x = x_fov(self.fov, self.fov_axis, self.width, self.height)

    def set_resolution(self, width: int, height: int) -> None:
        """Change the film size (the field of view keeps its axis, as in Mitsuba)."""
        self.width, self.height = int(width), int(height)
        self.__post_init__()

    def params(self) -> dict:
        """Differentiable parameters: the camera-to-world matrix (pose)."""
        return {"to_world": self.to_world}

    def set_param(self, key: str, value: Tensor) -> None:
        if key != "to_world":
            raise ParameterError(f"camera has no parameter {key!r}; it has ['to_world']")
        if tuple(value.shape) != (4, 4):
            raise ParameterError(f"camera.to_world must be a 4x4 matrix, got shape {tuple(value.shape)}")
        self.to_world = value

    def sample_rays(self, pixel: Tensor, jitter: Tensor, dtype=torch.float32) -> Rays:
        """Rays through pixels.

        pixel: (N,) int64 linear index (row-major, y * width + x); jitter: (N, 2) in [0, 1)²
        (box filter). Returns unit-direction rays in world space starting at the near plane.

        Example:
            >>> cam = PerspectiveCamera(look_at([0, 0, 3], [0, 0, 0], [0, 1, 0]), 40, "x", 8, 8)
            >>> r = cam.sample_rays(torch.arange(64), torch.full((64, 2), 0.5))
        """
        tx = math.tan(math.radians(self.fov_x) / 2)
        pinhole = _Pinhole(self.width, self.height, tx, tx * self.height / self.width, self.near_clip, self.far_clip)
        # (the pose is an argument of the stage, not part of its key: a new pose needs no new package)
        return _pinhole_rays(pinhole, pixel, jitter, self.to_world.to(device=pixel.device, dtype=dtype))


@dataclass(frozen=True)
class _Pinhole:
    """What a perspective camera's rays depend on besides the pose: the film size in pixels,
    tan of the half field of view along x and y, the clip distances."""

    width: int
    height: int
    tx: float
    ty: float
    near: float
    far: float


@fused
def _pinhole_rays(cam: _Pinhole, pixel: Tensor, jitter: Tensor, m: Tensor) -> Rays:
    """Unit-direction world rays (N,) through pixels (N,) at jitters (N, 2), from the near clip
    plane to the far one, for the camera-to-world matrix m (4, 4) (a fused stage)."""
    px = (pixel % cam.width).to(m.dtype) + jitter[:, 0]
    py = torch.div(pixel, cam.width, rounding_mode="floor").to(m.dtype) + jitter[:, 1]
    x = -(2 * px / cam.width - 1) * cam.tx  # image right = camera -x (camera +x is left)
    y = -(2 * py / cam.height - 1) * cam.ty
    d_cam = torch.stack([x, y, torch.ones_like(x)], -1)
    d = matmul_small(d_cam, m[:3, :3].T)
    d = d / d.norm(dim=-1, keepdim=True)
    inv_z = d_cam.norm(dim=-1)  # 1 / cos(angle to the optical axis) (for unit dir)
    # near/far planes are planes of constant camera-z: t = clip / cos
    o = m[:3, 3].expand_as(d)
    tmin = cam.near * inv_z
    return Rays(o + d * tmin[:, None], d, torch.zeros_like(tmin), (cam.far - cam.near) * inv_z)

"""Mitsuba's `bitmap`: an image looked up at uv, bilinear or nearest, with repeat, mirror or
clamp wrapping. 8-bit images (PNG, JPEG) are sRGB-decoded to linear unless `raw`; EXR is
linear as stored. Texel (x, y) is centred at uv = ((x + 1/2) / W, (y + 1/2) / H) with row 0 the
image's first (top) row, as in Mitsuba; decoding is PIL's and OpenEXR's.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ..errors import McRenderError
from ..registry import TEXTURES, Param
from .base import Texture

WRAP = ("repeat", "mirror", "clamp")
FILTER = ("bilinear", "nearest")


def load_bitmap(path: Path, raw: bool) -> Tensor:
    """(H, W, C) float32 linear values, C = 1 (grey) or 3."""
    if not path.is_file():
        raise McRenderError(f"{path}: texture file not found")
    if path.suffix.lower() == ".exr":
        from ..io import read_exr
        return read_exr(path)
    from PIL import Image
    try:
        im = Image.open(path)
        if im.mode.startswith("I;16") or im.mode == "I":  # 16-bit grey: scaled, not clipped to 8 bits
            a = np.asarray(im, dtype=np.float32) / 65535.0
        elif im.mode == "F":
            a = np.asarray(im, dtype=np.float32)
        else:
            grey = im.mode in ("L", "LA", "1")
            a = np.asarray(im.convert("L" if grey else "RGB"), dtype=np.float32) / 255.0
    except Exception as exc:
        raise McRenderError(f"{path}: cannot read image ({exc})") from exc
    t = torch.from_numpy(a)
    if t.dim() == 2:
        t = t[..., None]
    if raw:
        return t
    from ..io.png import srgb_decode
    return srgb_decode(t)


def _wrap(i: Tensor, n: int, mode: str) -> Tensor:
    if mode == "repeat":
        return torch.remainder(i, n)
    if mode == "clamp":
        return i.clamp(0, n - 1)
    p = torch.remainder(i, 2 * n)  # mirror: ... 1 0 | 0 1 ... n-1 | n-1 ...
    return torch.where(p < n, p, 2 * n - 1 - p)


@TEXTURES.register
class BitmapTexture(Texture):
    """An image texture (file or tensor)."""

    name = "bitmap"
    parameters = (
        Param("filename", "str", None, doc="PNG, JPEG or EXR, relative to the scene file"),
        Param("data", "any", None, doc="(H, W, C) tensor instead of a file (Python)"),
        Param("filter_type", "str", "bilinear", choices=FILTER),
        Param("wrap_mode", "str", "repeat", choices=WRAP),
        Param("raw", "bool", False, doc="use 8-bit values as stored (no sRGB decoding)"),
        Param("to_uv", "any", None, doc="affine uv transform (3x3 or 4x4)"),
    )

    def __init__(self, filename=None, data=None, filter_type="bilinear", wrap_mode="repeat", raw=False,
                 to_uv=None, base_dir=None):
        if (filename is None) == (data is None):
            raise McRenderError("bitmap: give exactly one of 'filename' and 'data'")
        if data is None:
            path = Path(filename)
            if base_dir is not None and not path.is_absolute():
                path = Path(base_dir) / path
            data = load_bitmap(path, raw)
            self.filename = str(path)
        else:
            data = torch.as_tensor(data, dtype=torch.float32)
            data = data[..., None] if data.dim() == 2 else data
            self.filename = None
        if data.dim() != 3 or data.shape[2] not in (1, 3) or data.shape[0] < 1 or data.shape[1] < 1:
            raise McRenderError(f"bitmap: data must be (H, W, 1) or (H, W, 3), got {tuple(data.shape)}")
        if not bool(torch.isfinite(data).all()):
            raise McRenderError(f"bitmap {self.filename or ''}: non-finite texel values")
        self.data = data
        self.filter_type, self.wrap_mode = filter_type, wrap_mode
        self._set_transform(to_uv)

    @classmethod
    def from_params(cls, p, base_dir=None):
        return cls(**p, base_dir=base_dir)

    @property
    def channels(self):
        return int(self.data.shape[2])

    def _texel(self, x: Tensor, y: Tensor) -> Tensor:
        H, W, _ = self.data.shape
        x, y = _wrap(x, W, self.wrap_mode), _wrap(y, H, self.wrap_mode)
        return self.data.to(x.device)[y, x]

    def eval(self, uv):
        H, W, _ = self.data.shape
        t = self.transform(uv)
        px, py = t[:, 0] * W, t[:, 1] * H
        if self.filter_type == "nearest":
            return self._texel(torch.floor(px).long(), torch.floor(py).long())
        px, py = px - 0.5, py - 0.5
        x0, y0 = torch.floor(px), torch.floor(py)
        fx, fy = (px - x0)[:, None].to(self.data.dtype), (py - y0)[:, None].to(self.data.dtype)
        x0, y0 = x0.long(), y0.long()
        return ((1 - fx) * (1 - fy) * self._texel(x0, y0) + fx * (1 - fy) * self._texel(x0 + 1, y0)
                + (1 - fx) * fy * self._texel(x0, y0 + 1) + fx * fy * self._texel(x0 + 1, y0 + 1))

    def mean(self):
        return self.data.mean((0, 1))

    def value_range(self):  # bilinear weights are convex: the texels bound every lookup
        return float(self.data.min()), float(self.data.max())

    def params(self):
        return {"data": self.data}

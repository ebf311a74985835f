"""PNG previews (exposure, sRGB transfer, clipping) and reading PNG/EXR references."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from ..errors import McRenderError


def srgb_encode(x: Tensor) -> Tensor:
    """Linear [0, 1] -> sRGB transfer function (IEC 61966-2-1)."""
    x = x.clamp(0, 1)
    return torch.where(x <= 0.0031308, 12.92 * x, 1.055 * x.clamp_min(1e-12) ** (1 / 2.4) - 0.055)


def srgb_decode(x: Tensor) -> Tensor:
    x = x.clamp(0, 1)
    return torch.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def tonemap(image: Tensor, exposure: float = 0.0) -> Tensor:
    """Scale by 2^exposure, clip to [0, 1] and sRGB-encode, (H, W, 3) -> (H, W, 3)."""
    return srgb_encode(torch.nan_to_num(image.detach().float(), nan=0.0) * (2.0 ** exposure))


def write_png(path, image: Tensor, exposure: float = 0.0) -> Path:
    from PIL import Image

    if image.ndim != 3 or image.shape[-1] != 3:
        raise McRenderError(f"PNG output needs an (H, W, 3) image, got shape {tuple(image.shape)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    a = (tonemap(image, exposure).cpu().numpy() * 255 + 0.5).astype(np.uint8)
    Image.fromarray(a).save(path)
    return path


def read_image(path, with_notes: bool = False):
    """Linear RGB (H, W, 3) float32 from an EXR (as stored) or a PNG/JPEG (sRGB-decoded).
    with_notes: also return a list of what was done to the data (for warnings)."""
    path = Path(path)
    notes: list = []
    if path.suffix.lower() == ".exr":
        from .exr import read_exr
        img = read_exr(path, notes=notes)
        return (img, notes) if with_notes else img
    if not path.is_file():
        raise McRenderError(f"{path}: image file not found")
    from PIL import Image
    try:
        a = np.asarray(Image.open(path).convert("RGB"), dtype=np.float32) / 255.0
    except Exception as exc:
        raise McRenderError(f"{path}: cannot read image ({exc})") from exc
    notes.append("an 8-bit image: decoded from sRGB to linear, values clipped to [0, 1] when it was written")
    img = srgb_decode(torch.from_numpy(a))
    return (img, notes) if with_notes else img

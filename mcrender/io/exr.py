"""OpenEXR read/write of float32 RGB images with metadata in the header."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ..errors import McRenderError

META_KEY = "mcrender"  # one JSON string attribute holds the metadata dictionary


def _as_rgb(image) -> np.ndarray:
    a = image.detach().cpu().numpy() if torch.is_tensor(image) else np.asarray(image)
    if a.ndim != 3 or a.shape[-1] != 3:
        raise McRenderError(f"EXR output needs an (H, W, 3) RGB image, got shape {tuple(a.shape)}")
    return np.ascontiguousarray(a, dtype=np.float32)


def write_exr(path, image, metadata: dict | None = None, layers: dict | None = None) -> Path:
    """Write (H, W, 3) linear RGB as float32 EXR (ZIP); metadata is stored as JSON in the header.
    layers: {name: (H, W, 3)} extra RGB layers (channels name.R, name.G, name.B), e.g.
    'variance' and 'relvariance' as pbrt-v4's G-buffer film writes them."""
    import OpenEXR

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    if metadata:
        header[META_KEY] = json.dumps(metadata, default=str)
    channels = {"RGB": _as_rgb(image)}
    for name, layer in (layers or {}).items():
        if layer is not None:
            channels[f"{name}.RGB"] = _as_rgb(layer)
    with OpenEXR.File(header, channels) as f:
        f.write(str(path))
    return path


def read_exr_layers(path) -> dict:
    """{layer name: (H, W, 3) float32 tensor} of an EXR's extra RGB layers ('variance', ...)."""
    import OpenEXR

    out = {}
    with OpenEXR.File(str(path)) as f:
        for name, c in f.channels().items():
            if name.endswith(".RGB"):
                out[name[:-4]] = torch.from_numpy(np.ascontiguousarray(c.pixels, dtype=np.float32))
    return out


def read_exr(path, with_metadata: bool = False, notes: list | None = None):
    """Read an EXR as an (H, W, 3) float32 tensor (RGB, or Y replicated); optional metadata.
    notes: a list that receives what was done to the data (a Y channel replicated, ...)."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise McRenderError(f"{path}: EXR file not found")
    try:
        with OpenEXR.File(str(path)) as f:
            raw_meta = f.header().get(META_KEY)  # read inside the block: the header is a live view
            ch = f.channels()
            if "RGB" in ch:
                a = ch["RGB"].pixels
            elif "RGBA" in ch:
                a = ch["RGBA"].pixels[..., :3]
            elif all(c in ch for c in "RGB"):
                a = np.stack([ch[c].pixels for c in "RGB"], -1)
            elif "Y" in ch:
                a = np.repeat(ch["Y"].pixels[..., None], 3, -1)
                if notes is not None:
                    notes.append("a 1-channel (Y) EXR: its values are replicated to R, G and B (grey)")
            else:
                raise McRenderError(f"{path}: no RGB or Y channels (found {sorted(ch)})")
    except McRenderError:
        raise
    except Exception as exc:
        raise McRenderError(f"{path}: cannot read EXR ({exc})") from exc
    img = torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))
    if not with_metadata:
        return img
    meta = {}
    if raw_meta is not None:
        try:
            meta = json.loads(raw_meta)
        except ValueError:
            meta = {"raw": raw_meta}
    return img, meta

"""Textures: spatially varying parameters looked up at a shading point's uv (Mitsuba's
`bitmap` and `checkerboard`), one registry (`mcrender.registry.TEXTURES`).

A BSDF parameter marked `texture=True` in its table takes a texture wherever it takes a value:
YAML `reflectance: {type: bitmap, filename: wood.png}`, XML `<texture type="bitmap"
name="reflectance">` or `<ref name="reflectance" id="..."/>`. At each vertex the BSDF is bound to
the points (`BSDF.at(sp)`) and its textured parameters become per-point tensors, (N, 3) or (N,).
A bitmap's texels are a scene parameter (`<material>.<param>.data`): renders are differentiable
with respect to them.
"""
from __future__ import annotations

from ..errors import ConfigError
from ..registry import TEXTURES
from .base import Texture
from .bitmap import BitmapTexture
from .checkerboard import CheckerboardTexture

__all__ = ["TEXTURES", "Texture", "BitmapTexture", "CheckerboardTexture", "make_texture", "is_texture_spec"]


def is_texture_spec(v) -> bool:
    return isinstance(v, Texture) or (isinstance(v, dict) and v.get("type") in TEXTURES)


def make_texture(spec, where=None, key=None, base_dir=None) -> Texture:
    """A texture from {type: name, **params} (file names relative to base_dir) or as is."""
    if isinstance(spec, Texture):
        return spec
    if not isinstance(spec, dict) or "type" not in spec:
        raise ConfigError(f"a texture is a mapping with a 'type' ({', '.join(TEXTURES)}), got {spec!r}", where, key)
    ctx = {"base_dir": base_dir} if base_dir is not None else {}
    return TEXTURES.build(spec["type"], {k: v for k, v in spec.items() if k != "type"}, where, key, **ctx)

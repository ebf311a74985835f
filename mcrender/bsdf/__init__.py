"""BSDFs with one interface: eval (f·cos), pdf, eval_pdf, sample (weight f·cos/pdf), albedo.

Every BSDF class is registered in `mcrender.registry.BSDFS` under its Mitsuba name."""
from __future__ import annotations

from .. import textures  # noqa: F401  (registers the built-in textures, which BSDF parameters take)
from ..errors import ConfigError
from ..registry import BSDFS
from .base import BSDF, BSDFSample  # noqa: F401
from .blend import BlendBSDF, MaskBSDF, NullBSDF  # noqa: F401
from .conductor import RoughConductor, SmoothConductor  # noqa: F401
from .dielectric import SmoothDielectric, ThinDielectric, TwoSided  # noqa: F401
from .lambertian import Lambertian  # noqa: F401
from .normalmap import NormalMap  # noqa: F401
from .phong import Phong  # noqa: F401
from .plastic import Plastic, RoughPlastic  # noqa: F401
from .roughdielectric import RoughDielectric  # noqa: F401
from .table import BSDFTable  # noqa: F401


def build_bsdf(spec, where=None, key=None) -> BSDF:
    """A BSDF from a registry mapping {'type': name, **params} (nested bsdfs too), or as is."""
    if isinstance(spec, BSDF):
        return spec
    if not isinstance(spec, dict) or "type" not in spec:
        raise ConfigError(f"a material is a mapping with a 'type' ({', '.join(BSDFS)}), got {spec!r}", where, key)
    params = {k: v for k, v in spec.items() if k != "type"}
    return BSDFS.build(spec["type"], params, where, key)

"""BSDFs with one interface: eval (f·cos), pdf, sample (weight f·cos/pdf), albedo."""
from .base import BSDF, BSDFSample  # noqa: F401
from .conductor import RoughConductor, SmoothConductor  # noqa: F401
from .dielectric import SmoothDielectric, TwoSided  # noqa: F401
from .lambertian import Lambertian  # noqa: F401
from .phong import Phong  # noqa: F401
from .table import BSDFTable  # noqa: F401

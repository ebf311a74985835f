"""Emitters: area lights on triangle meshes, point lights, a constant environment."""
from .lightset import AreaEmitter, ConstantEnvironment, LightSample, LightSet, PointLight  # noqa: F401

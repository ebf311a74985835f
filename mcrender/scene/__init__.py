"""Scenes: shapes, materials, emitters, camera, and the queries integrators need."""
from .mitsuba_xml import load_mitsuba  # noqa: F401
from .scene import Scene, Shape  # noqa: F401
from .yaml_loader import load_scene, load_yaml_scene  # noqa: F401

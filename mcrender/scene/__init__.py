"""Scenes: shapes, materials, emitters, camera, and the queries integrators need."""
from .scene import Scene, Shape  # noqa: F401

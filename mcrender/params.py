"""Differentiable scene parameters by name: "<material>.<param>", "<shape>.vertices",
"<shape>.radiance" (area emitters), "<light>.intensity" / ".position" (point lights),
"environment.radiance", "camera.to_world"."""
from __future__ import annotations

from typing import Dict

import torch
from torch import Tensor


def scene_parameters(scene) -> Dict[str, Tensor]:
    out = {}
    for name, b in scene.bsdfs.items():
        for k, v in b.params().items():
            if torch.is_tensor(v):
                out[f"{name}.{k}"] = v
    for s in scene.shapes:
        out[f"{s.name}.vertices"] = s.mesh.vertices
        if s.emitter is not None:
            out[f"{s.name}.radiance"] = s.emitter
    for p in scene.point_lights:
        out[f"{p.name}.intensity"] = p.intensity
        out[f"{p.name}.position"] = p.position
    if scene.environment is not None:
        out["environment.radiance"] = scene.environment.radiance
    if scene.camera is not None:
        out["camera.to_world"] = scene.camera.to_world
    return out


class SceneParameters:
    """Mapping view: `params[name]` reads, `params[name] = tensor` writes (and rebuilds what
    depends on it). Example: ``p = scene.params; p["red.reflectance"].requires_grad_()``."""

    def __init__(self, scene):
        self.scene = scene

    def keys(self):
        return scene_parameters(self.scene).keys()

    def __iter__(self):
        return iter(self.keys())

    def __contains__(self, k):
        return k in scene_parameters(self.scene)

    def __getitem__(self, k) -> Tensor:
        ps = scene_parameters(self.scene)
        if k not in ps:
            raise KeyError(f"no scene parameter {k!r}; available: {', '.join(sorted(ps))}")
        return ps[k]

    def items(self):
        return scene_parameters(self.scene).items()

    def __setitem__(self, k: str, value: Tensor):
        sc = self.scene
        if k not in self:
            raise KeyError(f"no scene parameter {k!r}; available: {', '.join(sorted(self.keys()))}")
        obj, _, attr = k.rpartition(".")
        value = torch.as_tensor(value, device=sc.device) if not torch.is_tensor(value) else value
        if obj in sc.bsdfs and attr in sc.bsdfs[obj].param_names:
            sc.bsdfs[obj].set_param(attr, value)
            return
        if obj == "camera":
            sc.camera.to_world = value
            return
        if obj == "environment":
            sc.environment.radiance = value
            sc.prepare(force=True)
            return
        for p in sc.point_lights:
            if p.name == obj:
                setattr(p, attr, value)
                sc.prepare(force=True)
                return
        for s in sc.shapes:
            if s.name == obj:
                if attr == "vertices":
                    s.mesh.vertices = value
                    sc.prepare(force=True)
                else:
                    s.emitter = value
                    sc.prepare()
                return

"""Differentiable scene parameters by name, "<object>.<parameter>", gathered from the objects
that own them: "<material>.<param>" (each BSDF's differentiable parameters), "<shape>.vertices"
and "<shape>.radiance" (area emitters), "<light>.intensity" / ".position" (point lights),
"<environment>.radiance", "camera.to_world". Each object exposes `params()` and `set_param`;
this module only names them and rebuilds what depends on a changed value."""
from __future__ import annotations

from typing import Dict, Iterator, Tuple

import torch
from torch import Tensor

from .errors import UnknownParameterError


def _owners(scene) -> Iterator[Tuple[str, object, str]]:
    """(prefix, object, what to rebuild after a change: '', 'lights' or 'geometry')."""
    for name, b in scene.bsdfs.items():
        yield name, b, ""
    for s in scene.shapes:
        yield s.name, s, "shape"
    for p in scene.point_lights:
        yield p.id, p, "lights"
    if scene.environment is not None:
        yield scene.environment.id, scene.environment, "lights"
    if scene.camera is not None:
        yield "camera", scene.camera, ""


def scene_parameters(scene) -> Dict[str, Tensor]:
    return {f"{prefix}.{k}": v for prefix, obj, _ in _owners(scene) for k, v in obj.params().items()
            if torch.is_tensor(v)}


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
            raise UnknownParameterError(f"no scene parameter {k!r}; available: {', '.join(sorted(ps))}")
        return ps[k]

    def items(self):
        return scene_parameters(self.scene).items()

    def __setitem__(self, k: str, value: Tensor):
        sc = self.scene
        if k not in self:
            raise UnknownParameterError(f"no scene parameter {k!r}; available: {', '.join(sorted(self.keys()))}")
        value = torch.as_tensor(value, device=sc.device) if not torch.is_tensor(value) else value
        for name, obj, rebuild in _owners(sc):
            attr = k[len(name) + 1:] if k.startswith(name + ".") else None  # ('m', 'reflectance.data')
            if attr is not None and attr in obj.params():
                obj.set_param(attr, value)
                if rebuild == "lights" or (rebuild == "shape" and attr == "vertices"):
                    sc.prepare(force=True)
                elif rebuild == "shape":
                    sc.prepare()
                return

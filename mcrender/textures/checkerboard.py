"""Mitsuba's `checkerboard`: color0 where the fractional parts of u and v are both above or both
below 1/2, color1 elsewhere; for a float parameter (a mask's opacity, a roughness) the other way
round, as Mitsuba 3 evaluates it (`Checkerboard::eval_1` tests the halves with `!=` where its
colour `eval` tests `==`, src/textures/checkerboard.cpp in 3.9.1): a scene's checkerboard
opacity cuts the same cells out in both renderers (tests/test_mitsuba_parity.py, `mask`)."""
from __future__ import annotations

import torch

from ..registry import TEXTURES, Param
from .base import Texture, value_as_float


@TEXTURES.register
class CheckerboardTexture(Texture):
    """A two-colour checkerboard of 2 x 2 squares per unit of uv."""

    name = "checkerboard"
    parameters = (Param("color0", "rgb", 0.4, doc="first colour"),
                  Param("color1", "rgb", 0.2, doc="second colour"),
                  Param("to_uv", "any", None, doc="affine uv transform (3x3 or 4x4)"))

    def __init__(self, color0=0.4, color1=0.2, to_uv=None):
        self.color0 = Param("color0", "rgb").tensor(color0, self.name)
        self.color1 = Param("color1", "rgb").tensor(color1, self.name)
        self._set_transform(to_uv)

    def _same_halves(self, uv):
        """(N,) bool: the fractional parts of u and v both above or both below 1/2."""
        t = self.transform(uv)
        upper = (t - torch.floor(t)) > 0.5
        return upper[:, 0] == upper[:, 1]

    def eval(self, uv):
        c0, c1 = self.color0.to(uv.device), self.color1.to(uv.device)
        return torch.where(self._same_halves(uv)[:, None], c0, c1)

    def eval_as(self, uv, ptype):
        if ptype != "float":
            return super().eval_as(uv, ptype)
        # (Mitsuba's eval_1: color0 where the halves differ; each colour as one value, as the
        # base class reduces one: its grey value or luminance)
        c0, c1 = value_as_float(self.color0.to(uv.device)), value_as_float(self.color1.to(uv.device))
        return torch.where(self._same_halves(uv), c1, c0)

    def mean(self):
        return (self.color0 + self.color1) / 2

    def value_range(self):
        c = torch.cat([self.color0, self.color1])
        return float(c.min()), float(c.max())

    def params(self):
        return {"color0": self.color0, "color1": self.color1}

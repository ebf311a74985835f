"""The microfacet distribution of a rough BSDF, chosen by name: D, Smith G1, and the sampling of
normals by visible normals (`sample_visible`) or by D(m) cos θm, with the matching density of m.

    >>> mf = Microfacet("beckmann", sample_visible=True)
    >>> m = mf.sample(wo, u2, alpha); p_m = mf.pdf(wo, m, alpha)
"""
from __future__ import annotations

from ..errors import ParameterError
from ..sampling import beckmann as B
from ..sampling import ggx as G

DISTRIBUTIONS = ("beckmann", "ggx")


class Microfacet:
    def __init__(self, distribution: str = "beckmann", sample_visible: bool = True, owner: str = "bsdf"):
        if distribution not in DISTRIBUTIONS:
            raise ParameterError(f"{owner}: distribution must be 'beckmann' or 'ggx', got {distribution!r}")
        self.distribution, self.sample_visible = distribution, bool(sample_visible)
        mod, p = (B, "beckmann") if distribution == "beckmann" else (G, "ggx")
        self.d, self.g1 = getattr(mod, f"{p}_d"), getattr(mod, f"{p}_g1")
        self._visible = getattr(mod, f"{p}_sample_visible"), getattr(mod, f"{p}_pdf_visible")
        self._normal = getattr(mod, f"{p}_sample_normal"), getattr(mod, f"{p}_pdf_normal")

    def sampling_iterates(self, anisotropic: bool = False) -> bool:
        """Whether sample() inverts a CDF by Newton iterations (Beckmann's visible slopes, used for
        visible normals and for anisotropic normals) rather than in closed form."""
        return self.distribution == "beckmann" and (self.sample_visible or anisotropic)

    def sample(self, v, u, alpha, visible=None):
        """A microfacet normal for the direction v (N, 3), v_z > 0; u: (N, 2)."""
        if self.sample_visible if visible is None else visible:
            return self._visible[0](v, u, alpha)
        return self._normal[0](u, alpha)

    def pdf(self, v, m, alpha):
        """Density of sample(): G1(v) D(m) max(0, v·m) / v_z, or D(m) cos θm."""
        if self.sample_visible:
            return self._visible[1](v, m, alpha)
        return self._normal[1](m, alpha)

"""A worked example of research plugins, registered from outside the package.

This file is imported by `plugins: [...]` in a scene or study config, or by `--plugin FILE` on
the command line. Each decorator below makes a name valid everywhere: YAML and Mitsuba XML
materials, estimator configs (`heuristic: sqrt`), presets (`estimator: mis_sqrt`), studies, the
CLI's choices and `mcrender plugins`; the contract tests check any BSDF in the registry.
"""
import torch

from mcrender.bsdf import Lambertian
from mcrender.bsdf.base import BSDFSample
from mcrender.estimators.config import EstimatorConfig, register_preset
from mcrender.estimators.heuristics import finish
from mcrender.registry import BSDFS, HEURISTICS, Param
from mcrender.sampling.warps import INV_2PI, sample_uniform_hemisphere


@BSDFS.register
class UniformDiffuse(Lambertian):
    """Lambertian reflection f = R/π sampled *uniformly* over the hemisphere (pdf 1/2π): the
    same expected image as `diffuse`, with the variance of eq. (2) instead of cosine sampling.
    It inherits eval and albedo (and the `reflectance` parameter) and replaces the sampling."""

    name = "diffuse_uniform"
    parameters = (Param("reflectance", "rgb", 0.5, 0.0, 1.0, doc="albedo R", differentiable=True),)
    examples = ({"reflectance": [0.3, 0.6, 0.9]},)

    def pdf_local(self, wo, wi):
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        return torch.where(ok, torch.full_like(wi[:, 2], INV_2PI), 0.0)

    def sample_local(self, wo, u1, u2):
        wi = sample_uniform_hemisphere(u2)
        ok = (wo[:, 2] > 0) & (wi[:, 2] > 0)
        n = wo.shape[0]
        # f cos / p = 2 R cos θi
        w = torch.where(ok[:, None], 2 * self.reflectance * wi[:, 2:3], 0.0)
        return BSDFSample(wi, w, torch.where(ok, torch.full_like(wi[:, 2], INV_2PI), 0.0),
                          torch.zeros(n, dtype=torch.bool, device=wo.device),
                          torch.ones(n, dtype=wo.dtype, device=wo.device))


@HEURISTICS.register(name="sqrt")
def sqrt_heuristic(q):
    """w_i = √q_i / Σ_k √q_k: the power heuristic with β = 1/2, flatter than balance."""
    qf = torch.where(torch.isinf(q), torch.zeros_like(q), q).sqrt()
    s = qf.sum(-1, keepdim=True)
    return finish(q, qf / torch.where(s > 0, s, torch.ones_like(s)))


register_preset("mis_sqrt", EstimatorConfig("bsdf", "solid_angle", "sqrt"))

"""The rough dielectric tends to the smooth one as α -> 0 (lobe probabilities, Snell's law,
radiance scaling), and its two sides carry the 1/η² and η² scalings of radiance."""
import math

import torch

from mcrender.bsdf import build_bsdf
from mcrender.bsdf.fresnel import fresnel_dielectric


def _wo(deg, n):
    t = math.radians(deg)
    return torch.tensor([[math.sin(t), 0.0, math.cos(t)]]).expand(n, 3)


def test_small_roughness_tends_to_the_smooth_interface():
    n = 200_000
    b = build_bsdf({"type": "roughdielectric", "alpha": 1e-3, "distribution": "ggx", "int_ior": 1.5, "ext_ior": 1.0})
    for deg in (20.0, 60.0, 160.0):  # outside twice, inside once
        wo = _wo(deg, n)
        s = b.sample_local(wo, torch.rand(n), torch.rand(n, 2))
        F = float(fresnel_dielectric(wo[:1, 2], 1.5)[0])
        refl = (s.wi[:, 2] * wo[:, 2]) > 0
        assert abs(float(refl.double().mean()) - F) < 4 * math.sqrt(F * (1 - F) / n) + 2e-3, (deg, F)
        # the refracted directions obey Snell's law: η_o sin θo = η_i sin θi
        eta_o, eta_i = (1.0, 1.5) if wo[0, 2] > 0 else (1.5, 1.0)
        t = s.wi[~refl]
        if t.numel():
            sin_i = (t[:, 0] ** 2 + t[:, 1] ** 2).sqrt().median()
            assert abs(eta_o * math.sin(math.radians(deg)) - eta_i * float(sin_i)) < 5e-3
        # energy: reflection weighs 1, transmission (1/η_e)² (radiance mode)
        want = F + (1 - F) * (eta_o / eta_i) ** 2
        assert abs(float(s.weight[:, 0].double().mean()) - want) < 5e-3, (deg, float(s.weight[:, 0].mean()), want)

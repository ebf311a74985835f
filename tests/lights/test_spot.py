"""The spot light: Mitsuba's falloff (full beam, linear ramp in angle, nothing beyond the
cutoff), its power, and irradiance on a plane (the parity case is in test_mitsuba_parity)."""
import math

import torch

from mcrender.lights import SpotLight


def test_falloff_and_power():
    s = SpotLight(position=[0, 0, 0], direction=[0, 0, -1], intensity=2.0, cutoff_angle=30, beam_width=10)
    ang = torch.tensor([0.0, 9.9, 10.0, 20.0, 29.9, 30.0, 45.0])
    f = s.falloff(torch.cos(torch.deg2rad(ang)))
    assert torch.allclose(f, torch.tensor([1, 1, 1, 0.5, 0.005, 0, 0]), atol=2e-4), f
    assert SpotLight(cutoff_angle=20).beam == 0.75 * math.radians(20)  # Mitsuba's default beam width
    # ∫ I falloff dω by brute force over the sphere
    w = torch.nn.functional.normalize(torch.randn(2_000_000, 3, generator=torch.Generator().manual_seed(1),
                                                  dtype=torch.float64), dim=-1)
    mc = float(s.falloff(-w[:, 2]).mean()) * 4 * math.pi * 2.0
    assert abs(s.power_for(1.0) / mc - 1) < 0.01
    # the light reaching a point below it: I falloff / d² along the axis, nothing outside the cone
    x = torch.tensor([[0.0, 0.0, -2.0], [2.0, 0.0, -2.0]])
    r = s.sample_from(x)
    assert torch.allclose(r["weight"][0], torch.full((3,), 2.0 / 4)) and (r["weight"][1] == 0).all()
    assert torch.allclose(r["wi"][0], torch.tensor([0.0, 0.0, 1.0]))

"""Spherical-triangle sampling in float32 against the textbook formulas in float64, from
triangles filling a hemisphere to ones subtending 1e-7 sr."""
import math

import pytest
import torch

from mcrender.sampling.spherical_triangle import sample_spherical_triangle, solid_angle


def _unit(x):
    return x / x.norm(dim=-1, keepdim=True)


def reference(p, v0, v1, v2, u):
    """Arvo's algorithm as printed (float64 in, float64 out): acos of dots, 1 - q² and 1 - z."""
    A, B, C = (_unit(v - p) for v in (v0, v1, v2))
    n_ab, n_ca = _unit(torch.cross(A, B, dim=-1)), _unit(torch.cross(C, A, dim=-1))
    n_bc = _unit(torch.cross(B, C, dim=-1))
    alpha = torch.acos((-(n_ab * n_ca).sum(-1)).clamp(-1, 1))
    beta = torch.acos((-(n_bc * n_ab).sum(-1)).clamp(-1, 1))
    gamma = torch.acos((-(n_ca * n_bc).sum(-1)).clamp(-1, 1))
    area = alpha + beta + gamma - math.pi
    a_s = u[:, 0] * area
    s, t = torch.sin(a_s - alpha), torch.cos(a_s - alpha)
    uu, vv = t - torch.cos(alpha), s + torch.sin(alpha) * (A * B).sum(-1)
    q = ((vv * t - uu * s) * torch.cos(alpha) - vv) / ((vv * s + uu * t) * torch.sin(alpha))
    C2 = q[:, None] * A + (1 - q * q).clamp_min(0).sqrt()[:, None] * _unit(C - (C * A).sum(-1, keepdim=True) * A)
    z = 1 - u[:, 1] * (1 - (C2 * B).sum(-1))
    w = z[:, None] * B + (1 - z * z).clamp_min(0).sqrt()[:, None] * _unit(C2 - (C2 * B).sum(-1, keepdim=True) * B)
    return _unit(w), area


def triangle_at(dist, n):
    p = torch.tensor([[0.1, 0.05, -dist]]).expand(n, 3)
    v = [torch.tensor([[x, y, 0.0]]).expand(n, 3) for x, y in ((-1, -1), (1, -1), (1, 1))]
    return p, v


@pytest.mark.parametrize("dist", [0.02, 0.5, 30.0, 3000.0])
def test_float32_matches_float64_at_every_size(dist):
    """Directions within 2e-6 rad + 1e-3 of the triangle's angular size, Ω within 1e-5."""
    n = 20000
    g = torch.Generator().manual_seed(1)
    u = torch.rand(n, 2, generator=g)
    p, (v0, v1, v2) = triangle_at(dist, n)
    w_ref, a_ref = reference(p.double(), v0.double(), v1.double(), v2.double(), u.double())
    w, a = sample_spherical_triangle(p, v0, v1, v2, u)
    assert w.dtype == torch.float32 and a.dtype == torch.float32
    ang = 2 * torch.asin(((w.double() - w_ref).norm(dim=-1) / 2).clamp(max=1))
    assert float(ang.max()) < 2e-6 + 1e-3 * math.sqrt(float(a_ref[0])), float(ang.max())
    assert abs(float(a[0]) / float(a_ref[0]) - 1) < 1e-5
    assert abs(float(solid_angle(p, v0, v1, v2)[0]) / float(a_ref[0]) - 1) < 1e-5


def test_the_textbook_formulas_fail_in_float32():
    """Mutation check: Arvo's formulas as printed, in float32, land 1e-4..1e-3 rad off (√u from
    1 - q²): more than a small triangle's own size, which the test above would see."""
    n = 20000
    u = torch.rand(n, 2, generator=torch.Generator().manual_seed(1))
    p, (v0, v1, v2) = triangle_at(30.0, n)
    w_ref, a_ref = reference(p.double(), v0.double(), v1.double(), v2.double(), u.double())
    w32, _ = reference(p, v0, v1, v2, u)
    ang = 2 * torch.asin(((w32.double() - w_ref).norm(dim=-1) / 2).clamp(max=1))
    assert float(ang.max()) > 2e-6 + 1e-3 * math.sqrt(float(a_ref[0]))


@pytest.mark.parametrize("order", [(0, 1, 2), (0, 2, 1)])
def test_huge_triangles_reaching_the_horizon(order):
    """A triangle 2000 wide at height 1 (Ω ≈ 3.2 sr, vertices at the horizon, two sides nearly
    antipodal): the mean cosine of the sampled directions (what irradiance integrates) matches
    the float64 reference to 1e-4 with the same random numbers, in either winding. (1 + cos c
    taken as 2 - |A - B|²/2 instead of |A + B|²/2 made it 3% low.)"""
    n = 100000
    u = torch.rand(n, 2, generator=torch.Generator().manual_seed(3))
    p = torch.tensor([[0.1, 0.05, 0.0]]).expand(n, 3)
    tri = [[-1000.0, -1000.0, 1.0], [1000.0, 1000.0, 1.0], [1000.0, -1000.0, 1.0]]
    v0, v1, v2 = (torch.tensor([tri[i]]).expand(n, 3) for i in order)
    w_ref, a_ref = reference(p.double(), v0.double(), v1.double(), v2.double(), u.double())
    w, a = sample_spherical_triangle(p, v0, v1, v2, u)
    assert abs(float(a[0]) / float(a_ref[0]) - 1) < 1e-4
    assert abs(float(w[:, 2].double().mean() - w_ref[:, 2].mean())) < 1e-4

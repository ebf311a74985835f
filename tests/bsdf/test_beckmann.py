"""The Beckmann distribution: D normalised, Smith's G1 exact (the visible normals integrate to
the projected area), values against scalar formulas; sampling is χ²-tested by the BSDF contract
(roughconductor's Beckmann examples, visible and all normals)."""
import math

import pytest
import torch

from mcrender.sampling.beckmann import (
    INV_SQRT_PI,
    _visible_slopes,
    beckmann_d,
    beckmann_g1,
    beckmann_pdf_visible,
)


def hemisphere_grid(n=600):
    th = (torch.arange(n, dtype=torch.float64) + 0.5) * (math.pi / 2) / n
    ph = (torch.arange(2 * n, dtype=torch.float64) + 0.5) * (2 * math.pi) / (2 * n)
    T, P = torch.meshgrid(th, ph, indexing="ij")
    m = torch.stack([torch.sin(T) * torch.cos(P), torch.sin(T) * torch.sin(P), torch.cos(T)], -1).reshape(-1, 3)
    dw = (torch.sin(T) * (math.pi / 2 / n) * (2 * math.pi / (2 * n))).reshape(-1)
    return m, dw


@pytest.mark.parametrize("alpha", [0.1, 0.3, 0.8])
def test_d_is_normalised_and_visible_normals_integrate_to_one(alpha):
    m, dw = hemisphere_grid()
    assert abs(float((beckmann_d(m, alpha) * m[:, 2] * dw).sum()) - 1) < 2e-3
    for theta in (0.2, 1.0, 1.4):  # ∫ G1(v) max(0, v·m) D(m) dm = cos θv (Smith's normalisation)
        v = torch.tensor([[math.sin(theta), 0.0, math.cos(theta)]], dtype=torch.float64).expand_as(m)
        total = float((beckmann_pdf_visible(v, m, alpha) * dw).sum())
        assert abs(total - 1) < 3e-3, (alpha, theta, total)


def test_values_against_scalar_formulas():
    alpha, tm, tv = 0.25, 0.4, 1.1
    m = torch.tensor([[math.sin(tm), 0.0, math.cos(tm)]], dtype=torch.float64)
    v = torch.tensor([[math.sin(tv) * 0.6, math.sin(tv) * 0.8, math.cos(tv)]], dtype=torch.float64)
    d = math.exp(-math.tan(tm) ** 2 / alpha ** 2) / (math.pi * alpha ** 2 * math.cos(tm) ** 4)
    a = 1 / (alpha * math.tan(tv))
    lam = (math.erf(a) - 1) / 2 + math.exp(-a * a) / (2 * a * math.sqrt(math.pi))
    assert float(beckmann_d(m, alpha)) == pytest.approx(d, rel=1e-12)
    assert float(beckmann_g1(v, m, alpha)) == pytest.approx(1 / (1 + lam), rel=1e-12)


def test_anisotropic_frames_follow_dpdu_only_where_needed():
    """An anisotropic material makes interactions carry ∂p/∂u and the shading frame's x follow
    it (Gram–Schmidt against the normal); a scene of isotropic materials builds no tangents."""
    from mcrender.bsdf import build_bsdf
    from mcrender.camera import PerspectiveCamera, look_at
    from mcrender.sampling.frame import Frame
    from mcrender.scene import Scene, Shape
    from mcrender.scene.shapes import rectangle
    from mcrender.shading import ShadingPoint
    from mcrender.types import Rays
    n = torch.nn.functional.normalize(torch.randn(100, 3, generator=torch.Generator().manual_seed(1)), dim=-1)
    t = torch.randn(100, 3, generator=torch.Generator().manual_seed(2))
    f = Frame.from_normal_tangent(n, t)
    assert torch.allclose((f.s * f.n).sum(-1), torch.zeros(100), atol=1e-6)
    assert torch.allclose(torch.linalg.cross(f.s, f.t, dim=-1), f.n, atol=1e-5)
    assert ((f.s * t).sum(-1) > 0).all()
    cam = PerspectiveCamera(look_at([0, 0, 3], [0, 0, 0], [0, 1, 0]), 30, "x", 4, 4)
    rays = Rays.make(torch.tensor([[0.2, 0.1, 3.0]]), torch.tensor([[0.0, 0.0, -1.0]]))
    for spec, tangents in (({"type": "roughconductor", "alpha_u": 0.1, "alpha_v": 0.3}, True),
                           ({"type": "roughconductor", "alpha": 0.1}, False)):
        sc = Scene([Shape("r", rectangle(), "m")], {"m": build_bsdf(spec)}, cam)
        si = sc.trace(rays)
        assert (si.dpdu is not None) == tangents
        if tangents:  # the rectangle's u runs along +x
            sp = ShadingPoint.make(si, -rays.d, sc.material(si))
            assert torch.allclose(sp.frame.s, torch.tensor([[1.0, 0.0, 0.0]]), atol=1e-6)


def test_visible_slopes_invert_their_cdf_to_float64_precision():
    """The safeguarded Halley inversion of the visible-slope CDF lands on u1 over the whole
    domain, normal incidence (no case of its own), grazing views and the ends of u1 included:
    |CDF(slope) - u1| < 1e-12."""
    u1 = torch.tensor([1e-6, 1e-4, 1e-2, 0.1, 0.3, 0.5, 0.7, 0.9, 0.99, 1 - 1e-4, 1 - 1e-6, 1 - 1e-7], dtype=torch.float64)
    th = torch.cat([torch.tensor([0.0, 1e-8, 5e-5, 2e-4, 1e-3, 0.01]), torch.linspace(0.05, 1.5, 40), torch.tensor([1.56, 1.569, 1.5707])])
    theta = th.double().repeat_interleave(len(u1))
    u = torch.stack([u1.repeat(len(th)), torch.full_like(theta, 0.3)], -1)
    g = torch.Generator().manual_seed(3)  # and random pairs over the whole domain
    theta = torch.cat([theta, torch.rand(1 << 14, generator=g, dtype=torch.float64) * (math.pi / 2)])
    u = torch.cat([u, torch.rand(1 << 14, 2, generator=g, dtype=torch.float64) * (1 - 1e-7 - 1e-6) + 1e-6])
    x = _visible_slopes(theta, u)[0]
    tan_t = torch.tan(theta)
    cot = 1 / tan_t
    cdf = (1 + torch.erf(x) + INV_SQRT_PI * tan_t * torch.exp(-x * x)) / \
        (1 + torch.erf(cot) + INV_SQRT_PI * tan_t * torch.exp(-cot * cot))
    assert float((cdf - u[:, 0]).abs().max()) < 1e-12
    assert math.isfinite(float(x.abs().max()))

"""Light sampling: χ² of sample_li against pdf_li (area and solid-angle, near and far),
point lights, the environment, selection by power, degenerate emitters, gradients."""
import math

import pytest
import torch

from mcrender.errors import ParameterError
from mcrender.geometry.bruteforce import BruteForce
from mcrender.geometry.interaction import surface_interaction
from mcrender.geometry.mesh import Mesh, TriangleSoup
from mcrender.lights import AreaEmitter, ConstantEnvironment, LightSet, PointLight
from mcrender.testing import chi2_sphere_test
from mcrender.types import Interaction, Rays

N_TESTS = 8


def point_interaction(p):
    n = p.shape[0]
    z = torch.zeros(n)
    up = torch.tensor([[0.0, 0.0, 1.0]]).expand(n, 3)
    return Interaction(p=p, ng=up, ns=up, uv=torch.zeros(n, 2), t=z, prim=torch.zeros(n, dtype=torch.long),
                       shape=torch.zeros(n, dtype=torch.long), valid=torch.ones(n, dtype=torch.bool),
                       eps=torch.full((n,), 1e-6))


def light_scene(scale=1.0, height=1.0):
    # a quad (two triangles) facing down at z = height, plus a big floor that is not emissive
    q = torch.tensor([[-1.0, -0.5, 0.0], [1.0, -0.5, 0.0], [1.0, 0.7, 0.0], [-1.0, 0.7, 0.0]]) * scale
    q[:, 2] = height
    quad = Mesh(q, torch.tensor([[0, 2, 1], [0, 3, 2]]))  # normal -z
    # a non-emissive triangle above the light, out of the way of every test ray
    floor = Mesh(torch.tensor([[-9.0, -9, 5], [9, -9, 5], [0, 9, 5]]), torch.tensor([[0, 1, 2]]))
    soup = TriangleSoup.from_meshes([floor, quad])
    return soup


def hit_of(soup, x, w):
    rays = Rays.make(x, w)
    hits = BruteForce(soup.v0, soup.v1, soup.v2).intersect(rays)
    return surface_interaction(soup, rays, hits)


@pytest.mark.parametrize("mode", ["area", "solid_angle"])
@pytest.mark.parametrize("where", ["near", "far", "oblique"])
def test_light_sampling_chi2(mode, where):
    x0 = {"near": [0.2, 0.1, 0.7], "far": [0.0, 0.0, -30.0], "oblique": [3.0, 0.5, 0.8]}[where]
    soup = light_scene()
    ls = LightSet(soup, [AreaEmitter(1, torch.tensor([1.0, 2.0, 3.0]))], mode=mode)
    x0 = torch.tensor([x0])
    axis = (torch.tensor([0.0, 0.1, 1.0]) - x0[0])
    axis = axis / axis.norm()
    spread = {"near": math.pi, "far": 0.08, "oblique": 0.4}[where]

    def sample(n):
        si = point_interaction(x0.expand(n, 3))
        s = ls.sample_li(si, torch.rand(n), torch.rand(n, 2))
        return s.wi.detach(), s.pdf > 0

    def pdf(w):
        x = x0.expand(w.shape[0], 3)
        return ls.pdf_li(point_interaction(x), w, hit_of(soup, x, w))

    r = chi2_sphere_test(sample, pdf, n=1_000_000, axis=axis, theta_max=spread, n_tests=N_TESTS,
                         res_theta=64, res_phi=128, quad=12, refine=80)
    assert r.passed, str(r)
    assert abs(r.integral - 1) < 0.01, str(r)


def test_weight_is_radiance_over_pdf_and_pdf_li_agrees():
    soup = light_scene()
    L = torch.tensor([1.0, 2.0, 3.0])
    for mode in ("area", "solid_angle"):
        ls = LightSet(soup, [AreaEmitter(1, L)], mode=mode)
        n = 5000
        x = torch.tensor([[0.3, 0.2, 0.0]]).expand(n, 3)
        si = point_interaction(x)
        s = ls.sample_li(si, torch.rand(n), torch.rand(n, 2))
        assert (s.pdf > 0).all()
        assert torch.allclose(s.weight, L / s.pdf[:, None], rtol=1e-4)
        p2 = ls.pdf_li(si, s.wi, hit_of(soup, x, s.wi))
        assert torch.allclose(p2, s.pdf, rtol=2e-3)
        # the distance returned is the distance to the sampled point
        assert torch.allclose(s.dist, (s.p - x).norm(dim=-1), rtol=1e-4)


def test_direct_irradiance_estimates_agree():
    """E[Le cos / p] is the same for area and solid-angle sampling (z-test), and the latter has
    lower variance near a large light."""
    soup = light_scene()
    x = torch.tensor([[0.0, 0.1, 0.8]]).expand(200_000, 3)
    si = point_interaction(x)
    est = {}
    for mode in ("area", "solid_angle"):
        ls = LightSet(soup, [AreaEmitter(1, torch.ones(3))], mode=mode)
        s = ls.sample_li(si, torch.rand(200_000), torch.rand(200_000, 2))
        est[mode] = s.weight[:, 0] * s.wi[:, 2].clamp_min(0)
    a, b = est["area"], est["solid_angle"]
    z = (a.mean() - b.mean()) / math.sqrt(a.var() / a.numel() + b.var() / b.numel())
    assert abs(float(z)) < 4
    assert b.var() < a.var()


def test_point_light_and_environment():
    soup = light_scene()
    pl = PointLight(torch.tensor([0.0, 0.0, 2.0]), torch.tensor([4.0, 4.0, 4.0]))
    env = ConstantEnvironment(torch.tensor([0.5, 0.5, 0.5]))
    ls = LightSet(soup, [], [pl], env)
    n = 100_000
    si = point_interaction(torch.zeros(n, 3))
    s = ls.sample_li(si, torch.rand(n), torch.rand(n, 2))
    is_pt = s.is_delta
    assert abs(float(is_pt.double().mean()) - 0.5) < 0.01  # uniform selection of 2 emitters
    assert torch.allclose(s.weight[is_pt], torch.full((int(is_pt.sum()), 3), 4.0 / 4.0 / 0.5))
    assert torch.isinf(s.dist[~is_pt]).all()
    assert torch.allclose(s.pdf[~is_pt], torch.full_like(s.pdf[~is_pt], 0.5 / (4 * math.pi)))
    # environment directions are uniform on the sphere
    r = chi2_sphere_test(lambda m: (ls.sample_li(point_interaction(torch.zeros(m, 3)), torch.rand(m) * 0.999 + 0.5 * 0 + 0.5, torch.rand(m, 2)).wi, None),
                         lambda w: torch.full((w.shape[0],), 1 / (4 * math.pi)), n=200_000, n_tests=N_TESTS)
    assert r.passed, str(r)


def test_selection_by_power():
    soup = light_scene()
    a = AreaEmitter(1, torch.tensor([1.0, 1.0, 1.0]))  # area 2.4 -> power 2.4 π
    p = PointLight(torch.tensor([0.0, 0.0, 2.0]), torch.tensor([0.6, 0.6, 0.6]))  # 2.4 π
    ls = LightSet(soup, [a], [p], selection="power")
    assert torch.allclose(ls.emitter_pmf, torch.tensor([0.5, 0.5], dtype=torch.float64))
    p.intensity = torch.tensor([1.8, 1.8, 1.8])
    ls = LightSet(soup, [a], [p], selection="power")
    assert torch.allclose(ls.emitter_pmf, torch.tensor([0.25, 0.75], dtype=torch.float64))


def test_zero_area_emitter_and_errors():
    degenerate = Mesh(torch.tensor([[0.0, 0, 1], [1, 0, 1], [2, 0, 1]]), torch.tensor([[0, 1, 2]]))
    soup = TriangleSoup.from_meshes([degenerate])
    for mode in ("area", "solid_angle"):
        ls = LightSet(soup, [AreaEmitter(0, torch.ones(3))], mode=mode)
        si = point_interaction(torch.zeros(100, 3))
        s = ls.sample_li(si, torch.rand(100), torch.rand(100, 2))
        for t in (s.wi, s.weight, s.pdf):
            assert torch.isfinite(t).all()
        assert (s.weight == 0).all()
    with pytest.raises(ParameterError, match="radiance"):
        LightSet(soup, [AreaEmitter(0, torch.tensor([-1.0, 0, 0]))])
    with pytest.raises(ParameterError, match="mode"):
        LightSet(soup, [AreaEmitter(0, torch.ones(3))], mode="cone")


def test_emitted_is_one_sided():
    soup = light_scene()
    ls = LightSet(soup, [AreaEmitter(1, torch.tensor([1.0, 2.0, 3.0]))])
    x = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    w = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    hit = hit_of(soup, x, w)
    Le = ls.emitted(hit, -w)
    assert torch.allclose(Le[0], torch.tensor([1.0, 2.0, 3.0])) and (Le[1] == 0).all()


def test_radiance_gradient_and_area_sampling_geometry_gradient():
    soup = light_scene()
    L = torch.tensor([1.0, 2.0, 3.0], requires_grad=True)
    ls = LightSet(soup, [AreaEmitter(1, L)], mode="area")
    n = 1000
    g = torch.Generator().manual_seed(5)
    u1, u2 = torch.rand(n, generator=g), torch.rand(n, 2, generator=g)
    xs = torch.tensor([[0.1, 0.0, 0.0]], requires_grad=True)

    def estimate(x, Lv):
        ls.area[0].radiance = Lv
        s = ls.sample_li(point_interaction(x.expand(n, 3)), u1, u2)
        return (s.weight * s.wi[:, 2:3].clamp_min(0)).mean()

    val = estimate(xs, L)
    gL, gx = torch.autograd.grad(val, (L, xs))
    h = 1e-3
    for i in range(3):
        d = torch.zeros(3)
        d[i] = h
        fd = (estimate(xs.detach(), L.detach() + d) - estimate(xs.detach(), L.detach() - d)) / (2 * h)
        assert torch.allclose(gL[i], fd, rtol=1e-3)
        fdx = (estimate(xs.detach() + d, L.detach()) - estimate(xs.detach() - d, L.detach())) / (2 * h)
        assert torch.allclose(gx[0, i], fdx, rtol=2e-2, atol=1e-3)


def test_sample_reuse_only_where_the_point_keeps_its_bits():
    """Emitters of a few triangles choose the triangle with the point sample's first coordinate
    (rescaled); a mesh of 2^13 triangles (P < 2^-12 each) chooses it with the rest of u_sel and
    leaves the point sample untouched. Both keep the element probabilities."""
    from mcrender.geometry.mesh import TriangleSoup
    from mcrender.lights.selection import LightSelector
    from mcrender.scene.shapes import rectangle
    g = torch.Generator().manual_seed(4)
    k = 64  # 64 x 64 x 2 = 8192 triangles
    xs = torch.linspace(-1, 1, k + 1)
    v, f = [], []
    for i in range(k):
        for j in range(k):
            base = len(v)
            v += [[xs[i], xs[j], 0.0], [xs[i + 1], xs[j], 0.0], [xs[i + 1], xs[j + 1], 0.0], [xs[i], xs[j + 1], 0.0]]
            f += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    from mcrender.geometry.mesh import Mesh
    big = Mesh(torch.tensor(v), torch.tensor(f))
    small = rectangle()
    soup = TriangleSoup.from_meshes([small, big])
    sel = LightSelector(soup, [AreaEmitter(0, torch.ones(3)), AreaEmitter(1, torch.ones(3))], [], None,
                        "uniform", 1.0)
    assert sel.reuse.tolist() == [True, False]
    n = 200000
    u_sel, u = torch.rand(n, generator=g), torch.rand(n, 2, generator=g)
    e, u2 = sel.sample(u_sel, u)
    on_big = e >= 2
    assert torch.equal(u2[on_big], u[on_big]) and not torch.equal(u2[~on_big], u[~on_big])
    counts = torch.bincount(e, minlength=sel.n_elements).double()
    expected = sel.dist.pmf_table.double() * n
    assert abs(float(counts[:2].sum()) / n - 0.5) < 4 * math.sqrt(0.25 / n)
    chi2 = float(((counts[2:] - expected[2:]) ** 2 / expected[2:]).sum())
    assert chi2 < 8192 + 4.5 * math.sqrt(2 * 8192)

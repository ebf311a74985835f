"""Gradients of rendered images: finite differences with the same random numbers where the
sampled directions do not depend on the parameter, paired statistical tests where they do,
no graph without parameters, chunked backward = full-graph backward, gradcheck."""
import math

import pytest
import torch

from mcrender.bsdf import Lambertian, RoughConductor
from mcrender.camera import PerspectiveCamera, look_at
from mcrender.diff import render_grad
from mcrender.geometry.mesh import Mesh
from mcrender.render import render
from mcrender.scene import Scene, Shape
from mcrender.scene.shapes import rectangle
from mcrender.scene.transform import scale, translate
from tests.helpers import cornell


def GGXConductor(*a, **k):  # the GGX rough conductor (the class defaults to Beckmann, as Mitsuba)
    return RoughConductor(*a, distribution="ggx", **k)


def floor_scene(material="diffuse"):
    """One big floor triangle (no edges near the pixels), a back wall, a rectangle light."""
    tri = Mesh(torch.tensor([[-6.0, -4.0, 0.0], [6.0, -4.0, 0.0], [0.0, 6.0, 0.0]]), torch.tensor([[0, 1, 2]]))
    wall = rectangle().transformed((translate([0, 2.0, 1.0]) @ scale([3.0, 1.0, 1.0]) @
                                    torch.tensor([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]],
                                                 dtype=torch.float64)).float())
    light = rectangle().flipped().transformed((translate([0.3, 0.0, 1.5]) @ scale([0.6, 0.4, 1.0])).float())
    mats = {"floor": Lambertian(0.5) if material == "diffuse" else GGXConductor(0.3),
            "wall": Lambertian([0.7, 0.4, 0.2]), "black": Lambertian(0.0)}
    cam = PerspectiveCamera(look_at([0.0, -2.5, 2.0], [0.0, 1.2, 0.4], [0, 0, 1]), 30.0, "x", 6, 6)
    return Scene([Shape("floor", tri, "floor"), Shape("wall", wall, "wall"),
                  Shape("light", light, "black", torch.tensor([4.0, 3.0, 2.0]))], mats, cam)


def mean_image(scene, integ, spp, seed):
    with torch.no_grad():
        return float(render(scene, integ, spp=spp, seed=seed).image.double().mean())


def autograd(scene, name, integ, spp, seed):
    p = scene.params[name]
    p.requires_grad_(True)
    p.grad = None
    r = render_grad(scene, lambda img: img.mean(), integ, spp=spp, seed=seed)
    g = r.grads[name].clone()
    p.requires_grad_(False)
    p.grad = None
    return g


def finite_difference(scene, name, index, h, integ, spp, seed):
    base = scene.params[name].detach().clone()
    vals = []
    for s in (1, -1):
        v = base.clone()
        v.view(-1)[index] += s * h
        scene.params[name] = v
        vals.append(mean_image(scene, integ, spp, seed))
    scene.params[name] = base
    return (vals[0] - vals[1]) / (2 * h)


DIRECT = {"type": "direct"}
PATH = {"type": "path", "max_depth": 3, "rr": "none"}
EXACT_ESTIMATORS = ["uniform", "bsdf", "light", "mis_balance", "mis_power"]


@pytest.mark.parametrize("est", EXACT_ESTIMATORS)
@pytest.mark.parametrize("kind", ["direct", "path"])
def test_reflectance_and_radiance_gradients_match_fd(est, kind):
    """Sampled directions do not depend on reflectance or radiance: the FD with the same random
    numbers is the derivative of the same (smooth) function, up to O(h²) and float32 rounding."""
    scene = floor_scene()
    integ = {**(DIRECT if kind == "direct" else PATH), "estimator": est}
    for name, idx, h in (("wall.reflectance", 0, 1e-2), ("floor.reflectance", 1, 1e-2), ("light.radiance", 2, 1e-1)):
        g = autograd(scene, name, integ, 32, 3).view(-1)[idx].item()
        fd = finite_difference(scene, name, idx, h, integ, 32, 3)
        assert abs(g - fd) <= 2e-3 * abs(fd) + 1e-6, (name, g, fd)
        assert abs(fd) > 1e-5


@pytest.mark.parametrize("est", ["uniform", "light", "light_area"])
def test_roughness_gradient_matches_fd_when_directions_do_not_depend_on_alpha(est):
    scene = floor_scene("ggx")
    integ = {**DIRECT, "estimator": est}
    g = autograd(scene, "floor.alpha", integ, 16, 5).item()
    fd = finite_difference(scene, "floor.alpha", 0, 1e-3, integ, 16, 5)
    assert abs(g - fd) <= 5e-3 * abs(fd) + 1e-5, (g, fd)


def test_vertex_gradient_matches_fd_under_area_light_sampling():
    """Moving a floor vertex moves every shading point and normal (interior geometry terms)."""
    scene = floor_scene()
    integ = {**DIRECT, "estimator": "light_area"}
    for idx in (2, 5, 7):  # z of vertex 0, z of vertex 1, y of vertex 2
        g = autograd(scene, "floor.vertices", integ, 8, 2).view(-1)[idx].item()
        fd = finite_difference(scene, "floor.vertices", idx, 1e-3, integ, 8, 2)
        assert abs(g - fd) <= 2e-2 * abs(fd) + 2e-5, (idx, g, fd)


def _unbiased_z(scene, name, idx, h, est, ref_est, spp, seeds):
    """z-score of (mean autograd gradient under `est`) - (mean FD under `ref_est`).

    The reference is the finite difference of renders whose sampled directions do not depend on
    the parameter (light sampling), so it is smooth and precise; every estimator has the same
    expected image, hence the same true derivative. Independent seeds give both standard errors.
    """
    g = torch.tensor([autograd(scene, name, {**DIRECT, "estimator": est}, spp, s).view(-1)[idx].item()
                      for s in seeds], dtype=torch.float64)
    f = torch.tensor([finite_difference(scene, name, idx, h, {**DIRECT, "estimator": ref_est}, spp, 1000 + s)
                      for s in seeds], dtype=torch.float64)
    se = math.sqrt(g.var() / len(g) + f.var() / len(f))
    return float((g.mean() - f.mean()) / se), g, f


@pytest.mark.parametrize("est", ["bsdf", "mis_power"])
def test_roughness_gradient_unbiased_under_ggx_importance_sampling(est):
    """Under GGX sampling the pdf depends on α: the gradient is unbiased only because the pdf is
    detached. (Differentiating through the pdf too gives ~0 here and fails this test.)"""
    scene = floor_scene("ggx")
    z, g, f = _unbiased_z(scene, "floor.alpha", 0, 2e-3, est, "light_area", 256, range(8))
    assert abs(z) < 4.0, (z, g, f)
    assert abs(float(f.mean())) > 5 * float(f.std()) / math.sqrt(len(f))  # a non-trivial derivative


def test_vertex_gradient_under_direction_sampling_misses_the_emitter_silhouette_term():
    """Documented limitation: with detached world directions, moving the shading point moves the
    light's silhouette in direction space, a boundary term autograd cannot see. Area sampling of
    the light parametrizes that boundary away (test above); direction sampling does not. If this
    test starts failing, silhouette derivatives were added: update the docs."""
    scene = floor_scene()
    z, g, f = _unbiased_z(scene, "floor.vertices", 2, 1e-3, "bsdf", "light_area", 256, range(6))
    assert abs(float(g.mean())) < 0.1 * abs(float(f.mean()))


def test_no_graph_without_parameters_and_chunked_equals_full_backward():
    scene = floor_scene()
    img = render(scene, PATH, spp=4, seed=1).image
    assert not img.requires_grad and img.grad_fn is None
    with pytest.raises(RuntimeError):
        img.mean().backward()
    # full graph over all chunks vs chunk-by-chunk backward: same samples, same gradient
    R = scene.params["wall.reflectance"]
    L = scene.params["light.radiance"]
    R.requires_grad_(True)
    L.requires_grad_(True)
    ref = torch.rand(6, 6, 3)
    loss_fn = lambda im: ((im - ref) ** 2).mean()  # noqa: E731
    full = render(scene, {**PATH, "estimator": "mis"}, spp=4, seed=1, chunk_size=40)
    assert full.image.requires_grad
    gR, gL = torch.autograd.grad(loss_fn(full.image), (R, L))
    res = render_grad(scene, loss_fn, {**PATH, "estimator": "mis"}, spp=4, seed=1, chunk_size=40)
    assert torch.allclose(res.grads["wall.reflectance"], gR, rtol=1e-4, atol=1e-7)
    assert torch.allclose(res.grads["light.radiance"], gL, rtol=1e-4, atol=1e-7)
    assert abs(res.loss - float(loss_fn(full.image.detach()))) < 1e-6


def test_parameters_by_name():
    scene = cornell(4)
    p = scene.params
    for k in ("red.reflectance", "light.radiance", "large-box.vertices", "camera.to_world"):
        assert k in p
    with pytest.raises(KeyError, match="available"):
        p["nothing.here"]
    p["red.reflectance"] = torch.tensor([0.1, 0.2, 0.3])
    assert torch.equal(scene.bsdfs["red"].reflectance, torch.tensor([0.1, 0.2, 0.3]))


def test_gradcheck_bsdf_evals_and_warp_pdfs():
    from mcrender.bsdf import Phong
    from mcrender.sampling import warps as W
    from mcrender.sampling.ggx import ggx_pdf_visible
    torch.manual_seed(0)
    w = torch.randn(16, 3, dtype=torch.float64)
    w = w / w.norm(dim=-1, keepdim=True)
    w[:, 2] = w[:, 2].abs() + 0.05
    w = w / w.norm(dim=-1, keepdim=True)
    wo = torch.roll(w, 1, 0)
    a = torch.tensor(0.4, dtype=torch.float64, requires_grad=True)
    n = torch.tensor(8.0, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: Phong(0.2, 0.5, x).eval_local(wo, w), (n,))
    assert torch.autograd.gradcheck(lambda x: GGXConductor(x).eval_local(wo, w), (a,))  # pdf_local detaches α by design
    assert torch.autograd.gradcheck(lambda x: ggx_pdf_visible(wo, w, x), (a,))
    assert torch.autograd.gradcheck(lambda x: W.pdf_power_cosine(w, x), (n,))
    wq = w.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(W.pdf_cosine_hemisphere, (wq,))
    assert torch.autograd.gradcheck(lambda v: W.pdf_uniform_cone(v, 0.2), (wq,))


def test_camera_pose_gradient_matches_fd():
    """Translating the camera moves every primary hit point along the floor (no edges in view)."""
    scene = floor_scene()
    scene.camera.to_world = scene.camera.to_world.clone()
    integ = {**DIRECT, "estimator": "light_area"}
    for idx in (3, 7):  # x and y translation
        g = autograd(scene, "camera.to_world", integ, 8, 4).view(-1)[idx].item()
        fd = finite_difference(scene, "camera.to_world", idx, 1e-3, integ, 8, 4)
        assert abs(g - fd) <= 2e-2 * abs(fd) + 2e-5, (idx, g, fd)
        assert abs(fd) > 1e-3


def test_receiver_gradient_under_solid_angle_light_sampling_is_unbiased():
    """A solid-angle light sample is re-expressed as a point on the triangle at fixed
    barycentrics, so moving the receiver carries dΩ/dx (with detached directions it did not)."""
    scene = floor_scene()
    for idx in (2, 5):  # z of vertex 0, z of vertex 1 (tilting the floor)
        z, g, f = _unbiased_z(scene, "floor.vertices", idx, 1e-3, "light_solid_angle", "light_area", 64, range(6))
        assert abs(z) < 4.0, (idx, z, g, f)
        assert abs(float(f.mean())) > 5 * float(f.std()) / math.sqrt(len(f))


def _point_lit_floor(extra_shapes, mats, cam):
    """A big diffuse floor (z = 0) lit by a point light, plus `extra_shapes`."""
    from mcrender.lights import PointLight
    floor = Mesh(torch.tensor([[-30.0, -30.0, 0.0], [30.0, -30.0, 0.0], [0.0, 30.0, 0.0]]), torch.tensor([[0, 1, 2]]))
    return Scene([Shape("floor", floor, "floor")] + extra_shapes, {"floor": Lambertian(0.6), **mats}, cam,
                 point_lights=[PointLight(torch.tensor([0.4, 1.5, 0.6]), torch.full((3,), 2.0), "lamp")])


def mirror_scene():
    """The camera sees only a big mirror triangle tilted 45° that reflects the point-lit floor."""
    from mcrender.bsdf import SmoothConductor
    # the plane y + z = 5, normal towards the camera: rays along +y reflect straight down
    mirror = Mesh(torch.tensor([[-20.0, 21.0, -16.0], [0.0, -17.0, 22.0], [20.0, 21.0, -16.0]]), torch.tensor([[0, 2, 1]]))
    cam = PerspectiveCamera(look_at([0.0, -2.0, 2.0], [0.0, 1.0, 2.0], [0, 0, 1]), 20.0, "x", 6, 6)
    return _point_lit_floor([Shape("mirror", mirror, "mirror")], {"mirror": SmoothConductor()}, cam)


def test_tilted_mirror_gradient_matches_fd():
    """The mirror direction is re-derived from the attached normal: autograd = FD (same samples;
    camera → mirror → floor → point light is a smooth, deterministic function of the tilt)."""
    scene = mirror_scene()
    integ = {"type": "path", "max_depth": 3, "rr": "none", "estimator": "light"}
    for idx in (2, 8):  # z of vertex 0, z of vertex 2
        g = autograd(scene, "mirror.vertices", integ, 4, 3).view(-1)[idx].item()
        fd = finite_difference(scene, "mirror.vertices", idx, 1e-3, integ, 4, 3)
        assert abs(fd) > 1e-4 and abs(g - fd) <= 2e-2 * abs(fd), (idx, g, fd)


def test_refracted_and_reflected_directions_carry_their_derivatives():
    """BSDF.sample re-derives delta directions with autograd: d wi / dη of the refracted ray and
    d wi / d n of the mirror ray equal central differences of the sampled directions."""
    from mcrender.bsdf import SmoothDielectric
    from mcrender.shading import ShadingPoint
    from tests.helpers import points_on_plane
    wo = torch.tensor([[0.5, -0.2, 0.84]])
    wo = wo / wo.norm()

    def wi_of(eta, n, u1):
        si = points_on_plane([0.0, 0.0, 0.0], n.reshape(1, 3), 1)
        sp = ShadingPoint.make(si, wo, torch.zeros(1, dtype=torch.long))
        return SmoothDielectric(eta, 1.0).sample(sp, u1, torch.full((1, 2), 0.5)).wi[0], sp

    for u1, what in ((torch.tensor([0.999]), "refraction"), (torch.tensor([0.0]), "reflection")):
        eta = torch.tensor(1.5, requires_grad=True)
        n = torch.tensor([0.1, 0.05, 1.0])
        n = (n / n.norm()).requires_grad_(True)
        with torch.enable_grad():
            wi, _ = wi_of(eta, n, u1)
            J_eta = torch.stack([torch.autograd.grad(wi[i], eta, retain_graph=True)[0] for i in range(3)])
            J_n = torch.stack([torch.autograd.grad(wi[i], n, retain_graph=True)[0] for i in range(3)])
        h = 1e-3
        with torch.no_grad():
            fd_eta = (wi_of(torch.tensor(1.5 + h), n, u1)[0] - wi_of(torch.tensor(1.5 - h), n, u1)[0]) / (2 * h)
            e = torch.tensor([0.0, 0.0, h])
            fd_n = (wi_of(eta, n + e, u1)[0] - wi_of(eta, n - e, u1)[0]) / (2 * h)
        assert torch.allclose(J_eta, fd_eta, atol=2e-3), (what, J_eta, fd_eta)
        assert torch.allclose(J_n[:, 2], fd_n, atol=2e-3), (what, J_n[:, 2], fd_n)
        if what == "refraction":
            assert J_eta.abs().max() > 0.05


def test_glass_slab_ior_gradient_is_unbiased():
    """Seen through a glass slab, the floor shifts with the IOR: the refracted direction carries
    that derivative (the lobe choice stays a detached decision, its probability's derivative is in
    the F / stopgrad(F) weights). Autograd and FD agree over seeds."""
    from mcrender.bsdf import SmoothDielectric
    from mcrender.scene.shapes import cube
    slab = cube().transformed((translate([0.0, 1.0, 1.2]) @ scale([3.0, 3.0, 0.3])).float())
    cam = PerspectiveCamera(look_at([0.0, -1.5, 3.5], [0.0, 1.2, 0.0], [0, 0, 1]), 18.0, "x", 4, 4)
    scene = _point_lit_floor([Shape("slab", slab, "glass")], {"glass": SmoothDielectric(1.5, 1.0)}, cam)
    integ = {"type": "path", "max_depth": 5, "rr": "none", "estimator": "light"}
    seeds = range(8)
    # h = 0.05: the FD's noise comes from lobe choices that flip between η ± h (∝ 1 / √(N h))
    g = torch.tensor([autograd(scene, "glass.int_ior", integ, 4096, s).item() for s in seeds], dtype=torch.float64)
    f = torch.tensor([finite_difference(scene, "glass.int_ior", 0, 5e-2, integ, 4096, s) for s in seeds],
                     dtype=torch.float64)
    d = g - f  # paired: same samples
    z = float(d.mean() / (d.std() / math.sqrt(len(d))).clamp_min(1e-12))
    assert abs(z) < 4.0, (z, g, f)
    # with the refracted direction detached, g would be ~25% smaller: that is > 8 standard errors
    assert float(d.std()) / math.sqrt(len(d)) < 0.03 * abs(float(f.mean())), (g, f)

"""Textures: bitmap lookups against hand-computed texels (bilinear, nearest, wrap modes, uv
transforms, sRGB), the checkerboard, range checks, loading from YAML and XML, per-point BSDF
parameters, and gradients with respect to texels."""
import numpy as np
import pytest
import torch
from PIL import Image

from mcrender.bsdf import build_bsdf
from mcrender.errors import ConfigError, McRenderError
from mcrender.textures import make_texture

TEX = torch.tensor([[[0.0], [1.0], [2.0]],
                    [[3.0], [4.0], [5.0]]])  # H = 2 rows, W = 3 columns; row 0 is the top


def _bm(**kw):
    return make_texture({"type": "bitmap", "data": TEX, **kw})


def test_bilinear_and_nearest_lookups_against_texels():
    uv = torch.tensor([[0.5 / 3, 0.25],   # the centre of texel (x=0, y=0)
                       [1.5 / 3, 0.75],   # the centre of texel (1, 1)
                       [1.0 / 3, 0.5],    # the corner shared by texels 0, 1, 3, 4
                       [0.9 / 3, 0.25]])  # 0.4 of the way from texel 0 to texel 1
    bl = _bm().eval(uv)[:, 0]
    assert torch.allclose(bl, torch.tensor([0.0, 4.0, 2.0, 0.4]), atol=1e-6), bl
    nn = _bm(filter_type="nearest").eval(uv)[:, 0]
    assert torch.allclose(nn, torch.tensor([0.0, 4.0, 4.0, 0.0])), nn


@pytest.mark.parametrize("mode,expected", [("repeat", [2.0, 0.0, 3.0]), ("clamp", [0.0, 2.0, 0.0]),
                                           ("mirror", [0.0, 2.0, 0.0])])
def test_wrap_modes(mode, expected):
    # texel centres one texel outside [0, 1]: x = -1 (left of column 0), x = 3, y = -1 at column 0
    uv = torch.tensor([[-0.5 / 3, 0.25], [3.5 / 3, 0.25], [0.5 / 3, -0.25]])
    got = _bm(wrap_mode=mode, filter_type="nearest").eval(uv)[:, 0]
    assert torch.allclose(got, torch.tensor(expected)), (mode, got)


def test_uv_transform_and_checkerboard():
    # scale u by 2: u = 0.25 lands on column 1.5 -> texel 1 with nearest
    t = _bm(filter_type="nearest", to_uv=[[2, 0, 0], [0, 1, 0], [0, 0, 1]])
    assert float(t.eval(torch.tensor([[0.26, 0.25]]))[0, 0]) == 1.0
    c = make_texture({"type": "checkerboard", "color0": [1, 0, 0], "color1": [0, 0, 1]})
    uv = torch.tensor([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75], [1.25, 0.25]])
    got = c.eval(uv)
    assert got[:, 0].tolist() == [1, 0, 0, 1, 1] and got[:, 2].tolist() == [0, 1, 1, 0, 0]
    assert torch.allclose(c.mean(), torch.tensor([0.5, 0.0, 0.5]))
    # a float parameter (a mask's opacity) takes the other colour of each cell, as Mitsuba 3's
    # Checkerboard::eval_1 does; colours reduce to their luminance
    o = make_texture({"type": "checkerboard", "color0": 1.0, "color1": 0.0})
    assert o.eval_as(uv, "float").tolist() == [0, 1, 1, 0, 0]
    assert o.eval_as(uv, "rgb")[:, 1].tolist() == [1, 0, 0, 1, 1]
    lum = c.eval_as(uv, "float")
    assert torch.allclose(lum, torch.tensor([0.072169, 0.212671, 0.212671, 0.072169, 0.072169]))


def test_png_is_srgb_decoded_unless_raw(tmp_path):
    a = np.array([[[0, 128, 255]]], dtype=np.uint8)
    Image.fromarray(a).save(tmp_path / "t.png")
    lin = make_texture({"type": "bitmap", "filename": "t.png"}, base_dir=tmp_path).data[0, 0]
    raw = make_texture({"type": "bitmap", "filename": "t.png", "raw": True}, base_dir=tmp_path).data[0, 0]
    c = 128 / 255
    assert abs(float(lin[1]) - ((c + 0.055) / 1.055) ** 2.4) < 1e-6 and float(lin[2]) == 1.0
    assert abs(float(raw[1]) - c) < 1e-7
    Image.fromarray(np.array([[40, 200]], dtype=np.uint8), mode="L").save(tmp_path / "g.png")
    g = make_texture({"type": "bitmap", "filename": "g.png", "raw": True}, base_dir=tmp_path)
    assert g.channels == 1 and torch.allclose(g.data[0, :, 0], torch.tensor([40 / 255, 200 / 255]))
    with pytest.raises(McRenderError, match="texture file not found"):
        make_texture({"type": "bitmap", "filename": "nope.png"}, base_dir=tmp_path)


def test_textured_parameters_are_per_point_and_range_checked():
    from mcrender.shading import ShadingPoint
    from mcrender.types import Interaction
    b = build_bsdf({"type": "roughconductor", "distribution": "ggx",
                    "alpha": {"type": "checkerboard", "color0": 0.05, "color1": 0.6}})
    n = 4
    uv = torch.tensor([[0.25, 0.25], [0.75, 0.25], [0.25, 0.25], [0.75, 0.25]])
    z = torch.zeros(n, 3)
    nrm = torch.tensor([[0.0, 0.0, 1.0]]).expand(n, 3)
    si = Interaction(p=z, ng=nrm, ns=nrm, uv=uv, t=torch.ones(n), prim=torch.zeros(n, dtype=torch.long),
                     shape=torch.zeros(n, dtype=torch.long), valid=torch.ones(n, dtype=torch.bool), eps=torch.zeros(n))
    wo = torch.nn.functional.normalize(torch.tensor([[0.3, 0.0, 1.0]]).expand(n, 3), dim=-1)
    sp = ShadingPoint.make(si, wo, torch.zeros(n, dtype=torch.long))
    # (a float parameter: color0 where u's and v's halves differ, as Mitsuba's eval_1)
    assert torch.allclose(b.at(sp).alpha, torch.tensor([0.6, 0.05, 0.6, 0.05]))
    f = b.eval(sp, torch.nn.functional.normalize(torch.tensor([[-0.3, 0.0, 1.0]]).expand(n, 3), dim=-1))
    g = build_bsdf({"type": "roughconductor", "distribution": "ggx", "alpha": 0.05}).eval(sp, sp.frame.to_world(
        torch.nn.functional.normalize(torch.tensor([[-0.3, 0.0, 1.0]]).expand(n, 3), dim=-1)))
    assert torch.allclose(f[1], g[1]) and not torch.allclose(f[0], g[0])
    assert set(b.params()) >= {"alpha.color0", "alpha.color1"}
    with pytest.raises(ConfigError, match="outside the parameter's range"):
        build_bsdf({"type": "diffuse", "reflectance": {"type": "bitmap", "data": torch.full((2, 2, 3), 1.5)}})
    with pytest.raises(ConfigError, match="cannot be a texture"):
        build_bsdf({"type": "roughplastic", "alpha": {"type": "checkerboard"}})


def _plane_scene(tmp_path, fmt):
    Image.fromarray(np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], dtype=np.uint8)).save(
        tmp_path / "tex.png")
    if fmt == "yaml":
        p = tmp_path / "s.yaml"
        p.write_text("""camera: {fov: 40, width: 8, height: 8, to_world: {look_at: {origin: [0, 0, 3], target: [0, 0, 0], up: [0, 1, 0]}}}
materials: {m: {type: diffuse, reflectance: {type: bitmap, filename: tex.png, filter_type: nearest}}}
shapes: [{type: rectangle, material: m}]
lights: [{type: constant, radiance: 1.0}]
integrator: {type: direct, estimator: bsdf}
""")
    else:
        p = tmp_path / "s.xml"
        p.write_text("""<scene version="3.0.0"><integrator type="direct"/>
<sensor type="perspective"><float name="fov" value="40"/>
<transform name="to_world"><lookat origin="0, 0, 3" target="0, 0, 0" up="0, 1, 0"/></transform>
<film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/><rfilter type="box"/></film></sensor>
<emitter type="constant"><rgb name="radiance" value="1"/></emitter>
<texture type="bitmap" id="t"><string name="filename" value="tex.png"/><string name="filter_type" value="nearest"/></texture>
<shape type="rectangle"><bsdf type="diffuse"><ref name="reflectance" id="t"/></bsdf></shape></scene>""")
    return p


@pytest.mark.parametrize("fmt", ["yaml", "xml"])
def test_textured_plane_renders_its_texels(tmp_path, fmt):
    """A diffuse rectangle under a uniform environment of radiance 1 reflects L = ρ(uv): the
    image shows the 2 x 2 texture (red, green / blue, white), the image's top row at v = 1."""
    from mcrender.render import render
    from mcrender.scene import load_scene
    sc = load_scene(_plane_scene(tmp_path, fmt))
    img = render(sc, spp=256, seed=1).image
    # pixels (2, 2) and (5, 5) are well inside the quadrants: v = 1 (top of the image) is texel row 1
    assert torch.allclose(img[2, 2], torch.tensor([0.0, 0.0, 1.0]), atol=0.08), img[2, 2]
    assert torch.allclose(img[2, 5], torch.tensor([1.0, 1.0, 1.0]), atol=0.08), img[2, 5]
    assert torch.allclose(img[5, 2], torch.tensor([1.0, 0.0, 0.0]), atol=0.08), img[5, 2]
    assert torch.allclose(img[5, 5], torch.tensor([0.0, 1.0, 0.0]), atol=0.08), img[5, 5]


def test_gradients_with_respect_to_texels(tmp_path):
    """render_grad of the image's mean against central differences of the texels, with common
    random numbers (the sampling does not depend on ρ, so the difference is exact)."""
    from mcrender.diff import render_grad
    from mcrender.render import render
    from mcrender.scene import load_scene
    sc = load_scene(_plane_scene(tmp_path, "yaml"))
    key = "m.reflectance.data"
    data = 0.3 + 0.4 * sc.params[key].detach().clone()  # texels inside (0, 1): central differences
    sc.params[key] = data.clone().requires_grad_(True)
    r = render_grad(sc, lambda im: im.mean(), spp=8, seed=3)
    g = r.grads[key]
    h = 1e-2
    with torch.no_grad():
        for (y, x, c) in [(0, 0, 0), (1, 1, 2), (0, 1, 1)]:
            d = torch.zeros_like(data)
            d[y, x, c] = h
            sc.params[key] = data + d
            up = float(render(sc, spp=8, seed=3).image.mean())
            sc.params[key] = data - d
            dn = float(render(sc, spp=8, seed=3).image.mean())
            fd = (up - dn) / (2 * h)
            assert abs(fd) > 0.01 and abs(float(g[y, x, c]) - fd) < 1e-4 + 1e-3 * abs(fd), ((y, x, c), float(g[y, x, c]), fd)


def test_textured_area_light_agrees_between_techniques(tmp_path):
    """A checkerboard-textured rectangle light over a diffuse floor: light sampling (the texture
    looked up at the sampled point's uv) and BSDF sampling (looked up at the hit) agree."""

    from mcrender.render import render
    from mcrender.scene import load_scene
    p = tmp_path / "tl.yaml"
    p.write_text("""camera: {fov: 50, width: 8, height: 8, to_world: {look_at: {origin: [0, 2, 2], target: [0, 0, 0], up: [0, 1, 0]}}}
materials: {m: {type: diffuse, reflectance: 0.8}}
shapes:
  - {type: rectangle, material: m, transform: {rotate: {axis: [1, 0, 0], angle: -90}}}
  - {type: rectangle, material: m, transform: [{scale: 0.5}, {rotate: {axis: [1, 0, 0], angle: 90}}, {translate: [0, 1, 0]}],
     emitter: {radiance: {type: checkerboard, color0: [8, 4, 2], color1: 0.0, to_uv: [[1, 0, 0], [0, 0.25, 0], [0, 0, 1]]}}}
integrator: {type: direct}
""")
    sc = load_scene(p)
    assert "light.radiance.color0" in sc.params or any(k.endswith("radiance.color0") for k in sc.params)
    est = lambda **kw: {"type": "direct", "estimator": kw}  # noqa: E731
    a = render(sc, est(direction=None, light="area", heuristic=None), spp=512, seed=1)
    b = render(sc, est(direction="bsdf", light=None, heuristic=None), spp=2048, seed=2)
    # the light's left half is bright, its right half black (u > 1/2): compare 2 x 2 blocks
    blk = lambda t: t.double().reshape(4, 2, 4, 2, 3).mean((1, 3))  # noqa: E731
    z = (blk(a.image) - blk(b.image)) / ((blk(a.variance_of_mean()) + blk(b.variance_of_mean())) / 4).sqrt().clamp_min(1e-9)
    assert float(a.image.mean()) > 0.05 and z.abs().max() < 4.5, z.abs().max()
    assert blk(a.image)[:, :2].mean() > 1.5 * blk(a.image)[:, 2:].mean() or \
        blk(a.image)[:, 2:].mean() > 1.5 * blk(a.image)[:, :2].mean()  # the floor sees the bright half
    p.write_text(p.read_text().replace("shapes:\n  - {type: rectangle, material: m,", "shapes:\n  - {type: sphere, radius: 0.1, material: m, emitter: {radiance: {type: checkerboard}}}\n  - {type: rectangle, material: m,"))
    with pytest.raises(McRenderError, match="textured emitter must be a mesh"):
        load_scene(p)


def test_review_cases(tmp_path):
    """A textured blend weight exposes its texels; a normal map cannot hide inside a local-frame
    wrapper; 16-bit grey PNGs keep their range; an XML <ref name=...> to a BSDF stays a BSDF."""
    b = build_bsdf({"type": "blendbsdf", "weight": {"type": "checkerboard", "color0": 0.2, "color1": 0.8},
                    "bsdf_0": {"type": "diffuse"}, "bsdf_1": {"type": "conductor"}})
    assert "weight.color0" in b.params() and "weight" not in b.params()
    with pytest.raises(McRenderError, match="outermost"):
        build_bsdf({"type": "twosided", "bsdf": {"type": "normalmap", "normalmap": {"type": "checkerboard"},
                                                 "bsdf": {"type": "diffuse"}}})
    Image.fromarray(np.array([[0, 32768, 65535]], dtype=np.uint16)).save(tmp_path / "h.png")
    t = make_texture({"type": "bitmap", "filename": "h.png", "raw": True}, base_dir=tmp_path)
    assert torch.allclose(t.data[0, :, 0], torch.tensor([0.0, 32768 / 65535, 1.0]), atol=1e-6)
    from mcrender.scene import load_scene
    p = tmp_path / "r.xml"
    p.write_text("""<scene version="3.0.0"><sensor type="perspective"><float name="fov" value="40"/>
      <film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/></film></sensor>
      <bsdf type="diffuse" id="mat"><rgb name="reflectance" value="0.3"/></bsdf>
      <shape type="rectangle"><ref name="bsdf" id="mat"/></shape></scene>""")
    sc = load_scene(p)
    assert sc.shapes[0].bsdf == "mat"

"""Same expected image as Mitsuba 3 on the shared Cornell box (skipped without `mitsuba`)."""
from pathlib import Path

import numpy as np
import pytest
import torch

from mcrender.render import render
from mcrender.scene import load_mitsuba

ROOT = Path(__file__).resolve().parents[1]
XML = ROOT / "tests" / "data" / "cornell_box.xml"


def _mitsuba():
    mi = pytest.importorskip("mitsuba")
    for v in ("scalar_rgb",):  # the scalar variant needs no LLVM
        try:
            mi.set_variant(v)
            return mi
        except Exception:
            continue
    pytest.skip("no usable Mitsuba variant")


def _compare(mi, xml, spp, seed, block):
    """Block z-scores of mcrender vs 4 Mitsuba seeds, and the per-channel relative mean difference."""
    ours = render(load_mitsuba(xml), spp=spp, seed=seed, moments=True)
    ms = mi.load_file(str(xml))
    theirs = np.stack([np.array(mi.render(ms, spp=spp, seed=s))[..., :3] for s in range(4)])
    m_mean = torch.as_tensor(theirs.mean(0), dtype=torch.float64)
    m_var = torch.as_tensor(theirs.var(0, ddof=1) / 4, dtype=torch.float64)
    H, W, _ = m_mean.shape
    blk = lambda x: x.reshape(H // block, block, W // block, block, 3).mean((1, 3))  # noqa: E731
    # a floor of 1e-5 of the value: noise-free blocks (the constant environment seen directly,
    # exactly 0.8 here) differ from Mitsuba's 0.8000019 by its own float32 colour round-off
    floor = (1e-5 * blk(m_mean).abs()) ** 2
    se = ((blk(ours.variance_of_mean().double()) + blk(m_var)) / block ** 2 + floor).clamp_min(1e-20).sqrt()
    z = (blk(ours.image.double()) - blk(m_mean)) / se
    rel = (ours.image.double().mean((0, 1)) - m_mean.mean((0, 1))) / m_mean.mean((0, 1))
    return z, rel


def _compare_over_seeds(mi, xml, spp, seeds, block, params=None):
    """Block t-scores of mcrender vs Mitsuba, both over `seeds` renders: the variance of each
    block mean is taken across seeds, which holds for splatted films, whose neighbouring pixels
    are correlated (a sum of per-pixel variances would understate it)."""
    params = params or {}
    sc, ms = load_mitsuba(xml, params), mi.load_file(str(xml), **params)
    ours = torch.stack([render(sc, spp=spp, seed=100 + s).image.double() for s in range(seeds)])
    theirs = torch.as_tensor(np.stack([np.array(mi.render(ms, spp=spp, seed=s))[..., :3] for s in range(seeds)]),
                             dtype=torch.float64)
    _, H, W, _ = ours.shape
    blk = lambda x: x.reshape(seeds, H // block, block, W // block, block, 3).mean((2, 4))  # noqa: E731
    a, b = blk(ours), blk(theirs)
    floor = (1e-5 * b.mean(0).abs()) ** 2  # noise-free blocks: float32 colour round-off (see _compare)
    se = ((a.var(0) + b.var(0)) / seeds + floor).clamp_min(1e-20).sqrt()
    return (a.mean(0) - b.mean(0)) / se


def test_cornell_box_matches_mitsuba_in_expectation(tmp_path):
    mi = _mitsuba()
    text = XML.read_text().replace('name="width" value="256"', 'name="width" value="32"') \
                          .replace('name="height" value="256"', 'name="height" value="32"')
    xml = tmp_path / "cb.xml"
    xml.write_text(text)
    z, rel = _compare(mi, xml, spp=512, seed=11, block=8)
    assert z.abs().max() < 4.0, z
    assert rel.abs().max() < 0.01, rel


def test_veach_mis_scene_in_the_gallerys_form_matches_mitsuba():
    """tests/data/veach_mis.xml: OBJ plates with face normals, Beckmann roughness 0.005 .. 0.1,
    three analytic sphere lights, a tent filter, path tracing to depth 3."""
    mi = _mitsuba()
    xml = ROOT / "tests" / "data" / "veach_mis.xml"
    t = _compare_over_seeds(mi, xml, spp=16, seeds=8, block=8, params={"res_x": "48", "res_y": "32"})
    # t with 2 x 7 degrees of freedom over 24 blocks x 3 channels
    assert t.abs().max() < 6, t.abs().max()


def test_textured_cornell_box_matches_mitsuba(tmp_path):
    """The Cornell box with a checkerboard floor (uv scaled), a bilinear 4 x 4 PNG on the back
    wall and a nearest-filtered one, mirrored, on the large box (cube uv layout, sRGB decoding,
    texel centres, wrap modes)."""
    mi = _mitsuba()
    from PIL import Image
    rng = np.random.default_rng(3)
    Image.fromarray(rng.integers(0, 256, (4, 4, 3), dtype=np.uint8)).save(tmp_path / "tex.png")
    text = XML.read_text().replace('name="width" value="256"', 'name="width" value="24"') \
                          .replace('name="height" value="256"', 'name="height" value="24"')
    text = text.replace('<bsdf type="diffuse" id="white">', '''<bsdf type="diffuse" id="checker">
    <texture type="checkerboard" name="reflectance"><rgb name="color0" value="0.8, 0.7, 0.6"/><rgb name="color1" value="0.1, 0.2, 0.3"/>
      <transform name="to_uv"><scale x="3" y="2"/></transform></texture></bsdf>
  <texture type="bitmap" id="img"><string name="filename" value="tex.png"/></texture>
  <bsdf type="diffuse" id="painting"><ref name="reflectance" id="img"/></bsdf>
  <bsdf type="diffuse" id="tiles"><texture type="bitmap" name="reflectance"><string name="filename" value="tex.png"/>
    <string name="filter_type" value="nearest"/><string name="wrap_mode" value="mirror"/>
    <transform name="to_uv"><scale x="1.5" y="1.5"/></transform></texture></bsdf>
  <bsdf type="diffuse" id="white">''')
    def material_of(shape_id, new):  # the <ref> of one shape
        nonlocal text
        k = text.index(f'id="{shape_id}"')
        r = text.index('<ref id="white"/>', k)
        text = text[:r] + f'<ref id="{new}"/>' + text[r + len('<ref id="white"/>'):]
    material_of("floor", "checker")
    material_of("back", "painting")
    material_of("large-box", "tiles")
    assert text.count('id="checker"/>') == 1 and 'ref id="painting"' in text and 'ref id="tiles"' in text
    xml = tmp_path / "cb_textured.xml"
    xml.write_text(text)
    z, rel = _compare(mi, xml, spp=256, seed=13, block=4)
    assert z.abs().max() < 4.5, z.abs().max()
    assert rel.abs().max() < 0.01, rel


def test_environment_map_matches_mitsuba(tmp_path):
    """A rotated, peaked equirectangular map lighting a plane and a rough metal cube, and seen
    directly (lookup convention, rotation, importance sampling under MIS)."""
    mi = _mitsuba()
    from mcrender.io import write_exr
    g = torch.Generator().manual_seed(2)
    sky = torch.rand(16, 32, 3, generator=g) * 1.5
    sky[4, 9] = torch.tensor([60.0, 50.0, 30.0])
    write_exr(tmp_path / "sky.exr", sky)
    xml = tmp_path / "env.xml"
    xml.write_text(scene(w=24, h=16, extra='''<emitter type="envmap"><string name="filename" value="sky.exr"/>
      <transform name="to_world"><rotate y="1" angle="70"/><rotate x="1" angle="10"/></transform></emitter>
      <shape type="cube"><transform name="to_world"><scale value="0.4"/><rotate y="1" angle="30"/></transform>
        <bsdf type="roughconductor"><float name="alpha" value="0.2"/><string name="material" value="Cu"/></bsdf></shape>'''))
    z, rel = _compare(mi, xml, spp=256, seed=7, block=4)
    assert z.abs().max() < 4.5, z.abs().max()


def test_normal_map_matches_mitsuba(tmp_path):
    """A diffuse and a rough metal plate under a normal map of tilted stripes (raw texels), lit
    by a point light and an environment: the perturbed frame, its tangent along ∂p/∂u, and the
    same-side test."""
    mi = _mitsuba()
    from PIL import Image
    x = (np.arange(16) + 0.5) / 16
    n = np.zeros((8, 16, 3))
    n[..., 0], n[..., 1], n[..., 2] = 0.6 * np.sin(2 * np.pi * 2 * x)[None, :], 0.25, 1.0
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    Image.fromarray(((n + 1) / 2 * 255).round().astype(np.uint8)).save(tmp_path / "nmap.png")
    tex = '''<texture type="bitmap" name="normalmap"><string name="filename" value="nmap.png"/><boolean name="raw" value="true"/></texture>'''
    xml = tmp_path / "nm.xml"
    xml.write_text(scene(extra=f'''<emitter type="point"><point name="position" x="0.5" y="2" z="1.5"/><rgb name="intensity" value="8"/></emitter>
      <emitter type="constant"><rgb name="radiance" value="0.2"/></emitter>
      <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-60"/><scale value="0.6"/><translate x="-0.6"/></transform>
        <bsdf type="normalmap">{tex}<bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf></bsdf></shape>
      <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-50"/><rotate y="1" angle="20"/><scale value="0.6"/><translate x="0.6"/></transform>
        <bsdf type="normalmap">{tex}<bsdf type="roughconductor"><float name="alpha" value="0.15"/></bsdf></bsdf></shape>'''))
    z, rel = _compare(mi, xml, spp=256, seed=9, block=4)
    assert z.abs().max() < 4.5, z.abs().max()


# Small scenes that exercise one convention each: fov axes on non-square films, GGX with complex
# IOR under a point light, a glass sphere (analytic in both) under an
# environment, Mitsuba's `direct` with emitter/bsdf sample counts and a twosided BSDF.
def scene(fov_axis="x", w=24, h=16, extra="", integ='<integrator type="path"><integer name="max_depth" value="4"/></integrator>',
          rfilter='<rfilter type="box"/>'):
    return f"""<scene version="3.0.0">
  {integ}
  <sensor type="perspective"><float name="fov" value="50"/><string name="fov_axis" value="{fov_axis}"/>
    <transform name="to_world"><lookat origin="0.3, 1.5, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="{w}"/><integer name="height" value="{h}"/>{rfilter}</film>
  </sensor>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><scale value="3"/><translate y="-0.5"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.5, 0.4"/></bsdf></shape>
  {extra}
</scene>"""
CUBE_UNDER_POINT_LIGHT = '''<emitter type="point"><point name="position" x="0.5" y="2" z="1"/><rgb name="intensity" value="5"/></emitter>
  <shape type="cube"><transform name="to_world"><scale value="0.4"/><rotate y="1" angle="30"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.3, 0.2"/></bsdf></shape>
  <emitter type="constant"><rgb name="radiance" value="0.3"/></emitter>'''
DIRECT = '<integrator type="direct"/>'
CUBE_WITH = '''<emitter type="point"><point name="position" x="0.5" y="2" z="1"/><rgb name="intensity" value="5"/></emitter>
  <emitter type="constant"><rgb name="radiance" value="0.4"/></emitter>
  <shape type="cube"><transform name="to_world"><scale value="0.4"/><rotate y="1" angle="30"/></transform>
    {}</shape>'''
cases = {
 "fov_y": scene("y", extra='<emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>'),
 "fov_diag": scene("diagonal", extra='<emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>'),
 "fov_larger": scene("larger", w=16, h=24, extra='<emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>'),
 "point_ggx": scene(extra='''<emitter type="point"><point name="position" x="0.5" y="2" z="1"/><rgb name="intensity" value="5"/></emitter>
  <shape type="cube"><transform name="to_world"><scale value="0.4"/><rotate y="1" angle="30"/></transform>
    <bsdf type="roughconductor"><string name="distribution" value="ggx"/><float name="alpha" value="0.3"/>
      <rgb name="eta" value="0.2, 0.9, 1.1"/><rgb name="k" value="3.9, 2.4, 2.2"/></bsdf></shape>'''),
 # Mitsuba's default distribution (beckmann) with visible-normal sampling; Mitsuba approximates
 # Beckmann's G1 (within 0.35%), mcrender uses it exactly
 "point_beckmann": scene(extra='''<emitter type="point"><point name="position" x="0.5" y="2" z="1"/><rgb name="intensity" value="5"/></emitter>
  <shape type="cube"><transform name="to_world"><scale value="0.4"/><rotate y="1" angle="30"/></transform>
    <bsdf type="roughconductor"><float name="alpha" value="0.3"/>
      <rgb name="eta" value="0.2, 0.9, 1.1"/><rgb name="k" value="3.9, 2.4, 2.2"/></bsdf></shape>''',
    integ='<integrator type="path"><integer name="max_depth" value="3"/></integrator>'),
 # reconstruction filters splat onto neighbours (Mitsuba's default gaussian, and tent) on a
 # scene with sharp edges
 "filter_gaussian": scene(extra=CUBE_UNDER_POINT_LIGHT, rfilter="", integ=DIRECT),
 "filter_tent": scene(extra=CUBE_UNDER_POINT_LIGHT, rfilter='<rfilter type="tent"/>', integ=DIRECT),
 # plastics, a thin pane and a blend (direct light from a point and an environment)
 "plastic": scene(extra=CUBE_WITH.format('<bsdf type="plastic"><rgb name="diffuse_reflectance" value="0.7, 0.3, 0.1"/></bsdf>')),
 "roughplastic": scene(extra=CUBE_WITH.format('<bsdf type="roughplastic"><float name="alpha" value="0.25"/>'
                                              '<rgb name="diffuse_reflectance" value="0.2, 0.5, 0.8"/></bsdf>')),
 "roughplastic_ggx_nonlinear": scene(extra=CUBE_WITH.format(
     '<bsdf type="roughplastic"><string name="distribution" value="ggx"/><float name="alpha" value="0.1"/>'
     '<boolean name="nonlinear" value="true"/><rgb name="diffuse_reflectance" value="0.9, 0.6, 0.3"/></bsdf>')),
 "thindielectric_blend": scene(extra=CUBE_WITH.format(
     '<bsdf type="blendbsdf"><float name="weight" value="0.3"/><bsdf type="diffuse"/>'
     '<bsdf type="roughconductor"><float name="alpha" value="0.2"/></bsdf></bsdf>') + '''
  <shape type="rectangle"><transform name="to_world"><scale value="0.5"/><rotate x="1" angle="20"/><translate x="-0.5" y="0.3" z="1"/></transform>
    <bsdf type="thindielectric"/></shape>'''),
 "gold": scene(extra=CUBE_WITH.format('<bsdf type="roughconductor"><string name="material" value="Au"/>'
                                      '<float name="alpha" value="0.2"/></bsdf>')),
 # analytic spheres: a small sphere light, a rough metal ball (scaled), a glass ball (refraction
 # through the analytic surface), seen and lit
 "spheres": scene(extra='''<shape type="sphere"><point name="center" x="0.5" y="1" z="0"/><float name="radius" value="0.1"/>
    <emitter type="area"><rgb name="radiance" value="30"/></emitter></shape>
  <shape type="sphere"><transform name="to_world"><scale value="0.4"/><translate x="-0.4"/></transform>
    <bsdf type="roughconductor"><float name="alpha" value="0.2"/></bsdf></shape>
  <shape type="sphere"><point name="center" x="0.6" y="0" z="0.5"/><float name="radius" value="0.3"/>
    <bsdf type="dielectric"/></shape>'''),
 # rough glass (both sides: a closed cube of it) under an environment and a point light
 "roughdielectric": scene(extra='''<emitter type="constant"><rgb name="radiance" value="0.6"/></emitter>
  <emitter type="point"><point name="position" x="0.5" y="2" z="1"/><rgb name="intensity" value="5"/></emitter>
  <shape type="cube"><transform name="to_world"><scale value="0.4"/><rotate y="1" angle="30"/></transform>
    <bsdf type="roughdielectric"><float name="alpha" value="0.15"/><float name="int_ior" value="1.5"/></bsdf></shape>''',
    integ='<integrator type="path"><integer name="max_depth" value="6"/></integrator>'),
 "roughdielectric_ggx": scene(extra='''<emitter type="constant"><rgb name="radiance" value="0.6"/></emitter>
  <shape type="sphere"><point name="center" x="0" y="0.2" z="0"/><float name="radius" value="0.6"/>
    <bsdf type="roughdielectric"><string name="distribution" value="ggx"/><float name="alpha" value="0.3"/></bsdf></shape>''',
    integ='<integrator type="path"><integer name="max_depth" value="6"/></integrator>'),
 # a spot light: position and axis from to_world, Mitsuba's falloff between beam and cutoff
 "spot": scene(extra='''<emitter type="spot"><transform name="to_world"><lookat origin="0.3, 2, 0.5" target="0, -0.5, 0"/></transform>
    <rgb name="intensity" value="20"/><float name="cutoff_angle" value="25"/><float name="beam_width" value="12"/></emitter>
  <shape type="cube"><transform name="to_world"><scale value="0.3"/></transform><bsdf type="diffuse"/></shape>'''),
 # anisotropic roughness, oriented by ∂p/∂u: a brushed plate (rectangle uv), a ball (φ) and
 # a rotated cube (Mitsuba's cube uv), GGX and Beckmann
 "anisotropic": scene(extra='''<emitter type="point"><point name="position" x="0.5" y="2" z="1"/><rgb name="intensity" value="8"/></emitter>
  <emitter type="constant"><rgb name="radiance" value="0.2"/></emitter>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-70"/><rotate y="1" angle="25"/><scale value="0.5"/><translate x="-0.6" y="-0.2"/></transform>
    <bsdf type="roughconductor"><string name="distribution" value="ggx"/><float name="alpha_u" value="0.03"/><float name="alpha_v" value="0.4"/></bsdf></shape>
  <shape type="sphere"><point name="center" x="0.5" y="0.1" z="0"/><float name="radius" value="0.4"/>
    <bsdf type="roughconductor"><float name="alpha_u" value="0.35"/><float name="alpha_v" value="0.05"/></bsdf></shape>'''),
 # opacity: a half-transparent plate and a checkerboard cut-out above the floor (shadow rays
 # stop at masked surfaces in both renderers; light through them comes by the null paths)
 "mask": scene(extra='''<emitter type="point"><point name="position" x="0.3" y="2.5" z="0.5"/><rgb name="intensity" value="10"/></emitter>
  <emitter type="constant"><rgb name="radiance" value="0.3"/></emitter>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-80"/><scale value="0.5"/><translate x="-0.5" y="0.3"/></transform>
    <bsdf type="mask"><float name="opacity" value="0.4"/><bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.6, 0.3"/></bsdf></bsdf></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-60"/><scale value="0.5"/><translate x="0.5" y="0.2"/></transform>
    <bsdf type="mask"><texture type="checkerboard" name="opacity"><float name="color0" value="1"/><float name="color1" value="0"/>
      <transform name="to_uv"><scale value="4"/></transform></texture>
      <bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.4, 0.2"/></bsdf></bsdf></bsdf></shape>''',
    integ='<integrator type="path"><integer name="max_depth" value="5"/></integrator>'),
 # a textured area light (checkerboard radiance), seen directly and lighting the floor
 "textured_emitter": scene(extra='''<shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-30"/><scale value="0.6"/><translate y="0.6" z="-0.6"/></transform>
    <emitter type="area"><texture type="checkerboard" name="radiance"><rgb name="color0" value="1, 0.8, 0.5"/><rgb name="color1" value="0.1"/>
      </texture></emitter></shape>'''),
 "anisotropic_glass": scene(extra='''<emitter type="constant"><rgb name="radiance" value="0.6"/></emitter>
  <emitter type="point"><point name="position" x="0.5" y="2" z="1"/><rgb name="intensity" value="5"/></emitter>
  <shape type="sphere"><point name="center" x="0" y="0.2" z="0"/><float name="radius" value="0.6"/>
    <bsdf type="roughdielectric"><float name="alpha_u" value="0.05"/><float name="alpha_v" value="0.35"/></bsdf></shape>''',
    integ='<integrator type="path"><integer name="max_depth" value="6"/></integrator>'),
 # texture coordinates of the analytic sphere (φ, θ in its own frame), rotated by to_world
 "textured_sphere": scene(extra='''<emitter type="constant"><rgb name="radiance" value="0.8"/></emitter>
  <shape type="sphere"><transform name="to_world"><rotate x="1" angle="-70"/><rotate y="1" angle="30"/><scale value="0.6"/><translate y="0.2"/></transform>
    <bsdf type="diffuse"><texture type="checkerboard" name="reflectance"><rgb name="color0" value="0.9, 0.6, 0.2"/><rgb name="color1" value="0.1, 0.2, 0.6"/>
      <transform name="to_uv"><scale x="4" y="2"/></transform></texture></bsdf></shape>'''),
 "glass_env": scene(extra='''<emitter type="constant"><rgb name="radiance" value="0.8"/></emitter>
  <shape type="sphere"><point name="center" x="0" y="0.2" z="0"/><float name="radius" value="0.6"/>
    <bsdf type="dielectric"><float name="int_ior" value="1.5"/><float name="ext_ior" value="1.0"/></bsdf></shape>''',
    integ='<integrator type="path"><integer name="max_depth" value="8"/></integrator>'),
 "area_twosided_direct": scene(extra='''<shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><scale value="0.5"/><translate y="1.5"/></transform>
    <emitter type="area"><rgb name="radiance" value="6"/></emitter></shape>
  <shape type="cube"><transform name="to_world"><scale value="0.3"/></transform>
    <bsdf type="twosided"><bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.7, 0.3"/></bsdf></bsdf></shape>''',
    integ='<integrator type="direct"><integer name="emitter_samples" value="2"/><integer name="bsdf_samples" value="1"/></integrator>'),
}


@pytest.mark.parametrize("name", sorted(cases))
def test_conventions_match_mitsuba(tmp_path, name):
    mi = _mitsuba()
    xml = tmp_path / f"{name}.xml"
    xml.write_text(cases[name])
    if name.startswith("filter_"):
        # t with 2 x 7 degrees of freedom: P(|t| > 6) ~ 3e-5 per block
        t = _compare_over_seeds(mi, xml, spp=32, seeds=8, block=4)
        assert t.abs().max() < 6, (name, t.abs().max())
        return
    z, _ = _compare(mi, xml, spp=256, seed=5, block=4)
    # 72 blocks per case, 23 cases: |z| < 4.5 keeps the family-wise false alarm rate tiny
    assert z.abs().max() < 4.5, (name, z.abs().max())

"""YAML and Mitsuba XML loaders: shipped scenes, equivalence, and a corpus of broken files."""
from pathlib import Path

import pytest
import torch

from mcrender.errors import ConfigError
from mcrender.render import render
from mcrender.scene import load_mitsuba, load_scene

ROOT = Path(__file__).resolve().parents[2]
SCENES = sorted((ROOT / "configs" / "scenes").glob("*.yaml"))
SHARED_XML = ROOT.parent / "shared" / "scenes" / "cornell_box.xml"
XML_COPY = ROOT / "tests" / "data" / "cornell_box.xml"


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_shipped_yaml_scenes_load_and_render(path):
    scene = load_scene(path)
    scene.camera.width, scene.camera.height = 8, 6  # a thumbnail is enough here
    scene.camera.__post_init__()
    img = render(scene, spp=2, seed=0).image
    assert img.shape == (6, 8, 3) and torch.isfinite(img).all() and img.sum() > 0


def test_cornell_yaml_equals_mitsuba_xml():
    xml = SHARED_XML if SHARED_XML.is_file() else XML_COPY
    a = load_scene(ROOT / "configs" / "scenes" / "cornell_box.yaml")
    b = load_mitsuba(xml)
    sa, sb = a.soup, b.soup
    for x, y in ((sa.v0, sb.v0), (sa.v1, sb.v1), (sa.v2, sb.v2)):
        assert torch.equal(x, y)
    assert torch.equal(sa.shape_id, sb.shape_id)
    assert [s.name for s in a.shapes] == [s.name for s in b.shapes]
    for s1, s2 in zip(a.shapes, b.shapes):
        assert torch.equal(a.bsdfs[s1.bsdf].reflectance, b.bsdfs[s2.bsdf].reflectance)
        assert (s1.emitter is None) == (s2.emitter is None)
        if s1.emitter is not None:
            assert torch.equal(s1.emitter, s2.emitter)
    pix = torch.arange(0, 256 * 256, 97)
    jit = torch.rand(pix.numel(), 2)
    ra, rb = a.camera.sample_rays(pix, jit), b.camera.sample_rays(pix, jit)
    assert torch.equal(ra.o, rb.o) and torch.equal(ra.d, rb.d)
    assert (a.camera.width, a.camera.height, b.spp) == (256, 256, 64)
    assert b.integrator["max_depth"] == 8
    # one scene: the same integrator and light sampling, hence the same image for a seed
    from mcrender.integrators import make_integrator
    ia, ib = make_integrator(a.integrator), make_integrator(b.integrator)
    assert ia.describe() == ib.describe() and ia.estimator.light == "area"
    for s in (a, b):
        s.camera.set_resolution(16, 16)
    from mcrender.render import render
    assert torch.equal(render(a, spp=4, seed=3).image, render(b, spp=4, seed=3).image)


def test_mitsuba_conventions():
    """rectangle [-1,1]² at z = 0 facing +z; cube [-1,1]³; lookat frame; fov axis."""
    xml = """<scene version="3.0.0">
      <default name="res" value="32"/>
      <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="16"/><rfilter type="box"/></film>
      </sensor>
      <bsdf type="twosided" id="two"><bsdf type="diffuse"><rgb name="reflectance" value="0.2 0.3 0.4"/></bsdf></bsdf>
      <shape type="rectangle" id="r"><ref id="two"/></shape>
      <shape type="cube" id="c"><transform name="to_world"><translate x="5"/><scale value="2"/></transform></shape>
      <shape type="sphere" id="s"><point name="center" x="0" y="-4" z="0"/><float name="radius" value="0.5"/>
        <emitter type="area"><rgb name="radiance" value="1"/></emitter></shape>
      <emitter type="point"><point name="position" x="0" y="3" z="0"/><rgb name="intensity" value="2"/></emitter>
      <emitter type="constant"><rgb name="radiance" value="0.1"/></emitter>
    </scene>"""
    p = Path(__import__("tempfile").mkdtemp()) / "s.xml"
    p.write_text(xml)
    sc = load_mitsuba(p)
    r = sc.shapes[0].mesh
    assert torch.equal(r.vertices[:, 2], torch.zeros(4)) and r.vertices.abs().max() == 1
    n = torch.cross(r.vertices[1] - r.vertices[0], r.vertices[2] - r.vertices[0], dim=0)
    assert n[2] > 0
    c = sc.shapes[1].mesh.vertices
    # translate then scale (operations apply in order): [-1,1]³ -> [4,6]... scaled by 2 -> [8,12]
    assert torch.allclose(c.amin(0), torch.tensor([8.0, -2, -2])) and torch.allclose(c.amax(0), torch.tensor([12.0, 2, 2]))
    assert sc.camera.width == 32 and sc.camera.fov_x == 45
    assert sc.spp == 4  # Mitsuba's default sample_count
    assert sc.point_lights and sc.environment is not None
    s = sc.shapes[2].mesh  # an analytic sphere, as Mitsuba's
    assert sc.shapes[2].analytic and torch.allclose(s.center.double(), torch.tensor([0.0, -4, 0], dtype=torch.float64))
    assert s.radius == 0.5 and sc.summary()["analytic_spheres"] == 1


BROKEN_XML = {
    "malformed": ("<scene><shape type='cube'></scene>", "malformed XML"),
    "unknown_plugin": ("<scene><shape type='hair'/></scene>", "unsupported shape type 'hair'"),
    "bad_attribute": ("<scene><bsdf type='diffuse'><rgb name='reflectence' value='1'/></bsdf></scene>",
                      "no parameter 'reflectence'"),
    "missing_file": ("<scene><shape type='obj'><string name='filename' value='nope.obj'/></shape></scene>",
                     "mesh file not found"),
    "nan_matrix": ("<scene><shape type='cube'><transform name='to_world'><matrix value='1 0 0 0 0 1 0 0 0 0 nan 0 0 0 0 1'/></transform></shape></scene>",
                   "NaN"),
    "anisotropic": ("<scene><bsdf type='roughconductor'><float name='alpha_u' value='0.1'/></bsdf></scene>",
                    "alpha_u"),
    "negative_alpha": ("<scene><bsdf type='roughconductor'><float name='alpha' value='-0.1'/></bsdf></scene>", "alpha"),
    "undefined_param": ("<scene><sensor type='perspective'><float name='fov' value='$fov'/></sensor></scene>",
                        "undefined parameter $fov"),
    "unknown_filter": ("<scene><sensor type='perspective'><float name='fov' value='30'/><film type='hdrfilm'>"
                       "<rfilter type='catmullrom'/></film></sensor></scene>", "unsupported rfilter type 'catmullrom'"),
    "filter_param": ("<scene><sensor type='perspective'><float name='fov' value='30'/><film type='hdrfilm'>"
                     "<rfilter type='gaussian'><float name='sigma' value='1'/></rfilter></film></sensor></scene>",
                     "no parameter 'sigma'"),
    "texture": ("<scene><bsdf type='diffuse'><texture type='bitmap' name='reflectance'/></bsdf></scene>", "texture"),
    "unknown_top": ("<scene><medium type='homogeneous'/></scene>", "unsupported element <medium>"),
    "bad_ref": ("<scene><shape type='cube'><ref id='ghost'/></shape></scene>", "ghost"),
}


@pytest.mark.parametrize("name", sorted(BROKEN_XML))
def test_broken_xml_errors_name_file_line_and_problem(tmp_path, name):
    text, expected = BROKEN_XML[name]
    p = tmp_path / f"{name}.xml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_scene(p)
    msg = str(ei.value)
    assert str(p) in msg and expected in msg, msg
    if name not in ("malformed",):
        assert f"{p}:1" in msg  # the line of the offending element


BASE_YAML = """
camera: {fov: 40, width: 8, height: 8, to_world: {look_at: {origin: [0, 0, 3], target: [0, 0, 0]}}}
materials: {m: {type: diffuse, reflectance: 0.5}}
shapes:
  - {name: a, type: rectangle, material: m}
"""
BROKEN_YAML = {
    "unknown_key": (BASE_YAML + "colour: red\n", "<top level>", "unknown key(s) ['colour']"),
    "wrong_type": (BASE_YAML.replace("fov: 40", "fov: wide"), "camera.fov", "expected a number"),
    "unknown_material": (BASE_YAML.replace("material: m}", "material: gold}"), "shapes[0].material", "unknown material 'gold'"),
    "missing_file": (BASE_YAML + "  - {name: b, type: mesh, file: missing.obj}\n", "shapes[1]", "mesh file not found"),
    "nan_matrix": (BASE_YAML.replace("material: m}", "material: m, transform: {matrix: [1,0,0,0, 0,1,0,0, 0,0,.nan,0, 0,0,0,1]}}"),
                   "shapes[0].transform.matrix[10]", "finite"),
    "negative_roughness": (BASE_YAML.replace("{type: diffuse, reflectance: 0.5}", "{type: roughconductor, alpha: -0.2}"),
                           "materials.m", "alpha"),
    "bad_integrator": (BASE_YAML + "integrator: {type: path, max_depht: 3}\n", "integrator", "max_depht"),
    "malformed": ("camera: [1, 2\n", "", "malformed YAML"),
    "bad_shape_key": (BASE_YAML.replace("type: rectangle,", "type: rectangle, colour: 1,"), "shapes[0]", "colour"),
    "bad_estimator": (BASE_YAML + "integrator: {type: path, estimator: magic}\n", "integrator", "unknown estimator"),
}


@pytest.mark.parametrize("name", sorted(BROKEN_YAML))
def test_broken_yaml_errors_name_file_key_and_problem(tmp_path, name):
    text, key, expected = BROKEN_YAML[name]
    p = tmp_path / f"{name}.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_scene(p)
    msg = str(ei.value)
    assert str(p) in msg and key in msg and expected in msg, msg


def test_mesh_paths_are_relative_to_the_file(tmp_path):
    import trimesh
    (tmp_path / "meshes").mkdir()
    trimesh.creation.icosphere(1).export(tmp_path / "meshes" / "ball.obj")
    (tmp_path / "s.yaml").write_text(BASE_YAML + "  - {name: ball, type: mesh, file: meshes/ball.obj, transform: {translate: [0, 0, -2]}}\n")
    sc = load_scene(tmp_path / "s.yaml")
    assert sc.shapes[1].mesh.num_faces == 80


def test_torch_backend_renders_the_same_image_as_embree():
    from mcrender.geometry import embree
    if not embree.available():
        pytest.skip("embreex not installed")
    a = load_scene(ROOT / "configs" / "scenes" / "cornell_box.yaml")
    for sc in (a,):
        sc.camera.width = sc.camera.height = 16
        sc.camera.__post_init__()
    img_e = render(a, spp=4, seed=3).image
    a.backend = "torch"
    a.prepare(force=True)
    assert a.intersector.name == "torch"
    img_t = render(a, spp=4, seed=3).image
    assert (img_e - img_t).abs().max() < 1e-3


def test_mirroring_transforms_follow_mitsuba(tmp_path):
    """Checked against Mitsuba 3: under scale(-1, 1, 1) its rectangle and cube keep their
    orientation (outward), while a mesh file keeps its winding, so its normal flips."""
    (tmp_path / "quad.obj").write_text("v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nf 1 2 3\nf 1 3 4\n")
    p = tmp_path / "m.yaml"
    mirror = "transform: {scale: [-1, 1, 1]}"
    p.write_text(BASE_YAML.replace("{name: a, type: rectangle, material: m}",
                                   "{name: a, type: rectangle, material: m, " + mirror + "}")
                 + "  - {name: c, type: cube, material: m, " + mirror + "}\n"
                 + "  - {name: q, type: mesh, file: quad.obj, material: m, " + mirror + "}\n")
    soup = load_scene(p).soup
    n = torch.cross(soup.v1 - soup.v0, soup.v2 - soup.v0, dim=-1)
    centre = (soup.v0 + soup.v1 + soup.v2) / 3
    assert (n[soup.shape_id == 0][:, 2] > 0).all()  # rectangle still faces +z
    assert ((n * centre).sum(-1)[soup.shape_id == 1] > 0).all()  # cube faces still point outwards
    assert (n[soup.shape_id == 2][:, 2] < 0).all()  # the mesh's normal flipped


def test_xml_include_spectrum_and_named_metals(tmp_path):
    """<include> (relative, nested, cycles refused), a flat <spectrum>, Mitsuba's named metals."""
    (tmp_path / "parts").mkdir()
    (tmp_path / "parts" / "mats.xml").write_text("""<scene version="3.0.0">
      <bsdf type="roughconductor" id="gold"><string name="material" value="Au"/></bsdf>
      <include filename="more.xml"/></scene>""")
    (tmp_path / "parts" / "more.xml").write_text("""<scene version="3.0.0">
      <bsdf type="diffuse" id="grey"><spectrum name="reflectance" value="0.25"/></bsdf></scene>""")
    main = tmp_path / "main.xml"
    main.write_text("""<scene version="3.0.0"><include filename="parts/mats.xml"/>
      <sensor type="perspective"><float name="fov" value="40"/><film type="hdrfilm"><integer name="width" value="4"/>
      <integer name="height" value="4"/></film></sensor>
      <shape type="rectangle"><ref id="gold"/></shape><shape type="cube"><ref id="grey"/></shape></scene>""")
    sc = load_scene(main)
    assert torch.allclose(sc.bsdfs["grey"].reflectance, torch.full((3,), 0.25))
    assert torch.allclose(sc.bsdfs["gold"].eta, torch.tensor([0.14304, 0.37531, 1.44205]))
    (tmp_path / "parts" / "more.xml").write_text('<scene version="3.0.0"><include filename="mats.xml"/></scene>')
    with pytest.raises(ConfigError, match="cycle"):
        load_scene(main)
    (tmp_path / "parts" / "more.xml").write_text("""<scene version="3.0.0">
      <bsdf type="diffuse"><spectrum name="reflectance" value="400:0.1, 700:0.5"/></bsdf></scene>""")
    with pytest.raises(ConfigError, match=r"more.xml:2.*spectral curves"):
        load_scene(main)
    (tmp_path / "parts" / "mats.xml").write_text("""<scene version="3.0.0">
      <bsdf type="conductor"><string name="material" value="Kryptonite"/></bsdf></scene>""")
    with pytest.raises(ConfigError, match="unknown material 'Kryptonite'"):
        load_scene(main)


def test_xml_shapegroups_and_instances(tmp_path):
    """Instances place copies of a shapegroup's shapes by their to_world; a ref to anything else,
    or an emitter-less group used before it is defined, is an error naming the line."""
    p = tmp_path / "inst.xml"
    p.write_text("""<scene version="3.0.0">
      <sensor type="perspective"><float name="fov" value="40"/><film type="hdrfilm"><integer name="width" value="4"/>
        <integer name="height" value="4"/></film></sensor>
      <shape type="shapegroup" id="pair">
        <shape type="cube"><transform name="to_world"><scale value="0.5"/></transform></shape>
        <shape type="sphere"><float name="radius" value="0.25"/><point name="center" x="1" y="0" z="0"/></shape>
      </shape>
      <shape type="instance"><ref id="pair"/><transform name="to_world"><translate x="10"/></transform></shape>
      <shape type="instance" id="b"><ref id="pair"/><transform name="to_world"><scale value="2"/></transform></shape>
    </scene>""")
    sc = load_scene(p)
    assert len(sc.shapes) == 4 and sc.num_triangles == 24
    cubes = [s for s in sc.shapes if not s.analytic]
    assert torch.allclose(cubes[0].mesh.vertices.double().amin(0), torch.tensor([9.5, -0.5, -0.5], dtype=torch.float64))
    spheres = [s for s in sc.shapes if s.analytic]
    assert spheres[1].mesh.radius == pytest.approx(0.5) and spheres[1].name.startswith("b.")
    p.write_text(p.read_text().replace('<ref id="pair"/><transform name="to_world"><translate', '<ref id="nope"/><transform name="to_world"><translate'))
    with pytest.raises(ConfigError, match=r"inst.xml:8.*nope"):
        load_scene(p)


@pytest.mark.parametrize("m, n, preset", [(1, 0, "light"), (0, 1, "bsdf"), (2, 3, "mis_power"), (0, 0, None)])
def test_mitsuba_direct_integrator_sample_counts(tmp_path, m, n, preset):
    """Mitsuba's direct with emitter_samples m, bsdf_samples n: one technique alone where the other
    count is 0 (it renders), MIS with both counts otherwise; both 0 is refused at load."""
    xml = f"""<scene version="3.0.0">
      <integrator type="direct"><integer name="emitter_samples" value="{m}"/>
        <integer name="bsdf_samples" value="{n}"/></integrator>
      <sensor type="perspective"><float name="fov" value="45"/><film type="hdrfilm"><integer name="width" value="4"/>
        <integer name="height" value="4"/><rfilter type="box"/></film></sensor>
      <shape type="rectangle"><transform name="to_world"><translate z="-3"/></transform>
        <emitter type="area"><rgb name="radiance" value="1"/></emitter></shape>
    </scene>"""
    p = tmp_path / "direct.xml"
    p.write_text(xml)
    if preset is None:
        with pytest.raises(ConfigError, match="direct.xml.*emitter_samples = 0 and bsdf_samples = 0"):
            load_mitsuba(p)
        return
    sc = load_mitsuba(p)
    est = sc.integrator["estimator"]
    assert est["preset"] == preset
    assert est.get("n_light", 0 if preset == "bsdf" else 1) == m and est.get("n_dir", 0 if preset == "light" else 1) == n
    render(sc, spp=1, progress=False)

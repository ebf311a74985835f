"""The bad-input corpus (tests/data/bad/): every malformed or out-of-range scene is refused with
a McRenderError naming the file and the field (or the line), before any rendering."""
from pathlib import Path

import pytest

from mcrender.errors import McRenderError
from mcrender.scene import load_scene

BAD = Path(__file__).resolve().parents[1] / "data" / "bad"
EXPECTED = {  # file -> words the one-line message must contain
    "absurd_resolution.yaml": ["camera", "100000000x100000000"],
    "alpha_zero.yaml": ["materials.m", "alpha", ">= 0.0001"],
    "bad_index_mesh.yaml": ["shapes[0]", "bad_index.obj"],
    "empty_mesh.yaml": ["shapes[0]", "empty.obj", "no triangles"],
    "inf_center.yaml": ["shapes[0]", "center", "finite"],
    "ior_negative.yaml": ["materials.m", "int_ior"],
    "nan_transform.yaml": ["shapes[0].transform.translate[1]", "finite"],
    "nan_vertex_mesh.yaml": ["shapes[0]", "nan_vertex.obj", "NaN"],
    "negative_radiance.yaml": ["shapes[0].emitter", "radiance", ">= 0"],
    "reflectance_above_one.yaml": ["materials.m", "reflectance", "<= 1"],
    "reflectance_negative.yaml": ["materials.m", "reflectance", ">= 0"],
    "spp_zero.yaml": ["spp", ">= 1"],
    "truncated.yaml": [":3", "malformed YAML"],
    "unsupported_bsdf.yaml": ["materials.m.type", "velvet"],
    "unsupported_shape.yaml": ["shapes[0].type", "torus"],
    "zero_width.yaml": ["camera.width", ">= 1"],
    "bad_angle.xml": [":1", "angle", "abc"],
    "truncated.xml": [":2", "malformed XML"],
    "unsupported_plugin.xml": [":1", "hanrahan_krueger"],
}


def test_the_corpus_is_complete():
    scenes = {p.name for p in BAD.iterdir() if p.suffix in (".yaml", ".xml")}
    assert scenes == set(EXPECTED)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_bad_input_is_refused_naming_file_and_field(name):
    with pytest.raises(McRenderError) as ei:
        load_scene(BAD / name)
    msg = str(ei.value)
    assert "\n" not in msg and name in msg, msg
    for w in EXPECTED[name]:
        assert w in msg, (w, msg)

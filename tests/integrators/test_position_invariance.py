"""Rays whose correctness does not depend on where the scene sits (issue: stiff cases): the
Cornell box scaled by 1e-4..1e4 and moved 1e5 away renders the same image; a wall 1e-4 of the
room thick does not leak; an occluder 1e-5 below a light is not missed."""
import pytest
import torch

from mcrender.bsdf import Lambertian
from mcrender.camera import PerspectiveCamera, look_at
from mcrender.estimators import estimate_direct
from mcrender.geometry import interaction as I
from mcrender.render import render
from mcrender.sampler import Sampler
from mcrender.scene import Scene, Shape, load_scene
from mcrender.scene.shapes import cube, rectangle
from mcrender.scene.transform import scale, translate
from tests.helpers import points_on_plane, shading_points
from tests.integrators.test_integrity import block_z

FAR = (1e5, -7e4, 3e4)
CASES = [(1e-4, (0, 0, 0)), (1e4, (0, 0, 0)), (1.0, FAR), (1e-4, FAR), (1e4, FAR)]


def cornell_xml(tmp_path, s, t, res=16):
    """tests/data/cornell_box.xml with every to_world followed by scale(s) then translate(t), and
    the clip planes scaled with it."""
    text = open("tests/data/cornell_box.xml").read()
    text = text.replace("</transform>", f'<scale value="{s!r}"/><translate x="{t[0]!r}" y="{t[1]!r}" '
                                        f'z="{t[2]!r}"/></transform>')
    text = text.replace('<sensor type="perspective">', f'<sensor type="perspective"><float name="near_clip" '
                                                       f'value="{1e-2 * s!r}"/><float name="far_clip" value="{1e4 * s!r}"/>')
    path = tmp_path / f"cornell_{s:g}_{t[0]:g}.xml"
    path.write_text(text)
    scene = load_scene(path)
    scene.camera.set_resolution(res, res)
    return scene


@pytest.mark.parametrize("integ", [{"type": "direct", "estimator": "mis_power"},
                                   {"type": "path", "max_depth": 4, "estimator": "mis_power"}])
def test_cornell_box_renders_the_same_anywhere(tmp_path, integ):
    """Two checks per placement. Common random numbers: the moved box draws the same numbers as
    the original, so the images differ only where rounding flips a decision (an edge, a shadow
    boundary): their mean difference stays within 0.1% of the image (a 1% bias is 10x that; the
    float32 world placement of the first version was 1.9% off at 1e5). And a block z-test (4x4
    pixel blocks, per channel) of an independent render of the moved box against the original."""
    base = render(cornell_xml(tmp_path, 1.0, (0, 0, 0)), integ, spp=64, seed=3)
    for s, t in CASES:
        scene = cornell_xml(tmp_path, s, t)
        img = render(scene, integ, spp=64, seed=3, moments=False).image.double()
        d = float((img - base.image.double()).mean())
        assert abs(d) < 1e-3 * float(base.image.mean()), (s, t, d)
        z = block_z(render(scene, integ, spp=64, seed=4), base, block=4)
        assert float(z.abs().max()) < 4, (s, t, float(z.abs().max()))


def test_moved_scene_is_placed_in_a_render_frame(tmp_path):
    scene = cornell_xml(tmp_path, 1.0, FAR)
    assert scene.origin.tolist() == pytest.approx(list(FAR), abs=1.0)
    v = torch.cat([s.mesh.vertices for s in scene.shapes])
    assert v.dtype == torch.float32 and float(v.abs().max()) < 2  # rounded near the origin
    assert scene.summary()["render_frame_origin"] == pytest.approx(list(FAR), abs=1.0)
    assert cornell_xml(tmp_path, 1.0, (0, 0, 0)).origin.tolist() == [0.0, 0.0, 0.0]


def two_chambers(camera_z, shift=(0.0, 0.0, 0.0), thickness=2e-4, res=16):
    """A closed room [-1, 1]³ split at z = 0 by a wall `thickness` thick (1e-4 of the room),
    which reaches 0.01 into the side walls; a light in the upper chamber; the camera at height
    camera_z looking down. Built in float64 world coordinates, moved by `shift`."""
    place = translate(list(shift))
    room = cube().flipped().to(dtype=torch.float64).transformed(place)
    wall = cube().to(dtype=torch.float64).transformed(place @ scale([1.01, 1.01, thickness / 2]))
    light = rectangle().flipped().to(dtype=torch.float64).transformed(place @ translate([0, 0, 0.9]) @ scale([0.3, 0.3, 1]))
    o = torch.tensor(shift, dtype=torch.float64)
    cam = PerspectiveCamera(look_at((o + torch.tensor([0.0, 0.3, camera_z], dtype=torch.float64)).tolist(),
                                    (o + torch.tensor([0.0, 0.0, -1.0 if camera_z < 0 else 0.0],
                                                      dtype=torch.float64)).tolist(), [0, 1, 0]),
                            70.0, "x", res, res, near_clip=1e-3)
    return Scene([Shape("room", room, "white"), Shape("wall", wall, "white"),
                  Shape("light", light, "black", torch.full((3,), 10.0))],
                 {"white": Lambertian(0.8), "black": Lambertian(0.0)}, cam)


@pytest.mark.parametrize("shift", [(0.0, 0.0, 0.0), (1e5, 0.0, -1e5)])
def test_thin_wall_does_not_leak(shift):
    integ = {"type": "path", "max_depth": 8, "estimator": "mis_power"}
    lit = render(two_chambers(0.5, shift), integ, spp=4, seed=0).image
    assert float(lit.mean()) > 0.05  # the upper chamber is lit: the test can see light
    dark = render(two_chambers(-0.5, shift), integ, spp=16, seed=0)
    assert int((dark.image > 0).sum()) == 0 and dark.invalid == 0


def test_the_leak_test_sees_a_naive_ray_offset(monkeypatch):
    """Mutation: origins pushed 1e-3 along the new direction (a fixed epsilon, 5x the wall's
    thickness) instead of off the surface by its error bound: light leaks under the wall."""
    monkeypatch.setattr(I, "offset_point", lambda p, ng, eps, w: p + 1e-3 * w / w.norm(dim=-1, keepdim=True))
    dark = render(two_chambers(-0.5), {"type": "path", "max_depth": 8, "estimator": "mis_power"}, spp=16, seed=0)
    assert int((dark.image > 0).sum()) > 0


def light_with_occluder(gap):
    """A rectangle light at z = 1 facing down over a plane; an opaque sheet `gap` below it."""
    light = rectangle().flipped().transformed((translate([0, 0, 1.0]) @ scale([0.3, 0.3, 1])).float())
    sheet = rectangle().transformed((translate([0, 0, 1.0 - gap]) @ scale([0.5, 0.5, 1])).float())
    plane = rectangle().transformed(scale([5.0, 5.0, 1.0]).float())
    return Scene([Shape("plane", plane, "d"), Shape("sheet", sheet, "d"),
                  Shape("light", light, "black", torch.full((3,), 5.0))],
                 {"d": Lambertian(0.5), "black": Lambertian(0.0)})


@pytest.mark.parametrize("est", ["light_area", "light_solid_angle", "mis_power"])
def test_an_occluder_just_below_a_light_is_not_missed(est, monkeypatch):
    """A sheet 1e-5 below the light (a hundred-thousandth of the distance) blocks it entirely.
    Shadow rays end short of their target by the intersector's error bound (~1e-6 of their
    length at normal incidence), not by a fraction of their length: with the old 1e-4 sliver
    (put back below) the sheet is missed and the plane is lit."""
    scene = light_with_occluder(1e-5)
    wo = torch.tensor([[0.0, 0.0, 1.0]])
    sp = shading_points(scene, points_on_plane([0.05, -0.1, 0.0], count=4096), wo.expand(4096, 3))
    assert float(estimate_direct(scene, sp, Sampler(0), est).abs().max()) == 0.0
    orig = I.spawn_ray_to

    def sliver(si, y, ny=None, eps_y=None):
        r = orig(si, y, ny, eps_y)
        return type(r)(r.o, r.d, r.tmin, (y - si.p).norm(dim=-1) * (1 - 1e-4))
    monkeypatch.setattr("mcrender.estimators.direct.spawn_ray_to", sliver)
    assert float(estimate_direct(scene, sp, Sampler(0), est).amax()) > 0.01


def test_the_invariance_check_sees_float32_world_placement(tmp_path, monkeypatch):
    """Mutation: round the moved box to float32 in world coordinates (no render frame): the
    common-random-numbers check of test_cornell_box_renders_the_same_anywhere fails."""
    integ = {"type": "direct", "estimator": "mis_power"}
    base = render(cornell_xml(tmp_path, 1.0, (0, 0, 0)), integ, spp=64, seed=3, moments=False).image.double()

    def world_float32(self):
        for s in self.shapes:
            s.mesh = s.mesh.to(dtype=torch.float32)
        for p in self.point_lights:
            p.position = p.position.float()
        self.camera.to_world = self.camera.to_world.float()
        return torch.zeros(3, dtype=torch.float64)
    monkeypatch.setattr(Scene, "_place_in_render_frame", world_float32)
    img = render(cornell_xml(tmp_path, 1.0, FAR), integ, spp=64, seed=3, moments=False).image.double()
    assert abs(float((img - base).mean())) > 1e-3 * float(base.mean())

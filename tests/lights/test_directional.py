"""Delta emitters that are not attached to a shape: the built-in directional light, and a toy
emitter registered from outside the package, both sampled through LightSet's generic path."""
import math

import torch

from mcrender.bsdf import Lambertian
from mcrender.estimators import estimate_direct
from mcrender.lights import DirectionalLight, Emitter, PointLight
from mcrender.registry import EMITTERS, Param
from mcrender.render import render
from mcrender.sampler import Sampler
from mcrender.scene import Scene, Shape, load_scene
from mcrender.scene.shapes import rectangle
from mcrender.scene.transform import scale
from tests.helpers import points_on_plane, shading_points

R = 0.6


def plane_scene(**kw):
    plane = rectangle().transformed(scale([10.0, 10.0, 1.0]).float())
    return Scene([Shape("plane", plane, "d")], {"d": Lambertian(R)}, **kw)


def test_directional_light_gives_the_exact_cosine_law():
    theta = math.radians(35)
    d = [math.sin(theta), 0.0, -math.cos(theta)]  # travelling down and sideways
    scene = plane_scene(point_lights=[DirectionalLight(d, 2.0)])
    sp = shading_points(scene, points_on_plane([0.3, -0.2, 0.0], count=32), torch.tensor([[0.0, 0.0, 1.0]]).expand(32, 3))
    for est in ("light", "mis_power"):
        L = estimate_direct(scene, sp, Sampler(0), est)
        assert torch.allclose(L, torch.full_like(L, R / math.pi * 2.0 * math.cos(theta)), rtol=1e-5), est


PLANE_YAML = """
camera: {fov: 40, width: 8, height: 8, to_world: {look_at: {origin: [0, 0, 3], target: [0, 0, 0]}}}
integrator: {type: direct, estimator: light}
materials: {d: {type: diffuse, reflectance: 0.6}}
shapes: [{name: p, type: rectangle, transform: {scale: [10, 10, 1]}, material: d}]
"""


def test_directional_light_from_yaml_and_xml(tmp_path):
    y = tmp_path / "d.yaml"
    y.write_text(PLANE_YAML + "lights: [{type: directional, direction: [0, 0, -1], irradiance: 2.0}]\n")
    img = render(load_scene(y), spp=1).image
    assert torch.allclose(img, torch.full_like(img, R / math.pi * 2.0), rtol=1e-5)
    x = tmp_path / "d.xml"
    x.write_text("""<scene version="3.0.0"><integrator type="direct"/>
<sensor type="perspective"><float name="fov" value="40"/><transform name="to_world"><lookat origin="0,0,3" target="0,0,0" up="0,1,0"/></transform>
<film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/><rfilter type="box"/></film></sensor>
<shape type="rectangle"><transform name="to_world"><scale value="10"/></transform><bsdf type="diffuse"><rgb name="reflectance" value="0.6"/></bsdf></shape>
<emitter type="directional"><vector name="direction" x="0" y="0" z="-1"/><rgb name="irradiance" value="2"/></emitter>
</scene>""")
    img = render(load_scene(x), {"type": "direct", "estimator": "light"}, spp=1).image
    assert torch.allclose(img, torch.full_like(img, R / math.pi * 2.0), rtol=1e-5)


class TwinPoint(Emitter):
    """A toy research emitter: a point light at `position` of intensity 2 I (not stackable)."""

    name = "twin_point_test"
    is_delta = True
    parameters = (Param("position", "point", (0.0, 0.0, 1.0)), Param("intensity", "rgb", 1.0, 0.0))

    def __init__(self, position, intensity, name="twin"):
        self.id = name
        self.position = torch.as_tensor(position, dtype=torch.float32)
        self.intensity = self.param("intensity").tensor(intensity, name)

    @classmethod
    def from_params(cls, p, id="twin"):
        return cls(p["position"], p["intensity"], id)

    def power_for(self, scene_radius):
        return 8 * math.pi * float(self.intensity.mean())

    def sample_from(self, x):
        d = self.position.to(x) - x
        dist = d.norm(dim=-1)
        wi = d / dist[:, None]
        return dict(wi=wi, weight=2 * self.intensity.to(x) / (dist * dist)[:, None], pdf=torch.ones_like(dist),
                    dist=dist, delta=torch.ones_like(dist, dtype=torch.bool), p=self.position.to(x).expand_as(x))


def test_an_emitter_registered_outside_renders_from_yaml(tmp_path):
    EMITTERS.register(TwinPoint)
    try:
        y = tmp_path / "t.yaml"
        y.write_text(PLANE_YAML + "lights: [{type: twin_point_test, position: [0.2, 0.1, 1.5], intensity: 3.0}]\n")
        a = render(load_scene(y), spp=2, seed=1).image
        ref = plane_scene(point_lights=[PointLight(torch.tensor([0.2, 0.1, 1.5]), torch.full((3,), 6.0))])
        ref.camera = load_scene(y).camera
        b = render(ref, {"type": "direct", "estimator": "light"}, spp=2, seed=1).image
        assert torch.allclose(a, b, rtol=1e-5)
        assert load_scene(y).lights.kinds == ["twin_point_test"]
    finally:
        EMITTERS.unregister("twin_point_test")


def test_point_and_directional_lights_together():
    """A point light beside a directional one (no batched point-light gather then): light
    sampling picks one of the two (pmf 1/2 each) and the mean is the sum of their terms."""
    theta = math.radians(35)
    d = [math.sin(theta), 0.0, -math.cos(theta)]
    I, h = 3.0, 1.5
    scene = plane_scene(point_lights=[DirectionalLight(d, 2.0), PointLight([0.0, 0.0, h], [I, I, I])])
    n = 40000
    x = [0.4, 0.0, 0.0]
    sp = shading_points(scene, points_on_plane(x, count=n), torch.tensor([[0.0, 0.0, 1.0]]).expand(n, 3))
    L = estimate_direct(scene, sp, Sampler(0), "light")[:, 0].double()
    d2 = 0.16 + h * h
    exact = R / math.pi * (2.0 * math.cos(theta) + I * (h / math.sqrt(d2)) / d2)
    assert abs(float(L.mean()) - exact) < 4 * float(L.std()) / math.sqrt(n)

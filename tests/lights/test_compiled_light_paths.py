"""What compiled stages sample and look up without data-dependent sizes (mcrender.fused exports
them): delta lights that do not stack (a spot, a plugin's) each sampled on every lane, and
textured emitters looked up on every lane, keep each lane's own value. Checked against the
grouped eager paths on the same inputs, with `torch.compiler.is_compiling` made true (no build)."""
from __future__ import annotations

import pytest
import torch

from mcrender.scene import load_mitsuba
from mcrender.types import Interaction

SCENE = """<scene version="3.0.0">
  <sensor type="perspective"><float name="fov" value="40"/><transform name="to_world"><lookat origin="0, 1, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film></sensor>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="-90"/><scale value="3"/></transform>
    <bsdf type="diffuse"/></shape>
  <emitter type="spot"><transform name="to_world"><lookat origin="0.3, 2, 0.5" target="0, 0, 0"/></transform>
    <rgb name="intensity" value="5"/><float name="cutoff_angle" value="30"/></emitter>
  <emitter type="spot"><transform name="to_world"><lookat origin="-1, 1.5, 0" target="0, 0, 0"/></transform>
    <rgb name="intensity" value="2, 3, 4"/></emitter>
  <emitter type="point"><point name="position" x="1" y="1" z="1"/><rgb name="intensity" value="3"/></emitter>
  <emitter type="constant"><rgb name="radiance" value="0.2"/></emitter>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><translate y="2"/></transform>
    <emitter type="area"><texture type="checkerboard" name="radiance"><rgb name="color0" value="1, 0.8, 0.5"/>
      <rgb name="color1" value="0.1"/></texture></emitter></shape>
  <shape type="rectangle"><transform name="to_world"><rotate x="1" angle="90"/><scale value="0.3"/><translate x="1" y="1.9"/></transform>
    <emitter type="area"><rgb name="radiance" value="4"/></emitter></shape>
</scene>"""


@pytest.fixture()
def scene(tmp_path):
    p = tmp_path / "lights.xml"
    p.write_text(SCENE)
    return load_mitsuba(p)


def _compiling(monkeypatch, on: bool):
    monkeypatch.setattr(torch.compiler, "is_compiling", lambda: on)


def test_delta_lights_that_do_not_stack_sampled_on_every_lane(monkeypatch, scene):
    lights = scene.lights
    assert not lights._stacked and len(lights.points) == 3   # (two spots and a point light)
    g = torch.Generator().manual_seed(1)
    n = 4000
    p = torch.rand(n, 3, generator=g) * torch.tensor([4.0, 0.0, 4.0]) - torch.tensor([2.0, 0.0, 2.0])
    up = torch.tensor([[0.0, 1.0, 0.0]]).expand(n, 3)
    si = Interaction(p=p, ng=up, ns=up, uv=torch.rand(n, 2, generator=g), t=torch.ones(n),
                     prim=torch.zeros(n, dtype=torch.long), shape=torch.zeros(n, dtype=torch.long),
                     valid=torch.ones(n, dtype=torch.bool), eps=torch.zeros(n))
    u_sel, u = torch.rand(n, generator=g), torch.rand(n, 2, generator=g)
    _compiling(monkeypatch, False)
    grouped = lights.sample_li(si, u_sel, u)
    _compiling(monkeypatch, True)
    masked = lights.sample_li(si, u_sel, u)
    kinds = lights.selector.kind[lights.selector.sample(u_sel, u)[0]]
    assert len(set(kinds.tolist())) == 3   # (every kind chosen by some lanes: triangles, points, env)
    for name in ("wi", "weight", "pdf", "dist", "is_delta", "p", "n"):
        a, b = getattr(grouped, name), getattr(masked, name)
        assert torch.allclose(a.float(), b.float(), rtol=1e-6, atol=1e-7, equal_nan=True), name
    assert (grouped.weight.abs().sum(-1) > 0).float().mean() > 0.5


def test_textured_emitters_looked_up_on_every_lane(monkeypatch, scene):
    lights = scene.lights
    assert any(e.texture is not None for e in lights.area)
    n = 3000
    g = torch.Generator().manual_seed(2)
    em = torch.randint(-1, len(lights.area), (n,), generator=g)
    uv = torch.rand(n, 2, generator=g)
    L = torch.rand(n, 3, generator=g)
    _compiling(monkeypatch, False)
    grouped = lights._textured(L, em, uv)
    _compiling(monkeypatch, True)
    masked = lights._textured(L, em, uv)
    assert torch.equal(grouped, masked) and not torch.equal(grouped, L)

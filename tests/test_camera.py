import math

import pytest
import torch

from mcrender.camera import PerspectiveCamera, look_at, x_fov
from mcrender.errors import ParameterError


def test_look_at_frame_is_mitsubas():
    m = look_at([0, 0, 3.9], [0, 0, 0], [0, 1, 0])
    # Mitsuba: columns left, up, forward. Looking down -z with +y up, left is -x.
    assert torch.allclose(m[:3, 0], torch.tensor([-1.0, 0, 0], dtype=m.dtype))
    assert torch.allclose(m[:3, 2], torch.tensor([0.0, 0, -1], dtype=m.dtype))


def test_ray_directions_and_fov():
    cam = PerspectiveCamera(look_at([0, 0, 5], [0, 0, 0], [0, 1, 0]), 60.0, "x", 40, 20)
    pix = torch.tensor([0, 39, 20 * 40 - 40])
    r = cam.sample_rays(pix, torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]))
    d = r.d / r.d[:, 2:].abs()  # project to z = -1
    t = math.tan(math.radians(30))
    # top-left corner of the image looks left (-x here) and up
    assert torch.allclose(d[0], torch.tensor([-t, t / 2, -1]), atol=1e-5)
    assert torch.allclose(d[1], torch.tensor([t, t / 2, -1]), atol=1e-5)
    assert torch.allclose(d[2], torch.tensor([-t, -t / 2, -1]), atol=1e-5)
    # rays start on the near plane
    assert torch.allclose((r.o[:, 2] - 5) / r.d[:, 2], torch.full((3,), 1e-2) / (-r.d[:, 2]) * -r.d[:, 2] / r.d[:, 2] * -1, atol=1e-6)


def test_fov_axes():
    assert x_fov(40, "x", 200, 100) == 40
    assert math.isclose(math.tan(math.radians(x_fov(40, "y", 200, 100)) / 2),
                        2 * math.tan(math.radians(20)))
    assert x_fov(40, "smaller", 200, 100) == x_fov(40, "y", 200, 100)
    assert x_fov(40, "larger", 200, 100) == 40
    assert x_fov(40, "smaller", 100, 200) == 40
    d = x_fov(40, "diagonal", 300, 400)
    assert math.isclose(math.tan(math.radians(d) / 2), math.tan(math.radians(20)) * 0.6)
    with pytest.raises(ParameterError):
        x_fov(40, "z", 1, 1)
    with pytest.raises(ParameterError):
        x_fov(190, "x", 1, 1)

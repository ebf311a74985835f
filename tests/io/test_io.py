import pytest
import torch

from mcrender.errors import McRenderError
from mcrender.io import read_exr, read_image, tonemap, write_exr, write_png


def test_exr_roundtrip_is_exact_and_keeps_metadata(tmp_path):
    img = torch.rand(7, 5, 3) * 100
    img[0, 0] = torch.tensor([1e-30, 3e38, 0.0])
    meta = {"spp": 64, "seed": 3, "time": 1.25, "integrator": {"type": "path", "max_depth": 8}}
    p = write_exr(tmp_path / "a.exr", img, meta)
    back, m = read_exr(p, with_metadata=True)
    assert back.dtype == torch.float32 and torch.equal(back, img)
    assert m == meta


def test_exr_errors(tmp_path):
    with pytest.raises(McRenderError, match="RGB"):
        write_exr(tmp_path / "b.exr", torch.zeros(4, 4))
    with pytest.raises(McRenderError, match="not found"):
        read_exr(tmp_path / "none.exr")
    (tmp_path / "junk.exr").write_bytes(b"not an exr")
    with pytest.raises(McRenderError, match="junk.exr"):
        read_exr(tmp_path / "junk.exr")


def test_png_preview_and_reference_reading(tmp_path):
    img = torch.tensor([[[0.0, 0.5, 1.0], [2.0, 0.0031308, 0.2]]])
    p = write_png(tmp_path / "a.png", img)
    back = read_image(p)
    assert back.shape == (1, 2, 3)
    # sRGB round trip within 8-bit quantization; values above 1 clip
    assert torch.allclose(back[0, 0], img[0, 0], atol=4e-3)
    assert back[0, 1, 0] == 1.0
    assert torch.allclose(tonemap(torch.tensor([[[0.25, 0.25, 0.25]]]), exposure=2.0), torch.ones(1, 1, 3))
    with pytest.raises(McRenderError):
        write_png(tmp_path / "b.png", torch.zeros(3, 3))
    exr = write_exr(tmp_path / "c.exr", img)
    assert torch.equal(read_image(exr), img)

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


def test_cornell_box_matches_mitsuba_in_expectation(tmp_path):
    mi = _mitsuba()
    text = XML.read_text().replace('name="width" value="256"', 'name="width" value="32"') \
                          .replace('name="height" value="256"', 'name="height" value="32"')
    xml = tmp_path / "cb.xml"
    xml.write_text(text)
    spp = 512
    ours = render(load_mitsuba(xml), spp=spp, seed=11, moments=True)
    ms = mi.load_file(str(xml))
    theirs = np.stack([np.array(mi.render(ms, spp=spp, seed=s))[..., :3] for s in range(4)])
    m_mean = torch.as_tensor(theirs.mean(0), dtype=torch.float64)
    m_var = torch.as_tensor(theirs.var(0, ddof=1) / 4, dtype=torch.float64)
    blk = lambda x: x.reshape(4, 8, 4, 8, 3).mean((1, 3))  # noqa: E731
    z = (blk(ours.image.double()) - blk(m_mean)) / ((blk(ours.variance_of_mean().double()) + blk(m_var)) / 64).sqrt()
    assert z.abs().max() < 4.0, z
    rel = (ours.image.double().mean((0, 1)) - m_mean.mean((0, 1))) / m_mean.mean((0, 1))
    assert rel.abs().max() < 0.01, rel

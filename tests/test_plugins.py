"""Plugins registered from outside the package (configs/plugins/user_plugins.py: a BSDF, a
heuristic and a preset) are usable from a YAML scene, a study config and the CLI, and pass the
same contract tests as the built-in ones."""
import math
from pathlib import Path

import pytest
import torch

from mcrender import registry
from mcrender.render import render
from mcrender.scene import load_scene
from mcrender.study import run_study
from tests.zygote import run_cli

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "configs" / "plugins" / "user_plugins.py"
SCENE = ROOT / "configs" / "scenes" / "plane_user_plugins.yaml"
PLAIN = ROOT / "configs" / "scenes" / "plane_rect_light.yaml"


@pytest.fixture
def user_plugins():
    """Load the user file for one test, then forget it (other tests see the built-ins only)."""
    yield
    registry.BSDFS.unregister("diffuse_uniform")
    registry.HEURISTICS.unregister("sqrt")
    registry.PRESETS.unregister("mis_sqrt")
    registry._loaded_files.pop(str(PLUGIN.resolve()), None)


def _overall(res):
    """Image mean and its standard error over pixels' samples (independent pixels)."""
    var = res.variance_of_mean().double()
    return float(res.image.double().mean()), float(var.sum().sqrt()) / res.image.numel()


def test_user_bsdf_and_heuristic_render_the_same_expectation(user_plugins):
    ours = load_scene(SCENE)  # registers the plugins through `plugins:`
    assert type(ours.bsdfs["plane"]).__name__ == "UniformDiffuse"
    a = render(ours, {"type": "direct", "estimator": "mis_sqrt"}, spp=64, seed=1, moments=True)
    b = render(load_scene(PLAIN), {"type": "direct", "estimator": "mis_power"}, spp=64, seed=2, moments=True)
    (ma, sa), (mb, sb) = _overall(a), _overall(b)
    z = (ma - mb) / math.hypot(sa, sb)
    assert abs(z) < 4.0, (ma, mb, z)
    assert not torch.equal(a.image, b.image)


def test_user_bsdf_passes_the_registry_contract(user_plugins):
    from tests.bsdf import test_contract as C
    registry.load_plugins([PLUGIN])
    cases = [s for i, s in C.registry_cases() if s["type"] == "diffuse_uniform"]
    assert cases
    for spec in cases:
        C.test_weight_eval_pdf_and_reciprocity(spec)
        C.test_energy_and_albedo(spec, 45.0)
        for deg in (0.0, 60.0):
            C.test_sample_matches_pdf_chi2(spec, deg)


def test_user_heuristic_weights_sum_to_one(user_plugins):
    from mcrender.estimators import mis_weights
    from tests.estimators.test_heuristics import random_q
    registry.load_plugins([PLUGIN])
    q = random_q(k=3)
    w = mis_weights(q, "sqrt")
    some = (q > 0).any(-1)
    assert torch.isfinite(w).all() and torch.allclose(w.sum(-1)[some], torch.ones(int(some.sum())), atol=1e-5)
    assert torch.allclose(mis_weights(torch.tensor([[1.0, 4.0]]), "sqrt"), torch.tensor([[1 / 3, 2 / 3]]))


def test_user_plugins_in_a_study(user_plugins, tmp_path):
    cfg = tmp_path / "study.yaml"
    cfg.write_text(f"""
name: user_mini
plugins: [{PLUGIN}]
scene: {SCENE}
resolution: [12, 12]
reference: {{spp: 256, integrator: {{type: direct, estimator: mis_power}}, cache_dir: {tmp_path / 'refs'}}}
seeds: 2
spp: [4]
metrics: [mse]
settings:
  - {{label: sqrt, integrator: {{type: direct, estimator: mis_sqrt}}}}
  - {{label: sqrt_area, integrator: {{type: direct, estimator: {{preset: mis, heuristic: sqrt, light: area}}}}}}
out: {tmp_path / 'out'}
""")
    rows = run_study(cfg, log=lambda *a: None)
    assert [r["label"] for r in rows] == ["sqrt", "sqrt_area"]
    assert all(r["mse"] > 0 and math.isfinite(r["mse"]) for r in rows)


def test_user_plugins_on_the_command_line(tmp_path):
    out = tmp_path / "u.exr"
    r = run_cli(["render", str(PLAIN), "--plugin", str(PLUGIN),
                        "--estimator", "mis_sqrt", "--spp", "2", "--out", str(out)], cwd=ROOT)
    assert r.returncode == 0, r.stderr
    r = run_cli(["plugins", "--plugin", str(PLUGIN)], cwd=ROOT)
    assert r.returncode == 0 and "diffuse_uniform" in r.stdout and "sqrt" in r.stdout, r.stderr
    # every registry is filled in a fresh process: the listing names a built-in of each kind
    for name in ("roughplastic", "envmap", "sphere", "sobol", "gaussian", "bitmap", "checkerboard"):
        assert f"\n{name}:" in r.stdout, name
    r = run_cli(["render", str(PLAIN), "--estimator", "mis_sqrt"], cwd=ROOT)
    assert r.returncode == 2 and "mis_sqrt" in r.stderr and len(r.stderr.strip().splitlines()) == 1

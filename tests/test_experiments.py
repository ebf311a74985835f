"""Studies, references with checkpoints, the 1D MIS example, and `mcrender evaluate`."""
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mcrender.errors import ConfigError
from mcrender.reference import render_reference
from mcrender.scene import load_scene
from mcrender.study import load_config, run_study
from tests.zygote import run_cli, run_python

ROOT = Path(__file__).resolve().parents[1]
PLANE = ROOT / "configs" / "scenes" / "plane_rect_light.yaml"
sys.path.insert(0, str(ROOT / "experiments"))


def mini_config(tmp_path, **kw):
    cfg = f"""
name: mini
scene: {PLANE}
resolution: [16, 16]
reference: {{spp: 1024, integrator: {{type: direct, estimator: mis_power}}, cache_dir: {tmp_path / 'refs'}}}
seeds: 3
spp: [4, 64]
metrics: [mse, relmse, psnr, ssim]
regions: {{centre: [4, 12, 4, 12]}}
settings:
  - {{label: light, integrator: {{type: direct, estimator: light}}}}
  - {{label: bsdf, integrator: {{type: direct, estimator: bsdf}}}}
out: {tmp_path / 'out'}
"""
    p = tmp_path / "mini.yaml"
    p.write_text(cfg)
    return p


def test_miniature_study_end_to_end(tmp_path):
    rows = run_study(mini_config(tmp_path), log=lambda *a: None)
    out = tmp_path / "out"
    for f in ("results.csv", "results.json", "error_vs_time.png", "error_vs_spp.png", "efficiency.png", "grid.png"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    data = json.loads((out / "results.json").read_text())
    assert len(data["rows"]) == 4 and data["reference"]["spp"] == 1024
    for lab in ("light", "bsdf"):
        lo, hi = [r for r in rows if r["label"] == lab]
        # unbiased: MSE ~ 1/spp (16x the samples); the reference's own noise adds a floor
        ratio = lo["mse"] / hi["mse"]
        assert 6 < ratio < 30, (lab, ratio)
        assert hi["psnr"] > lo["psnr"] and "mse[centre]" in hi and hi["mse_std"] >= 0
    light64 = [r for r in rows if r["label"] == "light"][1]
    bsdf64 = [r for r in rows if r["label"] == "bsdf"][1]
    assert light64["mse"] < bsdf64["mse"]  # a diffuse plane under a small light


def test_study_config_errors(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("scene: x.yaml\nsettings: [{label: a, integrator: {type: path}}]\n")
    with pytest.raises(ConfigError, match="exactly one of 'spp'"):
        load_config(p)
    p.write_text("scene: x.yaml\nspp: [1]\nsettings: [{label: a, integrator: {type: magic}}]\n")
    with pytest.raises(ConfigError, match=r"settings\[0\].integrator"):
        load_config(p)
    p.write_text("scene: x.yaml\nspp: [1]\nsetings: []\n")
    with pytest.raises(ConfigError, match="setings"):
        load_config(p)


@pytest.mark.parametrize("name", ["cornell_estimators", "veach_mis", "drt_vs_pt", "rr_rules", "user_plugins"])
def test_shipped_study_configs_are_valid(name):
    cfg = load_config(ROOT / "configs" / "studies" / f"{name}.yaml")
    assert (cfg["_path"].parent / cfg["scene"]).is_file()


def test_reference_interrupted_and_resumed_equals_one_go(tmp_path):
    scene = load_scene(PLANE)
    scene.camera.width = scene.camera.height = 12
    scene.camera.__post_init__()
    integ = {"type": "direct", "estimator": "mis_power"}
    kw = dict(spp=16, integrator=integ, chunk_size=300, log=lambda *a: None)
    one, var1, m1 = render_reference(scene, PLANE, cache_dir=tmp_path / "a", **kw)
    part, _, st = render_reference(scene, PLANE, cache_dir=tmp_path / "b", max_chunks=3, **kw)
    assert part is None and st["next_chunk"] == 3 and st["chunks"] > 3
    part, _, st = render_reference(scene, PLANE, cache_dir=tmp_path / "b", max_chunks=2, **kw)
    assert part is None and st["next_chunk"] == 5
    two, var2, m2 = render_reference(scene, PLANE, cache_dir=tmp_path / "b", **kw)
    assert torch.equal(one, two) and torch.equal(var1, var2)
    assert m1["key"] == m2["key"] and m2["spp"] == 16 and "seconds" in m2 and "code_version" in m2
    # cached: a second call renders nothing
    three, _, _ = render_reference(scene, PLANE, cache_dir=tmp_path / "b", max_chunks=0, **kw)
    assert torch.equal(three, one)
    # distinct settings give distinct cache keys
    _, _, m4 = render_reference(scene, PLANE, cache_dir=tmp_path / "b", max_chunks=0,
                                **{**kw, "spp": 8})
    assert m4["key"] != m1["key"]


def test_mis_1d_exact_vs_empirical_and_balance_beats_mean():
    import mis_1d
    Pf, Pg = mis_1d.Tabulated(mis_1d.f), mis_1d.Tabulated(mis_1d.g)
    I, ex = mis_1d.exact(Pf, Pg)
    rng = np.random.default_rng(1)
    n = 400_000
    for k in mis_1d.ESTIMATORS:
        e = mis_1d.estimates(k, Pf, Pg, n, rng)
        s2 = e.var()
        m4 = ((e - e.mean()) ** 4).mean()
        se_var = math.sqrt(max(m4 - s2 ** 2, 0) / n)
        assert abs(s2 - ex[k]) < 5 * se_var, (k, s2, ex[k], se_var)
        assert abs(e.mean() - I) < 5 * math.sqrt(s2 / n)
    assert ex["balance"] < ex["arithmetic mean"] / 5
    assert ex["balance"] <= min(ex["f only"], ex["g only"]) * 1.5


def test_evaluate_cli(tmp_path):
    from mcrender.io import write_exr
    ref = torch.rand(16, 16, 3)
    write_exr(tmp_path / "ref.exr", ref)
    (tmp_path / "runs").mkdir()
    write_exr(tmp_path / "runs" / "a.exr", ref + 0.01)
    write_exr(tmp_path / "runs" / "b.exr", ref * 1.2)
    r = run_cli(["evaluate", str(tmp_path / "runs" / "a.exr"),
                        str(tmp_path / "ref.exr")], cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "psnr" in r.stdout and "ssim" in r.stdout
    mse_value = float(r.stdout.splitlines()[1].split()[1])
    assert abs(mse_value - 1e-4) < 1e-6  # MSE of a +0.01 offset
    r = run_cli(["evaluate", str(tmp_path / "runs"), str(tmp_path / "ref.exr"),
                        "--metrics", "mse,relmse", "--csv", str(tmp_path / "t.csv")], cwd=ROOT)
    assert r.returncode == 0 and r.stdout.count(".exr") == 2 and (tmp_path / "t.csv").is_file()
    bad = run_cli(["evaluate", str(tmp_path / "runs" / "a.exr"),
                          str(tmp_path / "none.exr")], cwd=ROOT)
    assert bad.returncode != 0 and "not found" in bad.stderr


def test_reference_cli_renders_then_reuses_its_cache(tmp_path):
    args = [sys.executable, "-m", "mcrender", "reference", str(PLANE), "--spp", "8", "--resolution", "8", "8",
            "--cache-dir", str(tmp_path / "cache"), "--out", str(tmp_path / "ref.exr")]
    r = run_python(args[1:], cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "reference written" in r.stdout and (tmp_path / "ref.exr").is_file()
    r = run_python(args[1:], cwd=ROOT)
    assert r.returncode == 0 and "reference cached" in r.stdout
    r = run_cli(["evaluate", str(tmp_path / "ref.exr"), str(tmp_path / "ref.exr"),
                        "--metrics", "mse,relmse"], cwd=ROOT)
    assert r.returncode == 0 and " 0 " in r.stdout.replace("\n", " ")

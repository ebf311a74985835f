"""The user's journey on the command line: every mistake is one line with exit code 2 before
any work, Ctrl-C keeps the finished work (exit 130), outputs say what was actually done."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from mcrender.io import read_exr, write_exr
from tests.zygote import run_cli

ROOT = Path(__file__).resolve().parents[1]
PLANE = str(ROOT / "configs" / "scenes" / "plane_rect_light.yaml")


def run(*args, **kw):
    return run_cli(args, cwd=ROOT, **kw)


def one_line_error(r, *words):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.mark.parametrize("args,words", [
    (["render", PLANE, "--spp", "0"], ["--spp", ">= 1"]),
    (["render", PLANE, "--spp", "-4"], ["--spp"]),
    (["render", PLANE, "--chunk-size", "0"], ["--chunk-size"]),
    (["render", PLANE, "--device", "gpu"], ["--device", "gpu"]),
    (["render", PLANE, "--estimator", '{"preset": "mis", "n_light": }'], ["--estimator", "JSON"]),
    (["render", PLANE, "--estimator", "nonsense"], ["nonsense"]),
    (["render", PLANE, "--out", "x.jpg"], ["--out", ".jpg"]),
    (["render", PLANE, "--resolution", "0", "8"], ["--resolution"]),
    (["render", PLANE, "--param", "novalue"], ["--param"]),
    (["evaluate", "a.exr", "b.exr", "--metrics", "mse,median"], ["--metrics", "median"]),
    (["study", str(ROOT / "configs" / "studies" / "veach_mis.yaml"), "--seeds", "0"], ["--seeds"]),
])
def test_bad_values_are_one_line_errors(args, words):
    one_line_error(run(*args), *words)


def test_cuda_without_cuda_is_a_one_line_error():
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    one_line_error(run("render", PLANE, "--device", "cuda", "--spp", "1"), "--device", "CUDA")


def test_reference_spp_zero_caches_nothing(tmp_path):
    for spp in ("0", "-4"):
        one_line_error(run("reference", PLANE, "--spp", spp, "--cache-dir", str(tmp_path / "c")), "--spp")
    assert not (tmp_path / "c").exists()
    from mcrender.errors import ConfigError
    from mcrender.reference import render_reference
    from mcrender.scene import load_scene
    with pytest.raises(ConfigError, match="spp"):
        render_reference(load_scene(PLANE), Path(PLANE), 0, cache_dir=tmp_path / "d")
    assert not (tmp_path / "d").exists()


def test_unwritable_outputs_are_refused_before_rendering(tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    t = time.perf_counter()
    one_line_error(run("render", PLANE, "--spp", "4096", "--out", str(blocker / "img.exr")), "--out")
    one_line_error(run("reference", PLANE, "--spp", "4096", "--out", str(blocker / "r.exr"),
                       "--cache-dir", str(tmp_path / "c")), "--out")
    write_exr(tmp_path / "a.exr", torch.ones(4, 4, 3))
    one_line_error(run("evaluate", str(tmp_path / "a.exr"), str(tmp_path / "a.exr"), "--csv", str(blocker / "t.csv")),
                   "--csv")
    assert time.perf_counter() - t < 60 and not (tmp_path / "c").exists()


def test_out_extension_decides_what_is_written(tmp_path):
    exr, png = tmp_path / "x.exr", tmp_path / "x.png"
    write_exr(exr, torch.full((4, 4, 3), 7.0))
    r = run("render", PLANE, "--spp", "2", "--resolution", "8", "8", "--out", str(png))
    assert r.returncode == 0, r.stderr
    assert png.is_file() and torch.equal(read_exr(exr), torch.full((4, 4, 3), 7.0))  # EXR untouched
    r = run("render", PLANE, "--spp", "2", "--resolution", "8", "6", "--integrator", "direct", "--out", str(exr))
    assert r.returncode == 0 and png.is_file(), r.stderr
    img, meta = read_exr(exr, with_metadata=True)
    assert img.shape == (6, 8, 3) and meta["spp"] == 2 and meta["spp_requested"] == 2
    assert meta["device"] == "cpu" and meta["mcrender_version"] and meta["seed"] == 0 and "discarded" in meta
    assert "at 2 spp" in r.stdout


def test_version():
    r = run("--version")
    assert r.returncode == 0 and r.stdout.startswith("mcrender ")


def _interrupt(args, wait_for, timeout=120):
    # (eager: a large render would otherwise compile its stages first, mcrender.fused)
    p = subprocess.Popen([sys.executable, "-m", "mcrender", *args], cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env={**os.environ, "MCRENDER_COMPILE": "0"})
    t0 = time.time()
    while not wait_for() and time.time() - t0 < timeout:
        time.sleep(0.2)
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=timeout)
    return p.returncode, out, err


def test_ctrl_c_during_reference_keeps_the_checkpoint_and_says_how_to_resume(tmp_path):
    cache = tmp_path / "refs"
    args = ["reference", PLANE, "--spp", "100000", "--chunk-size", "4096", "--cache-dir", str(cache)]
    code, out, err = _interrupt(args, lambda: any(cache.glob("*/state.pt")))
    assert code == 130, (code, err)
    assert "run the same command again to resume" in err and "Traceback" not in err
    assert any(cache.glob("*/state.pt"))


def test_ctrl_c_during_render_writes_the_finished_samples(tmp_path):
    out_exr = tmp_path / "r.exr"
    args = ["render", PLANE, "--spp", "100000", "--chunk-size", "4096", "--out", str(out_exr)]
    # the first chunk has been rendered once the process has been running a few seconds (more
    # than its import and first chunk take on a loaded 2-core machine, parallel tests beside it)
    t0 = time.time()
    code, out, err = _interrupt(args, lambda: time.time() - t0 > 8)
    assert code == 130, (code, out, err)
    assert "Traceback" not in err and "interrupted" in err
    img, meta = read_exr(out_exr, with_metadata=True)
    assert meta["interrupted"] and 0 < meta["spp"] < meta["spp_requested"] == 100000
    assert f"at {meta['spp']:g} spp" in out


def test_evaluate_warns_about_mixed_kinds_grey_exrs_and_names_nan_files(tmp_path):
    import numpy as np
    import OpenEXR
    ref = tmp_path / "ref.exr"
    write_exr(ref, torch.rand(16, 16, 3))
    from mcrender.io import write_png
    write_png(tmp_path / "t.png", torch.rand(16, 16, 3))
    r = run("evaluate", str(tmp_path / "t.png"), str(ref))
    assert r.returncode == 0 and "not meaningful" in r.stderr and "psnr and ssim on sRGB" in r.stdout
    with OpenEXR.File({"type": OpenEXR.scanlineimage}, {"Y": np.ones((16, 16), np.float32)}) as f:
        f.write(str(tmp_path / "grey.exr"))
    r = run("evaluate", str(tmp_path / "grey.exr"), str(ref))
    assert r.returncode == 0 and "1-channel" in r.stderr
    bad = torch.rand(16, 16, 3)
    bad[0, 0, 0] = float("nan")
    write_exr(tmp_path / "nan.exr", bad)
    one_line_error(run("evaluate", str(tmp_path / "nan.exr"), str(ref)), "nan.exr", "NaN")


def test_study_overrides_and_a_copied_config(tmp_path):
    import shutil
    cfg = tmp_path / "copied.yaml"
    shutil.copy(ROOT / "configs" / "studies" / "veach_mis.yaml", cfg)
    # a copied config: its relative scene path no longer exists next to it; the error says where it looked
    one_line_error(run("study", str(cfg), "--spp", "1", "--seeds", "1"), "tried")
    text = cfg.read_text().replace("../scenes/veach_mis.yaml", str(ROOT / "configs" / "scenes" / "veach_mis.yaml"))
    cfg.write_text(text)
    r = run("study", str(cfg), "--spp", "1", "2", "--seeds", "1", "--resolution", "16", "16", "--reference-spp", "4",
            "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    import json
    rows = json.loads((tmp_path / "o" / "results.json").read_text())["rows"]
    assert {r["spp"] for r in rows} == {1, 2} and all(r["seeds"] == 1 for r in rows)
    assert all(r["rays_per_sample"] == r["rays_per_sample"] for r in rows)  # not NaN for `direct`

"""References and studies over several processes (torchrun, gloo on the CPU): the same bits as
one process, resumable with any number of processes, a failed cell reported and kept apart."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from mcrender.io import read_exr

ROOT = Path(__file__).resolve().parents[1]
PLANE = str(ROOT / "configs" / "scenes" / "plane_rect_light.yaml")
REF = ["reference", PLANE, "--resolution", "12", "12", "--chunk-size", "300"]
TORCHRUN = shutil.which("torchrun")
needs_torchrun = pytest.mark.skipif(TORCHRUN is None or not torch.distributed.is_available(),
                                    reason="torchrun / torch.distributed not available")


def mcrender(*args, nproc=1, cwd=None, **kw):
    cmd = ([TORCHRUN, "--standalone", f"--nproc_per_node={nproc}", "-m", "mcrender"] if nproc > 1
           else [sys.executable, "-m", "mcrender"])
    return subprocess.run(cmd + list(args), capture_output=True, text=True, cwd=cwd, timeout=300, **kw)


def ref_of(folder):
    (d,) = [p for p in Path(folder).iterdir() if (p / "reference.json").is_file()]
    return read_exr(d / "reference.exr"), read_exr(d / "variance.exr"), json.loads((d / "reference.json").read_text())


@needs_torchrun
def test_two_processes_render_the_same_reference_bit_for_bit(tmp_path):
    r2 = mcrender(*REF, "--spp", "32", "--cache-dir", str(tmp_path / "two"), nproc=2)
    assert r2.returncode == 0, r2.stderr
    r1 = mcrender(*REF, "--spp", "32", "--cache-dir", str(tmp_path / "one"))
    assert r1.returncode == 0, r1.stderr
    (a, va, ma), (b, vb, mb) = ref_of(tmp_path / "two"), ref_of(tmp_path / "one")
    assert torch.equal(a, b) and torch.equal(va, vb)
    assert ma["world_size"] == 2 and mb["world_size"] == 1
    chunks = ma["chunks_by_rank"]
    # 12 × 12 × 32 samples in chunks of 300: 16 chunks, each rendered by exactly one rank
    assert set(chunks) == {"0", "1"} and sorted(chunks["0"] + chunks["1"]) == list(range(16))
    assert "2 processes" in r2.stdout and r2.stdout.count("reference ") == 2  # rank 0 alone reports


@needs_torchrun
@pytest.mark.skipif(shutil.which("pkill") is None, reason="needs pkill")
def test_killed_two_process_reference_resumes_with_one_process(tmp_path):
    cache = tmp_path / "c"
    args = ["reference", PLANE, "--resolution", "16", "16", "--spp", "3000", "--chunk-size", "4000",
            "--cache-dir", str(cache)]
    p = subprocess.Popen([TORCHRUN, "--standalone", "--nproc_per_node=2", "-m", "mcrender", *args],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    t0 = time.time()
    while time.time() - t0 < 120 and not any(cache.glob("*/state.pt")):
        time.sleep(0.2)
    # a crash, no clean-up at all: torchrun's workers run in sessions of their own, so every
    # process of this job is found by its unique cache path
    subprocess.run(["pkill", "-KILL", "-f", str(cache)])
    os.killpg(p.pid, signal.SIGKILL) if p.poll() is None else None
    p.communicate()
    (d,) = list(cache.iterdir())
    assert (d / "state.pt").is_file() and not (d / "reference.json").exists()
    r = mcrender(*args)  # one process finishes what is missing
    assert r.returncode == 0, r.stderr
    whole = mcrender(*args[:-1], str(tmp_path / "whole"))
    assert whole.returncode == 0, whole.stderr
    (a, va, ma), (b, vb, _) = ref_of(cache), ref_of(tmp_path / "whole")
    assert torch.equal(a, b) and torch.equal(va, vb)
    assert "1" in ma["chunks_by_rank"] and ma["chunks_by_rank"]["1"]  # rank 1's chunks were not redone


def mini_study(tmp_path, extra_settings=""):
    cfg = tmp_path / "study.yaml"
    cfg.write_text(f"""
name: mini
scene: {PLANE}
resolution: [16, 16]
reference: {{spp: 64, integrator: {{type: direct, estimator: mis_power}}, cache_dir: {tmp_path / 'refs'}}}
seeds: 2
spp: [2, 4]
metrics: [mse, relmse, psnr]
settings:
  - {{label: light, integrator: {{type: direct, estimator: light}}}}
  - {{label: bsdf, integrator: {{type: direct, estimator: bsdf}}}}
  - {{label: mis, integrator: {{type: direct, estimator: mis_balance}}}}
{extra_settings}
""")
    return cfg


COLUMNS = ("label", "spp", "mse", "relmse", "psnr", "mse_std", "invalid", "discarded")


@needs_torchrun
def test_two_process_study_gives_the_same_table(tmp_path):
    cfg = mini_study(tmp_path)
    r2 = mcrender("study", str(cfg), "--out", str(tmp_path / "two"), nproc=2)
    assert r2.returncode == 0, r2.stderr
    r1 = mcrender("study", str(cfg), "--out", str(tmp_path / "one"))
    assert r1.returncode == 0, r1.stderr
    rows = [json.loads((tmp_path / o / "results.json").read_text())["rows"] for o in ("two", "one")]
    assert [[r[c] for c in COLUMNS] for r in rows[0]] == [[r[c] for c in COLUMNS] for r in rows[1]]
    assert (tmp_path / "two" / "grid.png").is_file() and not list((tmp_path / "two" / "cells").glob("*.pt"))


FAILING = '''
import os
from mcrender.integrators.direct import DirectIntegrator
from mcrender.registry import INTEGRATORS

@INTEGRATORS.register
class Flaky(DirectIntegrator):
    """Fails while MCRENDER_TEST_FAIL is set (a cell that crashes)."""
    name = "flaky_test"

    def Li(self, scene, rays, sampler, stats=None):
        if os.environ.get("MCRENDER_TEST_FAIL"):
            raise RuntimeError("deliberate failure")
        return super().Li(scene, rays, sampler, stats)
'''


def test_failed_cell_is_reported_and_a_rerun_does_only_what_is_missing(tmp_path):
    (tmp_path / "flaky.py").write_text(FAILING)
    cfg = mini_study(tmp_path, "  - {label: flaky, integrator: {type: flaky_test}}\nplugins: [flaky.py]")
    out = tmp_path / "o"
    r = mcrender("study", str(cfg), "--out", str(out), env={**os.environ, "MCRENDER_TEST_FAIL": "1"})
    assert r.returncode == 2 and "rank 0 failed on cell flaky spp 2: RuntimeError: deliberate failure" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    kept = sorted(p.name for p in (out / "cells").glob("*.pt"))
    assert len(kept) == 6  # the other six cells
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert {x["label"] for x in rows} == {"light", "bsdf", "mis"}
    stamp = {p: p.stat().st_mtime_ns for p in (out / "cells").glob("*.pt")}
    r = mcrender("study", str(cfg), "--out", str(out))
    assert r.returncode == 0, r.stderr
    cell_lines = [line for line in r.stdout.splitlines() if line.startswith("  ") and " spp " in line]
    assert [line.split()[0] for line in cell_lines] == ["flaky", "flaky"]  # only the missing cells ran
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [x["label"] for x in rows] == ["light"] * 2 + ["bsdf"] * 2 + ["mis"] * 2 + ["flaky"] * 2
    assert all(p.stat().st_mtime_ns == t for p, t in stamp.items() if p.exists())

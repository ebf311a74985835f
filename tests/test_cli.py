from pathlib import Path

from mcrender.io import read_exr
from tests.zygote import run_cli

ROOT = Path(__file__).resolve().parents[1]
TINY = """
camera: {fov: 40, width: 6, height: 4, to_world: {look_at: {origin: [0, 0, 3], target: [0, 0, 0]}}}
integrator: {type: path, max_depth: 3}
spp: 2
materials: {m: {type: diffuse, reflectance: 0.5}}
shapes:
  - {name: a, type: rectangle, material: m}
  - {name: l, type: rectangle, material: m, flip_normals: true, transform: [{scale: 0.3}, {translate: [0, 0, 1]}], emitter: {radiance: 5}}
lights: [{type: constant, radiance: 0.1}]
"""


def run(*args):
    return run_cli(args, cwd=ROOT)


def test_cli_render_writes_exr_and_png(tmp_path):
    scene = tmp_path / "tiny.yaml"
    scene.write_text(TINY)
    out = tmp_path / "out" / "img.exr"
    r = run("render", str(scene), "--spp", "3", "--seed", "4", "--estimator", "mis_balance", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "samples/s" in r.stdout and str(out) in r.stdout
    img, meta = read_exr(out, with_metadata=True)
    assert img.shape == (4, 6, 3) and meta["spp"] == 3 and meta["seed"] == 4
    assert out.with_suffix(".png").is_file()
    r = run("info", str(scene))
    assert r.returncode == 0 and "triangles" in r.stdout and "intersector" in r.stdout


def test_cli_render_keeps_the_variance_sums_only_for_exr(tmp_path, monkeypatch):
    """A .png keeps the image alone: its render takes no sums of squares (nothing else changes);
    an .exr's render takes them for its variance layers."""
    from mcrender import render as render_module
    from mcrender.cli import main
    scene = tmp_path / "tiny.yaml"
    scene.write_text(TINY)
    seen, orig = [], render_module.render

    def spy(*a, **k):
        seen.append(k["moments"])
        return orig(*a, **k)

    monkeypatch.setattr(render_module, "render", spy)
    assert main(["render", str(scene), "--spp", "2", "--out", str(tmp_path / "a.png")]) == 0
    assert main(["render", str(scene), "--spp", "2", "--out", str(tmp_path / "b.exr")]) == 0
    assert seen == [False, True]
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()
    assert read_exr(tmp_path / "b.exr", with_metadata=True)[1]["layers"]


def test_cli_bad_input_exits_nonzero_with_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(TINY.replace("fov: 40", "fov: -1"))
    r = run("render", str(bad))
    assert r.returncode != 0
    assert r.stderr.strip().count("\n") == 0 and "bad.yaml" in r.stderr
    r = run("render", str(tmp_path / "missing.yaml"))
    assert r.returncode != 0 and "not found" in r.stderr
    r = run("render", "--help")
    assert r.returncode == 0 and "--estimator" in r.stdout and "--max-depth" in r.stdout

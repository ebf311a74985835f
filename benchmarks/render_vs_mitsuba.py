"""mcrender against Mitsuba 3 on the same XML scenes: whole processes, steady-state throughput,
error against one reference, and the time ratio at equal error.

    DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM-19.so \\
        python benchmarks/render_vs_mitsuba.py [--cases cornell,veach_light,veach_bsdf,veach_mis]
            [--spp 64] [--reps 2] [--compile 0,1[,jit]] [--variants plain|all|NAMES] [--moments 1[,0]]

Cases: the shared Cornell box (path, max_depth 8, 256x256) and tests/data/veach_mis.xml at
384x256 with Mitsuba's `direct` integrator as light sampling only (emitter_samples 1,
bsdf_samples 0), BSDF sampling only (0, 1) and MIS (1, 1).

Each run is a fresh process (`--worker`): import, load, a first render (for mcrender with
MCRENDER_COMPILE as given: for 1, loading the fused stages' ahead-of-time packages, which an
untimed warm-up process per case builds first (its build time is reported as warmup_build_s);
for jit, torch.compile's re-trace; for Mitsuba: its LLVM JIT), then a second render of the same
size (steady state). mcrender and Mitsuba runs alternate, so
machine noise hits both alike. Whole-process time is the wall clock of the process. The error
is the MSE of the steady-state image against one reference (Mitsuba at --ref-spp, cached under
outputs/bench/); "equal-error ratio" = (t_mc MSE_mc) / (t_mi MSE_mi), the ratio of the times
both need for the same MSE (MSE ∝ 1/time for unbiased estimators). `--moments` 1 renders
with `render`'s default, the film's variance sums too (RenderResult.variance_of_mean, which
Mitsuba's render does not give); 0 the image alone, as `mcrender render out.png` does; both
(`1,0`) alternate as further rows, "(image only)". Mitsuba is optional
(pip install mitsuba; its LLVM variant needs libLLVM 19, else scalar_rgb runs, much slower).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "outputs" / "bench"
CORNELL = ROOT / "tests" / "data" / "cornell_box.xml"  # (the shared Cornell box, same file)
VEACH = ROOT / "tests" / "data" / "veach_mis.xml"
DIRECT = '<integrator type="direct"><integer name="emitter_samples" value="{}"/>' \
         '<integer name="bsdf_samples" value="{}"/></integrator>'
CASES = {  # name: (xml, integrator replacement or None, xml parameters)
    "cornell": (CORNELL, None, {}),
    "veach_light": (VEACH, DIRECT.format(1, 0), {"res_x": "384", "res_y": "256"}),
    "veach_bsdf": (VEACH, DIRECT.format(0, 1), {"res_x": "384", "res_y": "256"}),
    "veach_mis": (VEACH, DIRECT.format(1, 1), {"res_x": "384", "res_y": "256"}),
}


def scene_file(case: str) -> Path:
    """The case's XML (written next to a copy of its meshes when the integrator is replaced)."""
    xml, integ, _ = CASES[case]
    if integ is None:
        return xml
    d = OUT / "scenes"
    d.mkdir(parents=True, exist_ok=True)
    if (xml.parent / "veach").is_dir() and not (d / "veach").exists():
        shutil.copytree(xml.parent / "veach", d / "veach")
    text = re.sub(r"<integrator.*?</integrator>", integ, xml.read_text(), count=1, flags=re.S)
    out = d / f"{case}.xml"
    out.write_text(text)
    return out


# ------------------------------------------------------------------------------------------
# worker: one process, one renderer
# ------------------------------------------------------------------------------------------
def worker(a):
    t_start = time.perf_counter()
    params = CASES[a.case][2]
    path = str(scene_file(a.case))
    if a.renderer == "mcrender":
        # mcrender first, as `mcrender render` and any program that starts from mcrender: torch's
        # import then runs with the cyclic collector paused (mcrender.collector), 0.2-0.35 s
        # sooner than torch imported first (measured alternated, 2-core AMD EPYC)
        from mcrender.render import render
        from mcrender.scene import load_mitsuba

        # isort: split
        import torch
        scene = load_mitsuba(path, params=params)
        t0 = time.perf_counter()
        r1 = render(scene, spp=a.spp, seed=a.seed, progress=False, moments=a.moments != "0")
        t1 = time.perf_counter()
        r2 = render(scene, spp=a.spp, seed=a.seed + 1, progress=False, moments=a.moments != "0")
        t2 = time.perf_counter()
        img = r2.image.numpy()
        info = {"compile": r1.compile, "threads": torch.get_num_threads(), "backend": scene.intersector.name}
    else:
        import mitsuba as mi
        for v in ("llvm_ad_rgb", "scalar_rgb"):
            try:
                mi.set_variant(v)
                break
            except Exception:
                continue
        scene = mi.load_file(path, **params)
        t0 = time.perf_counter()
        np.array(mi.render(scene, spp=a.spp, seed=a.seed))
        t1 = time.perf_counter()
        img = np.array(mi.render(scene, spp=a.spp, seed=a.seed + 1))[..., :3]
        t2 = time.perf_counter()
        info = {"variant": mi.variant(), "version": mi.__version__}
    np.save(a.image, img.astype(np.float32))
    print(json.dumps({"first_s": t1 - t0, "steady_s": t2 - t1, "startup_s": t0 - t_start,
                      "pixels": int(img.shape[0] * img.shape[1]), **info}))


def run_worker(renderer: str, case: str, spp: int, image: Path, env=None, seed: int = 1, moments: str = "1") -> dict:
    cmd = [sys.executable, __file__, "--worker", "--renderer", renderer, "--case", case, "--spp", str(spp),
           "--image", str(image), "--seed", str(seed), "--moments", moments]
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})})
    wall = time.perf_counter() - t
    if p.returncode:
        raise RuntimeError(f"{renderer} {case} failed:\n{p.stderr[-3000:]}")
    out = json.loads(p.stdout.strip().splitlines()[-1])
    out["process_s"] = wall
    return out


def mitsuba_available() -> bool:
    try:
        import mitsuba  # noqa: F401
        return True
    except ImportError:
        return False


def reference(case: str, spp: int) -> np.ndarray:
    OUT.mkdir(parents=True, exist_ok=True)
    f = OUT / f"ref_{case}_{spp}_s1000.npy"
    if not f.exists():  # (its own seeds: an image sharing the renders' random numbers would flatter them)
        run_worker("mitsuba", case, spp, f, seed=1000)
    return np.load(f)


def block_z(img: np.ndarray, ref: np.ndarray, b: int = 16) -> float:
    """Largest |z| of the 16x16-block means of img - ref (the spread of the differences inside
    each block as their standard error: pixels taken as independent, which a tent filter's
    correlated neighbours make optimistic). Same expected image: a few units at most."""
    H, W, _ = img.shape
    d = (img - ref)[: H // b * b, : W // b * b].reshape(H // b, b, W // b, b, 3)
    m = d.mean((1, 3))
    se = d.std((1, 3), ddof=1) / b
    return float(np.abs(m / np.maximum(se, 1e-12)).max())


def mse_robust(img: np.ndarray, ref: np.ndarray) -> float:
    """MSE without the 0.1% worst pixels (as the studies' mse_robust): fireflies of a small bright
    light dominate a single image's MSE."""
    e = np.sort(((img - ref) ** 2).mean(-1).ravel())
    return float(e[: len(e) - max(1, len(e) // 1000)].mean())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default="cornell,veach_light,veach_bsdf,veach_mis")
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--compile", default="0,1",
                    help="MCRENDER_COMPILE values to time, comma-separated (0, 1 = ahead-of-time packages, jit)")
    ap.add_argument("--ref-spp", type=int, default=4096)
    ap.add_argument("--variants", default="",
                    help="MCRENDER_AOT_VARIANTS for the packages' build (mcrender.aot): empty for the "
                         "default (split-scalar on the CPU), plain, all, or names")
    ap.add_argument("--moments", default="1",
                    help="1: mcrender renders with the variance sums (render's default); 0: the image alone "
                         "(as `mcrender render out.png`); 1,0: both, alternated")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--renderer", default="mcrender", help=argparse.SUPPRESS)
    ap.add_argument("--case", default="cornell", help=argparse.SUPPRESS)
    ap.add_argument("--image", default="", help=argparse.SUPPRESS)
    ap.add_argument("--seed", type=int, default=1, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        return worker(a)
    have_mi = mitsuba_available()
    modes = [m.strip() for m in a.compile.split(",")]
    moments = [m.strip() for m in a.moments.split(",")]
    if not moments or set(moments) - {"0", "1"}:
        ap.error(f"--moments takes 1, 0 or 1,0; got {a.moments!r}")
    # (packages of the compiled stages: built by the warm-up, loaded after; one directory per
    # variant setting, since a package keeps the variant it was built with)
    os.environ["MCRENDER_AOT_VARIANTS"] = a.variants
    aot_dir = OUT / f"aot_{a.variants.replace(',', '_') or 'default'}"
    os.environ["MCRENDER_AOT_DIR"] = str(aot_dir)
    rows = []
    for case in a.cases.split(","):
        ref = reference(case, a.ref_spp) if have_mi else None
        runs = {}
        build = {}
        if "1" in modes:  # warm-up: builds the packages this case needs (once per scene and code)
            w = run_worker("mcrender", case, 1, OUT / f"mc_{case}_warmup.npy", {"MCRENDER_COMPILE": "1"})
            build = w["compile"]
        for rep in range(a.reps):  # alternate the renderers: noise hits both alike
            for m in modes:
                for mo in moments:
                    img = OUT / f"mc_{case}_{m}_{mo}.npy"
                    r = run_worker("mcrender", case, a.spp, img, {"MCRENDER_COMPILE": m}, moments=mo)
                    x = np.load(img)
                    r["mse"] = float(((x - ref) ** 2).mean()) if ref is not None else float("nan")
                    r["max_z"] = block_z(x, ref) if ref is not None else float("nan")
                    r["mse_robust"] = mse_robust(x, ref) if ref is not None else float("nan")
                    runs.setdefault(f"mcrender (compile {m}{'' if mo == '1' else ', image only'})", []).append(r)
            if have_mi:
                img = OUT / f"mi_{case}.npy"
                r = run_worker("mitsuba", case, a.spp, img)
                x = np.load(img)
                r["mse"] = float(((x - ref) ** 2).mean())
                r["max_z"], r["mse_robust"] = block_z(x, ref), mse_robust(x, ref)
                runs.setdefault("mitsuba", []).append(r)
        best = {k: {f: min(x[f] for x in v) for f in ("process_s", "first_s", "steady_s")} |
                {"mse": float(np.mean([x["mse"] for x in v])), "max_z": max(x["max_z"] for x in v),
                 "mse_robust": float(np.mean([x["mse_robust"] for x in v])), "info": v[-1]} for k, v in runs.items()}
        for k, b in best.items():
            n = b["info"]["pixels"] * a.spp
            fields = ("process_s", "first_s", "steady_s", "mse", "mse_robust", "max_z")
            row = {"case": case, "renderer": k, **{f: b[f] for f in fields},
                   "Msps": n / b["steady_s"] / 1e6}
            if "mitsuba" in best and k != "mitsuba":
                m = best["mitsuba"]
                row["process_ratio"] = b["process_s"] / m["process_s"]
                row["steady_ratio"] = b["steady_s"] / m["steady_s"]
                row["equal_error_ratio"] = b["steady_s"] * b["mse"] / (m["steady_s"] * m["mse"])
            if k.startswith("mcrender"):
                row["compile_s"] = b["info"]["compile"]["compile_s"]
                if k.startswith("mcrender (compile 1") and build:
                    row["warmup_build_s"] = build["compile_s"] if build.get("packages_built") else 0.0
                    row["aot_variants"] = b["info"]["compile"].get("aot_variants")
            rows.append(row)
    print(f"\n{a.spp} spp, best of {a.reps} alternated runs; times in s; ratios mcrender / Mitsuba")
    hdr = ("case", "renderer", "process_s", "first_s", "steady_s", "Msps", "mse", "mse_robust", "max_z", "compile_s",
           "warmup_build_s", "process_ratio", "steady_ratio", "equal_error_ratio")
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for r in rows:
        cells = []
        for h in hdr:
            v = r.get(h, "")
            cells.append(f"{v:.3g}" if isinstance(v, float) else str(v))
        print("| " + " | ".join(cells) + " |")
    for r in rows:
        if r.get("aot_variants"):
            print(f"{r['case']}: packages run, by build variant ({a.variants or 'default'} built): {r['aot_variants']}")
    (OUT / "render_vs_mitsuba.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()

"""What the gallery-scene features cost and what they buy (not a test; prints a table).

    python benchmarks/gallery_features.py [--quick]

1. Reconstruction filters: render time of the Cornell box (path) with the box filter, a
   splatted Gaussian and filter importance sampling, relative to the box.
2. Sphere lights: per-pixel variance of the hand-written Veach MIS scene (direct lighting,
   light sampling alone) with the lights sampled by area and by the cone they subtend.
3. Environment maps: variance of MIS on a peaked map with and without MIS compensation.
Times are medians of 3 runs on this machine; variances are means over pixels.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mcrender.filters import make_filter  # noqa: E402
from mcrender.render import render  # noqa: E402
from mcrender.scene import load_scene  # noqa: E402


def timed(fn, reps=3):
    ts, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def filters(quick):
    sc = load_scene(ROOT / "configs" / "scenes" / "cornell_box.yaml")
    res = 32 if quick else 64
    sc.camera.set_resolution(res, res)
    rows = []
    base = None
    for name, mode in (("box", "splat"), ("gaussian", "splat"), ("gaussian", "importance"), ("tent", "splat")):
        sc.camera.rfilter, sc.camera.filter_sampling = make_filter(name), mode
        t, r = timed(lambda: render(sc, "path", spp=16, seed=1))
        base = base or t
        rows.append((f"{name} ({mode})", t, t / base, float(r.variance_of_mean().double().mean())))
    print(f"\nfilters: Cornell box {res}x{res}, path, 16 spp")
    print(f"{'filter':24s} {'seconds':>8s} {'x box':>6s} {'mean var':>10s}")
    for n, t, x, v in rows:
        print(f"{n:24s} {t:8.3f} {x:6.2f} {v:10.3e}")


def sphere_lights(quick):
    from mcrender.scene import load_mitsuba
    sc = load_mitsuba(ROOT / "tests" / "data" / "veach_mis.xml", {"res_x": "48", "res_y": "32"})
    spp = 16 if quick else 64
    print(f"\nsphere lights: tests/data/veach_mis.xml 48x32, direct, light sampling alone, {spp} spp")
    print(f"{'technique':12s} {'seconds':>8s} {'mean var':>10s}")
    out = {}
    for mode in ("area", "solid_angle"):
        est = {"type": "direct", "estimator": {"direction": None, "light": mode, "heuristic": None}}
        t, r = timed(lambda: render(sc, est, spp=spp, seed=2), reps=1)
        out[mode] = float(r.variance_of_mean().double().mean())
        print(f"{mode:12s} {t:8.3f} {out[mode]:10.3e}")
    print(f"variance area / cone: {out['area'] / out['solid_angle']:.2f}")


def envmap(quick):
    from mcrender.bsdf import Lambertian
    from mcrender.camera import PerspectiveCamera, look_at
    from mcrender.lights import EnvironmentMap
    from mcrender.scene import Scene, Shape
    from mcrender.scene.shapes import rectangle
    from mcrender.scene.transform import rotate
    g = torch.Generator().manual_seed(1)
    sky = torch.rand(32, 64, 3, generator=g) * 0.5
    sky[6:8, 20:22] = 200.0  # a sun
    cam = PerspectiveCamera(look_at([0, 2, 2], [0, 0, 0], [0, 1, 0]), 40, "x", 32, 32)
    spp = 16 if quick else 64
    print(f"\nenvironment map: a 64x32 map with a sun over a diffuse plane, direct MIS, {spp} spp")
    for comp in (False, True):
        env = EnvironmentMap(data=sky, mis_compensation=comp)
        sc = Scene([Shape("floor", rectangle().transformed(rotate([1, 0, 0], -90)), "m")], {"m": Lambertian(0.7)},
                   cam, environment=env)
        r = render(sc, "direct", spp=spp, seed=3)
        print(f"mis_compensation={comp!s:5s}  mean var {float(r.variance_of_mean().double().mean()):.3e}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    filters(a.quick)
    sphere_lights(a.quick)
    envmap(a.quick)

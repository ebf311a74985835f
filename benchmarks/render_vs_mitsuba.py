"""mcrender against Mitsuba 3 on the same XML scene: speed, and the same expected image.

    DRJIT_LIBLLVM_PATH=/usr/lib/x86_64-linux-gnu/libLLVM-19.so \
        python benchmarks/render_vs_mitsuba.py [../shared/scenes/cornell_box.xml] [--spp 64]

Mitsuba is optional (pip install mitsuba; its LLVM variant needs libLLVM 19, else the scalar
variant runs). Prints samples/s of both and their ratio, then compares the two images at
--compare-spp: 16x16-pixel block means, z-scores from mcrender's per-pixel variance and the
spread of Mitsuba's seeds, and the relative difference of the image means.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from mcrender.render import render
from mcrender.scene import load_mitsuba

ROOT = Path(__file__).resolve().parents[1]


def mitsuba_module():
    try:
        import mitsuba as mi
    except ImportError:
        return None, None
    for v in ("llvm_ad_rgb", "scalar_rgb"):
        try:
            mi.set_variant(v)
            return mi, v
        except Exception:
            continue
    return None, None


def blocks(img, b=16):
    H, W, _ = img.shape
    return img[: H // b * b, : W // b * b].reshape(H // b, b, W // b, b, 3).mean((1, 3))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene", nargs="?", default=str(ROOT.parent / "shared" / "scenes" / "cornell_box.xml"))
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--compare-spp", type=int, default=256)
    ap.add_argument("--seeds", type=int, default=4)
    a = ap.parse_args()
    scene = load_mitsuba(a.scene)
    W, H = scene.camera.width, scene.camera.height
    render(scene, spp=1)  # warm-up
    t = time.perf_counter()
    render(scene, spp=a.spp, seed=0)
    t_ours = time.perf_counter() - t
    n = W * H * a.spp
    print(f"scene {a.scene}: {W}x{H}, {a.spp} spp, integrator {scene.integrator}")
    print(f"mcrender ({scene.intersector.name}, {torch.get_num_threads()} threads): {t_ours:.2f} s, "
          f"{n / t_ours / 1e6:.3f} M samples/s")
    mi, variant = mitsuba_module()
    if mi is None:
        print("Mitsuba 3 not installed: no comparison")
        return
    ms = mi.load_file(a.scene)
    np.array(mi.render(ms, spp=1))  # compile / warm-up
    t = time.perf_counter()
    np.array(mi.render(ms, spp=a.spp, seed=1))
    t_mi = time.perf_counter() - t
    print(f"Mitsuba 3 {mi.__version__} ({variant}): {t_mi:.2f} s, {n / t_mi / 1e6:.3f} M samples/s")
    print(f"time ratio mcrender / Mitsuba: {t_ours / t_mi:.1f}")
    # same expected image?
    res = render(scene, spp=a.compare_spp, seed=100, moments=True)
    img, var = res.image.double(), res.variance_of_mean().double()
    mis = np.stack([np.array(mi.render(ms, spp=a.compare_spp, seed=200 + s)) for s in range(a.seeds)])
    mi_mean = torch.as_tensor(mis.mean(0), dtype=torch.float64)[..., :3]
    mi_var = torch.as_tensor(mis.var(0, ddof=1) / a.seeds, dtype=torch.float64)[..., :3]
    bo, bm = blocks(img), blocks(mi_mean)
    bvar = blocks(var) / 256 + blocks(mi_var) / 256  # block mean of independent pixels
    z = (bo - bm) / bvar.clamp_min(1e-20).sqrt()
    rel = (img.mean((0, 1)) - mi_mean.mean((0, 1))) / mi_mean.mean((0, 1))
    print(f"expected image: {z.numel()} block z-scores, max |z| = {float(z.abs().max()):.2f}, "
          f"mean z = {float(z.mean()):.3f}; image mean relative difference per channel "
          f"{[round(float(x), 5) for x in rel]} (mcrender {a.compare_spp} spp vs Mitsuba {a.seeds}x{a.compare_spp} spp)")


if __name__ == "__main__":
    main()

"""Peak memory of gradient renders: chunked two-pass backward (mcrender.diff.render_grad) versus
one autograd graph over the whole image. Each configuration runs in a fresh subprocess and
reports its peak resident set size (CPU) or peak CUDA allocation.

    python benchmarks/grad_memory.py [--res 256] [--spp 16] [--max-depth 8] [--device cpu]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, resource, sys, time, torch
from mcrender.scene import load_scene
from mcrender.diff import render_grad
from mcrender.render import render
mode, res, spp, depth, chunk, dev = {args!r}
scene = load_scene({scene!r}, device=dev)
scene.camera.width = scene.camera.height = res
scene.camera.__post_init__()
integ = {{"type": "path", "max_depth": depth, "rr": "throughput", "estimator": "mis_power"}}
p = scene.params["red.reflectance"]
p.requires_grad_(True)
t = time.perf_counter()
if mode == "chunked":
    g = render_grad(scene, lambda im: im.mean(), integ, spp=spp, seed=0, chunk_size=chunk).grads["red.reflectance"]
else:
    img = render(scene, integ, spp=spp, seed=0, chunk_size=chunk).image
    g, = torch.autograd.grad(img.mean(), p)
dt = time.perf_counter() - t
peak = torch.cuda.max_memory_allocated() / 2**20 if dev == "cuda" else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({{"mode": mode, "peak_MiB": peak, "seconds": dt, "grad": g.tolist()}}))
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--max-depth", type=int, default=8)
    ap.add_argument("--chunk", type=int, default=1 << 16)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--full", action="store_true", help="also run the whole-graph backward (memory hungry)")
    a = ap.parse_args()
    scene = str(ROOT / "configs" / "scenes" / "cornell_box.yaml")
    modes = ["chunked"] + (["full"] if a.full else [])
    print(f"Cornell box {a.res}x{a.res}, {a.spp} spp, max_depth {a.max_depth}, chunk {a.chunk}, device {a.device}")
    for m in modes:
        code = CHILD.format(root=str(ROOT), scene=scene, args=(m, a.res, a.spp, a.max_depth, a.chunk, a.device))
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        if r.returncode != 0:
            print(f"{m:8s} failed: {r.stderr.strip().splitlines()[-1] if r.stderr else r.returncode}")
            continue
        d = json.loads(r.stdout.strip().splitlines()[-1])
        print(f"{m:8s} peak {d['peak_MiB']:8.0f} MiB   {d['seconds']:7.1f} s   d mean / d red = "
              f"{[round(x, 5) for x in d['grad']]}")


if __name__ == "__main__":
    main()

"""Samplers: what they cost and what they buy, on the shared Cornell box.

For direct lighting (MIS) and path tracing (max_depth 8), each sampler renders the same image at
equal spp over several seeds; the table gives the render time, the time spent inside the
sampler's draws (timed around every call in the same process), that share of the render, and
the MSE against a high-sample independent reference (minus the reference's own noise) with its
ratio to the independent sampler's.

    python benchmarks/samplers.py [--res 64] [--spp 64] [--seeds 3] [--ref-spp 4096]
"""
from __future__ import annotations

import argparse
import time

import torch

from mcrender import metrics as M
from mcrender.render import render
from mcrender.samplers.base import Sampler
from mcrender.scene import load_scene

SAMPLERS = ("independent", "stratified", "sobol")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--ref-spp", type=int, default=4096)
    a = ap.parse_args()
    scene = load_scene("configs/scenes/cornell_box.yaml")
    scene.camera.set_resolution(a.res, a.res)
    spent = [0.0]
    orig = Sampler._next

    def timed(self, *args):
        t0 = time.perf_counter()
        try:
            return orig(self, *args)
        finally:
            spent[0] += time.perf_counter() - t0
    Sampler._next = timed
    print(f"Cornell box {a.res}x{a.res}, {a.spp} spp, {a.seeds} seeds; torch threads {torch.get_num_threads()}")
    print(f"{'integrator':10s} {'sampler':12s} {'render s':>9s} {'sampler s':>9s} {'share':>6s} {'MSE':>10s} "
          f"{'± 95%':>9s} {'MSE / indep':>11s}")
    for integ in ({"type": "direct", "estimator": "mis_power"},
                  {"type": "path", "max_depth": 8, "estimator": "mis_power"}):
        ref = render(scene, integ, spp=a.ref_spp, seed=10_000)
        noise = M.reference_noise(ref.image, ref.variance_of_mean())["mse"]
        base = None
        for name in SAMPLERS:
            render(scene, integ, spp=1, seed=999, sampler=name)  # warm-up
            times, draws, errs = [], [], []
            for seed in range(a.seeds):
                spent[0] = 0.0
                r = render(scene, integ, spp=a.spp, seed=seed, sampler=name, moments=False)
                times.append(r.seconds)
                draws.append(spent[0])
                errs.append(float(M.mse(r.image, ref.image)) - noise)
            e = torch.tensor(errs, dtype=torch.float64)
            mse = float(e.mean())
            base = base or mse
            t, d = sum(times) / len(times), sum(draws) / len(draws)
            print(f"{integ['type']:10s} {name:12s} {t:9.3f} {d:9.3f} {100 * d / t:5.1f}% {mse:10.3e} "
                  f"{M.ci95(float(e.std()), a.seeds):9.2e} {mse / base:11.3f}")


if __name__ == "__main__":
    main()

"""Inverse rendering with Adam: recover scene parameters from a reference image.

    python experiments/inverse_rendering.py configs/inverse/cornell.yaml
    python experiments/inverse_rendering.py configs/inverse/veach_roughness.yaml

The reference is rendered from the scene as loaded (the ground truth), with seeds distinct from
the optimization's; then the listed parameters are reset to their initial values and optimized
with memory-bounded gradients (mcrender.diff.render_grad). Writes a CSV of loss and parameter
error against iteration and time, plots, and the reference / initial / final images under
outputs/ (or the config's `out`).
"""
from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]

from mcrender.diff import render_grad
from mcrender.io import write_exr, write_png
from mcrender.render import render
from mcrender.scene import load_scene


def run(cfg: dict, cfg_path: Path):
    scene = load_scene((cfg_path.parent / cfg["scene"]).resolve())
    if "resolution" in cfg:
        scene.camera.set_resolution(*cfg["resolution"])
    integ = cfg.get("integrator", scene.integrator)
    out = ROOT / cfg.get("out", f"outputs/inverse_{cfg_path.stem}")
    out.mkdir(parents=True, exist_ok=True)
    params = scene.params
    truth = {k: params[k].detach().clone() for k in cfg["parameters"]}
    t0 = time.perf_counter()
    ref = render(scene, integ, spp=cfg.get("reference_spp", 256), seed=10_000).image
    print(f"reference: {ref.shape[1]}x{ref.shape[0]} at {cfg.get('reference_spp', 256)} spp "
          f"in {time.perf_counter() - t0:.1f} s")
    write_exr(out / "reference.exr", ref)
    write_png(out / "reference.png", ref)
    groups = []
    for name, spec in cfg["parameters"].items():
        init = torch.as_tensor(spec["init"], dtype=torch.float32)
        init = init.expand_as(truth[name]).clone() if init.numel() == 1 else init
        params[name] = init.requires_grad_(True)
        groups.append({"params": [params[name]], "lr": float(spec.get("lr", 0.02)), "name": name,
                       "lo": spec.get("min"), "hi": spec.get("max")})
    opt = torch.optim.Adam(groups)
    n_it = int(cfg.get("iterations", 50))
    # exponential decay to `lr_final` x the initial rates: late steps average out MC noise
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, float(cfg.get("lr_final", 0.05)) ** (1.0 / max(n_it, 1)))
    kind = cfg.get("loss", "mse")
    if kind == "mse":
        loss_fn = lambda img: ((img - ref) ** 2).mean()  # noqa: E731
    elif kind == "log":  # HDR-robust: bright emitters do not drown the rest of the image
        loss_fn = lambda img: ((torch.log1p(img.clamp_min(0)) - torch.log1p(ref)) ** 2).mean()  # noqa: E731
    elif kind == "relmse":
        loss_fn = lambda img: ((img - ref) ** 2 / (ref.detach() ** 2 + 1e-2)).mean()  # noqa: E731
    else:
        raise SystemExit(f"unknown loss {kind!r}: use mse, log or relmse")
    first = render(scene, integ, spp=cfg.get("spp", 8), seed=1).image
    write_png(out / "initial.png", first)
    rows, t_start = [], time.perf_counter()
    for it in range(n_it):
        opt.zero_grad()
        res = render_grad(scene, loss_fn, integ, spp=cfg.get("spp", 8), seed=it)
        opt.step()
        sched.step()
        with torch.no_grad():
            for g in groups:
                p = g["params"][0]
                p.clamp_(g["lo"] if g["lo"] is not None else -float("inf"),
                         g["hi"] if g["hi"] is not None else float("inf"))
        errs = {k: float((params[k].detach() - truth[k]).abs().max()) for k in truth}
        rows.append({"iteration": it, "seconds": time.perf_counter() - t_start, "loss": res.loss,
                     **{f"err:{k}": v for k, v in errs.items()}})
        if it % max(1, int(cfg.get("iterations", 50)) // 10) == 0:
            print(f"it {it:4d}  loss {res.loss:.3e}  " + "  ".join(f"{k} err {v:.4f}" for k, v in errs.items()))
    final = render(scene, integ, spp=cfg.get("reference_spp", 256) // 4, seed=20_000).image
    write_png(out / "final.png", final)
    with open(out / "history.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    _plot(rows, list(truth), out)
    print("\nparameter      truth -> recovered")
    for k in truth:
        print(f"{k:22s} {[round(x, 4) for x in truth[k].view(-1).tolist()]} -> "
              f"{[round(x, 4) for x in params[k].detach().view(-1).tolist()]}")
    print(f"wrote {out}/history.csv, loss.png, reference/initial/final.png")
    return rows


def _plot(rows, names, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    it = [r["iteration"] for r in rows]
    t = [r["seconds"] for r in rows]
    ax[0].semilogy(it, [r["loss"] for r in rows])
    ax[0].set(xlabel="iteration", ylabel="image MSE", title="loss")
    for k in names:
        ax[1].semilogy(it, [max(r[f"err:{k}"], 1e-6) for r in rows], label=k)
        ax[2].semilogy(t, [max(r[f"err:{k}"], 1e-6) for r in rows], label=k)
    ax[1].set(xlabel="iteration", ylabel="max |param - truth|", title="parameter error")
    ax[2].set(xlabel="seconds", ylabel="max |param - truth|", title="parameter error vs time")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "loss.png", dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", type=Path)
    ap.add_argument("--iterations", type=int, help="override the number of Adam steps")
    ap.add_argument("--spp", type=int, help="override the spp of each gradient render")
    ap.add_argument("--reference-spp", type=int, dest="reference_spp", help="override the reference's spp")
    ap.add_argument("--resolution", type=int, nargs=2, metavar=("W", "H"), help="override the film size")
    args = ap.parse_args(argv)
    cfg = yaml.safe_load(args.config.read_text())
    for k in ("iterations", "spp", "reference_spp", "resolution"):
        if getattr(args, k):
            cfg[k] = getattr(args, k)
    run(cfg, args.config.resolve())


if __name__ == "__main__":
    main()

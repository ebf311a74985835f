"""The `mcrender` command: render, info, reference, study, evaluate."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .errors import McRenderError


def _scene(args):
    from .scene import load_scene
    params = dict(p.split("=", 1) for p in (args.param or []))
    return load_scene(args.scene, device=args.device, params=params)


def _integrator_spec(scene, args):
    spec = dict(scene.integrator or {"type": "path"})
    if args.integrator and args.integrator != spec.get("type"):
        spec = {"type": args.integrator}
    if args.estimator:
        est = args.estimator
        if est.startswith("{"):
            est = json.loads(est)
        spec["estimator"] = est
    if args.max_depth is not None:
        spec["max_depth"] = args.max_depth
    for k in ("rr", "rr_depth", "branching"):
        v = getattr(args, k, None)
        if v is not None:
            spec[k] = v
    return spec


def cmd_render(args):
    from .integrators import make_integrator
    from .io import write_exr, write_png
    from .render import render

    scene = _scene(args)
    integ = make_integrator(_integrator_spec(scene, args))
    spp = args.spp or scene.spp
    res = render(scene, integ, spp=spp, seed=args.seed, chunk_size=args.chunk_size, progress=None)
    out = Path(args.out or f"outputs/{Path(args.scene).stem}.exr")
    meta = {"scene": str(args.scene), "spp": spp, "seed": args.seed, "seconds": res.seconds,
            "integrator": res.integrator, "device": str(scene.device), "invalid_samples": res.invalid}
    write_exr(out, res.image, meta)
    png = write_png(out.with_suffix(".png"), res.image, args.exposure)
    print(f"rendered {scene.camera.width}x{scene.camera.height} at {spp} spp in {res.seconds:.2f} s "
          f"({res.samples / max(res.seconds, 1e-9) / 1e6:.3f} M samples/s)")
    if res.invalid:
        print(f"warning: {res.invalid} non-finite samples were dropped")
    if res.interrupted:
        meta["interrupted"] = True
        meta["samples"] = res.samples
        write_exr(out, res.image, meta)
        print(f"interrupted: wrote the {res.samples} finished samples ({res.samples / (scene.camera.width * scene.camera.height):.2f} spp)")
    print(f"wrote {out}")
    print(f"wrote {png}")
    return 0


def cmd_info(args):
    scene = _scene(args)
    info = scene.summary()
    width = max(len(k) for k in info)
    for k, v in info.items():
        print(f"{k:<{width}}  {v}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mcrender", description="Differentiable Monte Carlo renderer for "
                                "studying rendering estimators.")
    sub = p.add_subparsers(dest="command", required=True)

    def scene_args(sp):
        sp.add_argument("scene", help="scene file: mcrender YAML (.yaml) or Mitsuba 3 XML (.xml)")
        sp.add_argument("--device", default="cpu", help="torch device: cpu or cuda (default cpu)")
        sp.add_argument("--param", action="append", metavar="NAME=VALUE",
                        help="value for a Mitsuba XML $NAME parameter (repeatable)")

    r = sub.add_parser("render", help="render a scene to EXR + PNG",
                       description="Render SCENE and write an EXR (linear RGB, metadata in the header) "
                                   "and a PNG preview next to it.")
    scene_args(r)
    r.add_argument("--integrator", choices=["path", "direct", "distribution"],
                   help="integrator (default: the scene's)")
    r.add_argument("--estimator", help="estimator preset (uniform, cosine, bsdf, light, light_area, "
                   "light_solid_angle, mis, mis_balance, mis_power, mis_mean, mis_maximum, mis_cutoff, "
                   "mis_onesample) or a JSON object of EstimatorConfig fields")
    r.add_argument("--spp", type=int, help="samples per pixel (default: the scene's)")
    r.add_argument("--max-depth", type=int, dest="max_depth", help="Mitsuba-style max depth (-1: unlimited)")
    r.add_argument("--rr", choices=["throughput", "albedo", "none"], help="Russian roulette rule (path)")
    r.add_argument("--rr-depth", type=int, dest="rr_depth", help="depth from which roulette applies (path)")
    r.add_argument("--branching", type=int, help="directions per vertex (distribution)")
    r.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    r.add_argument("--chunk-size", type=int, default=1 << 18, dest="chunk_size",
                   help="pixel samples per chunk: bounds memory (default 262144)")
    r.add_argument("--exposure", type=float, default=0.0, help="PNG exposure in stops (default 0)")
    r.add_argument("--out", help="output EXR path (default outputs/<scene>.exr)")
    r.set_defaults(func=cmd_render)

    i = sub.add_parser("info", help="describe a scene and the pipeline it will use",
                       description="Print triangles, lights, materials and what the pipeline includes.")
    scene_args(i)
    i.set_defaults(func=cmd_info)

    try:
        from .experiments_cli import add_commands
        add_commands(sub)
    except ImportError:
        pass
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args) or 0
    except McRenderError as exc:
        print(f"mcrender: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, KeyError) as exc:
        print(f"mcrender: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

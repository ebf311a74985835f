"""`mcrender render`, `mcrender info` and `mcrender plugins`."""
from __future__ import annotations

from pathlib import Path

from ..registry import ALL
from .common import (
    add_plugin_arg,
    add_sampling_args,
    add_scene_args,
    integrator_spec,
    scene_command,
    scene_from_args,
)


def cmd_render(args):
    from ..integrators import make_integrator
    from ..io import write_exr, write_png
    from ..render import render

    scene = scene_from_args(args)
    integ = make_integrator(integrator_spec(scene, args))
    spp = args.spp or scene.spp
    res = render(scene, integ, spp=spp, seed=args.seed, chunk_size=args.chunk_size, progress=None,
                 strict=args.strict)
    out = Path(args.out or f"outputs/{Path(args.scene).stem}.exr")
    meta = {"scene": str(args.scene), "spp": spp, "seed": args.seed, "seconds": res.seconds,
            "integrator": res.integrator, "device": str(scene.device), "invalid_samples": res.invalid,
            "discarded": res.discarded}
    write_exr(out, res.image, meta)
    png = write_png(out.with_suffix(".png"), res.image, args.exposure)
    print(f"rendered {scene.camera.width}x{scene.camera.height} at {spp} spp in {res.seconds:.2f} s "
          f"({res.samples / max(res.seconds, 1e-9) / 1e6:.3f} M samples/s)")
    if res.invalid:
        print(f"warning: {res.invalid} non-finite samples were dropped")
    for cause, k in res.discarded.items():
        print(f"warning: {k} values discarded ({cause})")
    if res.interrupted:
        meta["interrupted"] = True
        meta["samples"] = res.samples
        write_exr(out, res.image, meta)
        print(f"interrupted: wrote the {res.samples} finished samples "
              f"({res.samples / (scene.camera.width * scene.camera.height):.2f} spp)")
    print(f"wrote {out}")
    print(f"wrote {png}")
    return 0


def cmd_info(args):
    scene = scene_from_args(args)
    info = scene.summary()
    width = max(len(k) for k in info)
    for k, v in info.items():
        print(f"{k:<{width}}  {v}")
    return 0


def cmd_plugins(args):
    kinds = [args.kind] if args.kind else list(ALL)
    for k in kinds:
        print(f"== {k} ({ALL[k].kind}) ==")
        print(ALL[k].table())
        print()
    return 0


def add_commands(sub):
    r = scene_command(sub, "render", "render a scene to EXR + PNG",
                      "Render SCENE and write an EXR (linear RGB, metadata in the header) and a PNG "
                      "preview next to it.")
    r.add_argument("--spp", type=int, help="samples per pixel (default: the scene's)")
    add_sampling_args(r, 1 << 18, "random seed (default 0)")
    r.add_argument("--exposure", type=float, default=0.0, help="PNG exposure in stops (default 0)")
    r.add_argument("--out", help="output EXR path (default outputs/<scene>.exr)")
    r.add_argument("--strict", action="store_true",
                   help="stop at the first non-finite value (names pixel, depth, technique, material)")
    r.set_defaults(func=cmd_render)

    i = sub.add_parser("info", help="describe a scene and the pipeline it will use",
                       description="Print triangles, lights, materials and what the pipeline includes.")
    add_scene_args(i)
    i.set_defaults(func=cmd_info)

    p = sub.add_parser("plugins", help="list the registered plugins and their parameters",
                       description="Print every registry (materials, emitters, shapes, integrators, "
                                   "estimator presets, MIS heuristics) with its parameter tables.")
    p.add_argument("kind", nargs="?", choices=list(ALL), help="only this kind")
    add_plugin_arg(p)
    p.set_defaults(func=cmd_plugins)

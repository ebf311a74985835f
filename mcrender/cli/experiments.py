"""`mcrender reference`, `mcrender study` and `mcrender evaluate`."""
from __future__ import annotations

from pathlib import Path

from ..errors import McRenderError
from .common import (
    add_plugin_arg,
    add_sampling_args,
    integrator_spec,
    scene_command,
    scene_from_args,
)


def cmd_reference(args):
    from ..reference import render_reference

    scene = scene_from_args(args)
    if args.resolution:
        scene.camera.width, scene.camera.height = args.resolution
        scene.camera.__post_init__()
    spec = integrator_spec(scene, args)
    img, var, meta = render_reference(scene, Path(args.scene), args.spp, spec, args.seed, args.chunk_size,
                                      args.cache_dir, progress=True)
    d = Path(args.cache_dir) / meta["key"]
    if args.out:
        from ..io import write_exr
        write_exr(args.out, img, meta)
        print(f"wrote {args.out}")
    print(f"reference {meta['key']}: {meta['spp']} spp, {meta['seconds']:.1f} s, in {d}")
    return 0


def cmd_study(args):
    from ..study import run_study
    run_study(args.config, args.out)
    return 0


def cmd_evaluate(args):
    from .. import metrics as M
    from ..io import read_image

    names = [m.strip() for m in args.metrics.split(",") if m.strip()]
    tm = None if args.tonemap == "none" else args.tonemap
    ref = read_image(args.reference)
    test = Path(args.test)
    if test.is_dir():  # batch mode: every image in the folder except the reference itself
        files = sorted(test.glob("*.exr")) + sorted(test.glob("*.png"))
        files = [f for f in files if f.resolve() != Path(args.reference).resolve()]
    else:
        files = [test]
    if not files:
        raise McRenderError(f"no EXR/PNG images in {test}")
    rows = []
    for f in files:
        m = M.compute(read_image(f), ref, names, tm, args.data_range)
        rows.append({"image": str(f), **m})
    w = max(len(r["image"]) for r in rows)
    print(f"{'image':<{w}}  " + "  ".join(f"{n:>12s}" for n in names))
    for r in rows:
        print(f"{r['image']:<{w}}  " + "  ".join(f"{r[n]:12.6g}" for n in names))
    if args.csv:
        import csv
        with open(args.csv, "w", newline="") as fh:
            wr = csv.DictWriter(fh, fieldnames=["image"] + names)
            wr.writeheader()
            wr.writerows(rows)
        print(f"wrote {args.csv}")
    return 0


def add_commands(sub):
    from ..metrics import METRICS
    r = scene_command(sub, "reference", "render a cached, checkpointed high-sample reference",
                      "Render a reference (EXR + JSON metadata + per-pixel variance), cached by a hash of "
                      "scene and settings; an interrupted run resumes.", full=False)
    r.add_argument("--spp", type=int, required=True)
    add_sampling_args(r, 1 << 16, "offset of the reference seed (default 0)")
    r.add_argument("--resolution", type=int, nargs=2, metavar=("W", "H"))
    r.add_argument("--cache-dir", default="outputs/references", dest="cache_dir")
    r.add_argument("--out", help="also copy the reference to this EXR path")
    r.set_defaults(func=cmd_reference)

    s = sub.add_parser("study", help="run a variance study config (configs/studies/*.yaml)",
                       description="Render every setting of a study at each spp or time budget and seed, "
                                   "compare with a cached reference, write tables and plots.")
    s.add_argument("config")
    s.add_argument("--out", help="output folder (default: the config's `out`)")
    add_plugin_arg(s)
    s.set_defaults(func=cmd_study)

    e = sub.add_parser("evaluate", help="error metrics of an image (or a folder of images) against a reference",
                       description="Print error metrics of TEST against REF. TEST may be a folder: every "
                                   "EXR/PNG in it is evaluated.")
    e.add_argument("test", help="image file or folder")
    e.add_argument("reference")
    e.add_argument("--metrics", default="mse,relmse,psnr,ssim", help=f"comma-separated: {', '.join(METRICS)}")
    e.add_argument("--tonemap", default="srgb", choices=["srgb", "clip", "none"],
                   help="tone mapping before PSNR/SSIM (default srgb; none needs --data-range)")
    e.add_argument("--data-range", type=float, dest="data_range")
    e.add_argument("--csv", help="also write the table as CSV")
    e.set_defaults(func=cmd_evaluate)

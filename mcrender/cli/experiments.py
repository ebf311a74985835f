"""`mcrender reference`, `mcrender study` and `mcrender evaluate`."""
from __future__ import annotations

import sys
from pathlib import Path

from ..errors import ConfigError, McRenderError
from .common import (
    EXIT_INTERRUPTED,
    add_plugin_arg,
    add_sampling_args,
    check_writable,
    integrator_spec,
    positive_float,
    positive_int,
    scene_command,
    scene_from_args,
)


def cmd_reference(args):
    from ..reference import ReferenceInterrupted, render_reference

    if args.out:
        check_writable(args.out, "--out")
    scene = scene_from_args(args)
    spec = integrator_spec(scene, args)
    try:
        img, var, meta = render_reference(scene, Path(args.scene), args.spp, spec, args.seed, args.chunk_size,
                                          args.cache_dir, progress=None)
    except ReferenceInterrupted as stop:
        print(f"interrupted: {stop.done} of {stop.total} chunks are checkpointed in {stop.folder}; run the same "
              "command again to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    from ..distributed import world
    if not world().main:  # under torchrun, rank 0 reports and writes --out
        return 0
    d = Path(args.cache_dir) / meta["key"]
    if args.out:
        from ..io import write_exr
        write_exr(args.out, img, meta)
        print(f"wrote {args.out}")
    ranks = f", {meta['world_size']} processes" if meta.get("world_size", 1) > 1 else ""
    print(f"reference {meta['key']}: {meta['spp']} spp, {meta['seconds']:.1f} s of rendering{ranks}, in {d}")
    return 0


def cmd_study(args):
    from ..study import run_study
    overrides = {k: getattr(args, k) for k in ("spp", "seeds", "resolution", "time_budget", "reference_spp")
                 if getattr(args, k) is not None}
    run_study(args.config, args.out, overrides=overrides)
    return 0


def _read(path, role):
    from ..io import read_image
    img, notes = read_image(path, with_notes=True)
    for n in notes:
        print(f"warning: {path}: {n}", file=sys.stderr)
    return img


def cmd_evaluate(args):
    from .. import metrics as M

    names = [m.strip() for m in args.metrics.split(",") if m.strip()]
    unknown = [n for n in names if n not in M.METRICS]
    if unknown:
        raise ConfigError(f"--metrics: unknown {unknown}; choose from {', '.join(M.METRICS)}")
    if args.csv:
        check_writable(args.csv, "--csv")
    tm = None if args.tonemap == "none" else args.tonemap
    if tm is None and any(n in ("psnr", "ssim") for n in names) and args.data_range is None:
        raise ConfigError("--tonemap none: PSNR and SSIM need --data-range (the peak value)")
    ref = _read(args.reference, "reference")
    test = Path(args.test)
    if test.is_dir():  # batch mode: every image in the folder except the reference itself
        files = sorted(test.glob("*.exr")) + sorted(test.glob("*.png"))
        files = [f for f in files if f.resolve() != Path(args.reference).resolve()]
    else:
        files = [test]
    if not files:
        raise McRenderError(f"no EXR/PNG images in {test}")
    ref_hdr = Path(args.reference).suffix.lower() == ".exr"
    rows = []
    for f in files:
        img = _read(f, "image")
        if (Path(f).suffix.lower() == ".exr") != ref_hdr:
            print(f"warning: {f} and {args.reference} differ in kind (8-bit tone-mapped PNG vs linear HDR EXR): "
                  "MSE and relMSE between them are not meaningful; compare EXR with EXR", file=sys.stderr)
        try:
            m = M.compute(img, ref, names, tm, args.data_range)
        except McRenderError as exc:
            raise McRenderError(f"{f} vs {args.reference}: {exc}") from None
        rows.append({"image": str(f), **m})
    w = max(len(r["image"]) for r in rows)
    print(f"{'image':<{w}}  " + "  ".join(f"{n:>12s}" for n in names))
    for r in rows:
        print(f"{r['image']:<{w}}  " + "  ".join(f"{r[n]:12.6g}" for n in names))
    if any(n in ("psnr", "ssim") for n in names):
        print(f"(psnr and ssim on {'sRGB-encoded images clipped to [0, 1]' if tm == 'srgb' else tm or 'linear values'}; "
              "mse, relmse on linear values)")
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
    r.add_argument("--spp", type=positive_int, required=True, help="samples per pixel (>= 1)")
    add_sampling_args(r, 1 << 16, "offset of the reference seed (default 0)")
    r.add_argument("--cache-dir", default="outputs/references", dest="cache_dir")
    r.add_argument("--out", help="also copy the reference to this EXR path")
    r.set_defaults(func=cmd_reference)

    s = sub.add_parser("study", help="run a variance study config (configs/studies/*.yaml)",
                       description="Render every setting of a study at each spp or time budget and seed, "
                                   "compare with a cached reference, write tables and plots.")
    s.add_argument("config")
    s.add_argument("--out", help="output folder (default: the config's `out`)")
    s.add_argument("--spp", type=positive_int, nargs="+", help="override the spp ladder")
    s.add_argument("--time-budget", type=positive_float, nargs="+", dest="time_budget",
                   help="override with equal-time budgets in seconds (instead of an spp ladder)")
    s.add_argument("--seeds", type=positive_int, help="override the number of seeds per point")
    s.add_argument("--resolution", type=positive_int, nargs=2, metavar=("W", "H"), help="override the film size")
    s.add_argument("--reference-spp", type=positive_int, dest="reference_spp", help="override the reference's spp")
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
    e.add_argument("--data-range", type=positive_float, dest="data_range")
    e.add_argument("--csv", help="also write the table as CSV")
    e.set_defaults(func=cmd_evaluate)

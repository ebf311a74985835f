"""`mcrender render`, `mcrender info` and `mcrender plugins`."""
from __future__ import annotations

import sys
from pathlib import Path

from .. import filters as _filters  # noqa: F401  (registers the built-in reconstruction filters)
from .. import textures as _textures  # noqa: F401  (registers the built-in textures)
from ..errors import ConfigError
from ..registry import ALL
from ..scene import build as _build  # noqa: F401  (registers the built-in shapes)
from .common import (
    EXIT_INTERRUPTED,
    add_plugin_arg,
    add_sampling_args,
    add_scene_args,
    check_writable,
    integrator_spec,
    positive_int,
    scene_command,
    scene_from_args,
)

OUTPUT_KINDS = (".exr", ".png")


def render_metadata(args, scene, res, requested_spp) -> dict:
    """What the EXR header and the summary say: the samples actually taken, not the request."""
    from .. import __version__
    P = scene.camera.width * scene.camera.height
    return {"scene": str(args.scene), "spp": res.samples / P, "spp_requested": requested_spp,
            "samples": res.samples, "seed": args.seed, "seconds": res.seconds, "integrator": res.integrator,
            "device": str(scene.device), "mcrender_version": __version__, "invalid_samples": res.invalid,
            "discarded": res.discarded, "interrupted": res.interrupted, "tails": res.tails,
            "sampler": res.sampler, "compile": res.compile, "threads": res.threads,
            "layers": {"variance": "per-pixel variance of the pixel estimate, s^2 / spp (unbiased sample "
                                   "variance of the pixel's samples; for stratified and Sobol samples it "
                                   "is what independent samples would give)",
                       "relvariance": "variance / mean^2 (0 where the mean is 0)"},
            "resolution": [scene.camera.width, scene.camera.height]}


def cmd_render(args):
    from ..integrators import make_integrator
    from ..io import write_exr, write_png
    from ..render import render

    out = check_writable(args.out or f"outputs/{Path(args.scene).stem}.exr", "--out")
    if out.suffix.lower() not in OUTPUT_KINDS:
        raise ConfigError(f"--out {out}: unsupported extension {out.suffix!r}; use .exr (linear data, "
                          "plus a .png preview next to it) or .png (a tone-mapped preview only)")
    preview = out.with_suffix(".png")
    if out.suffix.lower() == ".exr":
        check_writable(preview, "--out (its .png preview)")
    scene = scene_from_args(args)
    integ = make_integrator(integrator_spec(scene, args))
    spp = args.spp or scene.spp
    # (the per-pixel sums of squares only where a file keeps the variance layers: a .png keeps
    # the image alone; with a tent filter the layers' sums cost ~10% of a direct-light render)
    res = render(scene, integ, spp=spp, seed=args.seed, chunk_size=args.chunk_size, progress=None,
                 strict=args.strict, sampler=args.sampler, moments=out.suffix.lower() == ".exr")
    meta = render_metadata(args, scene, res, spp)
    if out.suffix.lower() == ".exr":
        write_exr(out, res.image, meta, {"variance": res.variance_of_mean(), "relvariance": res.relative_variance()})
        written = [out, write_png(preview, res.image, args.exposure)]
    else:
        written = [write_png(out, res.image, args.exposure)]
    done = meta["spp"]
    print(f"rendered {scene.camera.width}x{scene.camera.height} at {done:g} spp (seed {args.seed}, "
          f"{res.sampler['type']} sampler, {scene.device}) in {res.seconds:.2f} s ({res.samples / max(res.seconds, 1e-9) / 1e6:.3f} M samples/s)")
    if res.compile.get("active"):
        c = res.compile
        print(f"shading stages compiled (MCRENDER_COMPILE={c['mode']}): {c.get('packages_loaded', 0)} packages "
              f"loaded, {c.get('packages_built', 0)} built, {c['graphs']} torch.compile graphs; "
              f"{c['compile_s']:.1f} s of the render spent building or loading them")
        for stage, why in (c.get("aot_fallback") or {}).items():
            print(f"  {stage}: no ahead-of-time package ({why}); ran through torch.compile")
    if res.invalid:
        print(f"warning: {res.invalid} non-finite samples were dropped")
    for cause, k in res.discarded.items():
        print(f"warning: {k} values discarded ({cause})")
    t = res.tails
    print(f"tails: largest sample {t['max_sample']:.4g}, top 0.1% of samples carry {100 * t['top_fraction']:.2f}% "
          "of the energy")
    if not t["settled"]:
        v0, v1 = t["variance_halves"]
        print(f"warning: the sample variance did not settle ({v0:.4g} in the first half of the samples, {v1:.4g} "
              "in the second): a heavy tail, possibly infinite variance (e.g. throughput roulette at albedo > "
              "0.95); error bars from this render are not reliable")
    for w in written:
        print(f"wrote {w}")
    if res.interrupted:
        print(f"interrupted after {res.samples} of {scene.camera.width * scene.camera.height * spp} samples: "
              f"the image holds the finished ones ({done:g} spp); run again to render anew", file=sys.stderr)
        return EXIT_INTERRUPTED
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


def cmd_cache(args):
    """The ahead-of-time packages' directory: what it holds; --clear or --max-mb prune it."""
    import math
    import time

    from .. import aot
    if args.max_mb is not None and not (math.isfinite(args.max_mb) and args.max_mb >= 0):
        raise ConfigError(f"--max-mb must be a number of megabytes >= 0, got {args.max_mb}")
    removed = []
    if args.clear or args.max_mb is not None:
        removed = aot.prune(0 if args.clear else int(args.max_mb * 2 ** 20))
        if args.clear:
            import shutil
            shutil.rmtree(aot.cache_dir() / "renders", ignore_errors=True)
    rows = aot.packages()
    total = sum(r[1] for r in rows)
    print(f"directory     {aot.cache_dir()} (MCRENDER_AOT_DIR)")
    print(f"packages      {len(rows)}, {total / 2 ** 20:.1f} MB (limit {aot.max_bytes() / 2 ** 20:.0f} MB, "
          "MCRENDER_AOT_MAX_MB)")
    if rows:
        age = lambda t: f"{(time.time() - t) / 86400:.1f} days ago"  # noqa: E731
        print(f"last used     {age(rows[-1][2])} (newest), {age(rows[0][2])} (oldest)")
    if removed:
        print(f"removed       {len(removed)} packages")
    return 0


def add_commands(sub):
    r = scene_command(sub, "render", "render a scene to EXR + PNG",
                      "Render SCENE and write an EXR (linear RGB, metadata in the header) and a PNG "
                      "preview next to it.")
    r.add_argument("--spp", type=positive_int, help="samples per pixel (default: the scene's)")
    from ..render import DEFAULT_CHUNK
    add_sampling_args(r, DEFAULT_CHUNK, "random seed (default 0)")
    from ..samplers import SAMPLERS
    r.add_argument("--sampler", choices=SAMPLERS.names(),
                   help="sample pattern (default: the scene's, else independent); see docs/samplers.md")
    r.add_argument("--exposure", type=float, default=0.0, help="PNG exposure in stops (default 0)")
    r.add_argument("--out", help="output file: .exr (linear RGB with metadata and the layers variance and "
                                 "relvariance, and a .png preview next to it) "
                                 "or .png (preview only); default outputs/<scene>.exr")
    r.add_argument("--strict", action="store_true",
                   help="stop at the first non-finite value (names pixel, depth, technique, material)")
    r.set_defaults(func=cmd_render)

    i = sub.add_parser("info", help="describe a scene and the pipeline it will use",
                       description="Print triangles, lights, materials and what the pipeline includes.")
    add_scene_args(i)
    i.set_defaults(func=cmd_info)

    c = sub.add_parser("cache", help="show or clear the fused stages' ahead-of-time packages",
                       description="Print the directory of the compiled packages (MCRENDER_AOT_DIR), their "
                                   "count, size and last use; --clear removes them all, --max-mb N the least "
                                   "recently used until N MB remain.")
    c.add_argument("--clear", action="store_true", help="remove every package and render marker")
    c.add_argument("--max-mb", type=float, help="remove the least recently used packages down to this size")
    c.set_defaults(func=cmd_cache)

    p = sub.add_parser("plugins", help="list the registered plugins and their parameters",
                       description="Print every registry (materials, emitters, shapes, integrators, "
                                   "estimator presets, MIS heuristics) with its parameter tables.")
    p.add_argument("kind", nargs="?", choices=list(ALL), help="only this kind")
    add_plugin_arg(p)
    p.set_defaults(func=cmd_plugins)

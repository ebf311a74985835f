"""Arguments and checks shared by the subcommands; choices and help come from the registries.

Everything that can be known before rendering is checked here, before any work: option values,
the device, whether output files can be written."""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from ..errors import ConfigError
from ..registry import INTEGRATORS, PRESETS, load_plugins

EXIT_BAD_INPUT, EXIT_INTERRUPTED = 2, 130  # and 0: success


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors: `mcrender: error: <what>` and exit code 2."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"mcrender: error: {message} (see {self.prog} --help)\n")


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def add_plugin_arg(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--plugin", action="append", metavar="FILE.py", default=[],
                    help="import a Python file that registers plugins (materials, heuristics, "
                         "presets, integrators) before anything is read (repeatable)")


def add_scene_args(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("scene", help="scene file: mcrender YAML (.yaml) or Mitsuba 3 XML (.xml)")
    sp.add_argument("--device", default="cpu", help="torch device: cpu, cuda or cuda:N (default cpu)")
    sp.add_argument("--param", action="append", metavar="NAME=VALUE",
                    help="value for a Mitsuba XML $NAME parameter (repeatable)")
    sp.add_argument("--resolution", type=positive_int, nargs=2, metavar=("W", "H"),
                    help="film size in pixels (default: the scene's)")
    add_plugin_arg(sp)


def add_integrator_args(sp: argparse.ArgumentParser, full: bool = True) -> None:
    from ..integrators import PathIntegrator
    sp.add_argument("--integrator", choices=INTEGRATORS.names(), help="integrator (default: the scene's)")
    sp.add_argument("--estimator", help=f"estimator preset ({', '.join(PRESETS)}) or a JSON object of "
                                        "EstimatorConfig fields")
    sp.add_argument("--max-depth", type=int, dest="max_depth", help="Mitsuba-style max depth (-1: unlimited)")
    if full:
        sp.add_argument("--rr", choices=PathIntegrator.param("rr").choices, help="Russian roulette rule (path)")
        sp.add_argument("--rr-depth", type=int, dest="rr_depth", help="depth from which roulette applies (path)")
        sp.add_argument("--branching", type=positive_int, help="directions per vertex (distribution)")


def scene_command(sub, name: str, help: str, description: str, full: bool = True) -> argparse.ArgumentParser:
    """A subcommand that renders a scene: scene, device, plugins and integrator options."""
    sp = sub.add_parser(name, help=help, description=description)
    add_scene_args(sp)
    add_integrator_args(sp, full)
    return sp


def add_sampling_args(sp: argparse.ArgumentParser, chunk_default: int, seed_help: str) -> None:
    sp.add_argument("--seed", type=int, default=0, help=seed_help)
    sp.add_argument("--chunk-size", type=positive_int, default=chunk_default, dest="chunk_size",
                    help=f"pixel samples per chunk: bounds memory, fixes the random streams (default {chunk_default})")


def load_cli_plugins(args) -> None:
    load_plugins(getattr(args, "plugin", None) or ())


def check_device(name: str):
    """The torch device for --device, or a one-line error (unknown name, CUDA not available)."""
    import torch
    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError):
        raise ConfigError(f"--device: unknown device {name!r}; use cpu, cuda or cuda:N") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"--device {name}: CUDA is not available here (torch {torch.__version__}, "
                              f"built {'with' if torch.backends.cuda.is_built() else 'without'} CUDA)")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError(f"--device {name}: only {torch.cuda.device_count()} CUDA device(s)")
    elif dev.type != "cpu":
        raise ConfigError(f"--device: {name!r} is not supported; use cpu or cuda")
    return dev


def check_writable(path, option: str) -> Path:
    """Fail now, not after the render, if `path` cannot be written."""
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{option} {p}: cannot create its folder ({exc.strerror})") from None
    if p.is_dir():
        raise ConfigError(f"{option} {p}: is a folder, not a file")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ConfigError(f"{option} {p}: not writable")
    return p


def scene_from_args(args):
    from ..scene import load_scene
    check_device(args.device)
    params = {}
    for p in args.param or []:
        if "=" not in p:
            raise ConfigError(f"--param {p!r}: expected NAME=VALUE")
        k, v = p.split("=", 1)
        params[k] = v
    scene = load_scene(args.scene, device=args.device, params=params)
    if getattr(args, "resolution", None):
        if scene.camera is None:
            raise ConfigError(f"{args.scene}: --resolution needs a camera in the scene")
        scene.camera.set_resolution(*args.resolution)
    return scene


def integrator_spec(scene, args) -> dict:
    """The scene's integrator with the command line's overrides."""
    spec = dict(scene.integrator or {"type": "path"})
    if args.integrator and args.integrator != spec.get("type"):
        spec = {"type": args.integrator}
    if args.estimator:
        est = args.estimator
        if est.lstrip().startswith("{"):
            try:
                est = json.loads(est)
            except json.JSONDecodeError as exc:
                raise ConfigError(f"--estimator: not valid JSON ({exc.msg} at column {exc.colno}); "
                                  "write e.g. '{\"preset\": \"mis\", \"n_light\": 2}'") from None
        spec["estimator"] = est
    if args.max_depth is not None:
        spec["max_depth"] = args.max_depth
    for k in ("rr", "rr_depth", "branching"):
        v = getattr(args, k, None)
        if v is not None:
            spec[k] = v
    return spec

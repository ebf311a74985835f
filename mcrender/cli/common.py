"""Arguments and helpers shared by the subcommands; choices and help come from the registries."""
from __future__ import annotations

import argparse
import json

from ..errors import ConfigError
from ..registry import INTEGRATORS, PRESETS, load_plugins


def add_plugin_arg(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--plugin", action="append", metavar="FILE.py", default=[],
                    help="import a Python file that registers plugins (materials, heuristics, "
                         "presets, integrators) before anything is read (repeatable)")


def add_scene_args(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("scene", help="scene file: mcrender YAML (.yaml) or Mitsuba 3 XML (.xml)")
    sp.add_argument("--device", default="cpu", help="torch device: cpu or cuda (default cpu)")
    sp.add_argument("--param", action="append", metavar="NAME=VALUE",
                    help="value for a Mitsuba XML $NAME parameter (repeatable)")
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
        sp.add_argument("--branching", type=int, help="directions per vertex (distribution)")


def scene_command(sub, name: str, help: str, description: str, full: bool = True) -> argparse.ArgumentParser:
    """A subcommand that renders a scene: scene, device, plugins and integrator options."""
    sp = sub.add_parser(name, help=help, description=description)
    add_scene_args(sp)
    add_integrator_args(sp, full)
    return sp


def add_sampling_args(sp: argparse.ArgumentParser, chunk_default: int, seed_help: str) -> None:
    sp.add_argument("--seed", type=int, default=0, help=seed_help)
    sp.add_argument("--chunk-size", type=int, default=chunk_default, dest="chunk_size",
                    help=f"pixel samples per chunk: bounds memory, fixes the random streams (default {chunk_default})")


def load_cli_plugins(args) -> None:
    load_plugins(getattr(args, "plugin", None) or ())


def scene_from_args(args):
    from ..scene import load_scene
    params = dict(p.split("=", 1) for p in (args.param or []))
    return load_scene(args.scene, device=args.device, params=params)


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
                raise ConfigError(f"--estimator: not valid JSON ({exc.msg} at column {exc.colno})") from None
        spec["estimator"] = est
    if args.max_depth is not None:
        spec["max_depth"] = args.max_depth
    for k in ("rr", "rr_depth", "branching"):
        v = getattr(args, k, None)
        if v is not None:
            spec[k] = v
    return spec

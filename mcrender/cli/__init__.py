"""The `mcrender` command: render, info, plugins, reference, study, evaluate."""
from __future__ import annotations

import argparse
import sys

from ..errors import McRenderError
from . import experiments, render
from .common import load_cli_plugins


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mcrender", description="Differentiable Monte Carlo renderer for "
                                "studying rendering estimators.")
    sub = p.add_subparsers(dest="command", required=True)
    render.add_commands(sub)
    experiments.add_commands(sub)
    return p


def _preload_plugins(argv) -> None:
    """Plugin files must be imported before the parser is built: they add choices to it."""
    argv = list(sys.argv[1:] if argv is None else argv)
    files = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--plugin"]
    files += [a.split("=", 1)[1] for a in argv if a.startswith("--plugin=")]
    load_cli_plugins(argparse.Namespace(plugin=files))


def main(argv=None) -> int:
    try:
        _preload_plugins(argv)
        parser = build_parser()
        args = parser.parse_args(argv)
        return args.func(args) or 0
    except McRenderError as exc:
        print(f"mcrender: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

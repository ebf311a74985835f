"""The `mcrender` command: render, info, cache, plugins, reference, study, evaluate.

Exit codes: 0 success, 2 bad input (one line on stderr: the file, option or field and what is
allowed), 130 interrupted by Ctrl-C (what was kept, and how to resume, is printed)."""
from __future__ import annotations

import sys

from .. import __version__
from ..errors import McRenderError
from . import experiments, render
from .common import EXIT_BAD_INPUT, EXIT_INTERRUPTED, Parser, load_cli_plugins


def build_parser() -> Parser:
    p = Parser(prog="mcrender", description="Differentiable Monte Carlo renderer for studying rendering "
                                            "estimators. Exit codes: 0 ok, 2 bad input, 130 interrupted.")
    p.add_argument("--version", action="version", version=f"mcrender {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    render.add_commands(sub)
    experiments.add_commands(sub)
    return p


def _preload_plugins(argv) -> None:
    """Plugin files must be imported before the parser is built: they add choices to it."""
    import argparse
    argv = list(sys.argv[1:] if argv is None else argv)
    files = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--plugin"]
    files += [a.split("=", 1)[1] for a in argv if a.startswith("--plugin=")]
    load_cli_plugins(argparse.Namespace(plugin=files))


def main(argv=None) -> int:
    try:
        _preload_plugins(argv)
        parser = build_parser()
        args = parser.parse_args(argv)
        code = args.func(args) or 0
        _leave_process_group()
        return code
    except McRenderError as exc:
        print(f"mcrender: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:  # (render and reference report what they kept themselves)
        print("mcrender: interrupted; references keep their checkpoints (re-run the same command to "
              "resume them), other unfinished work is not kept", file=sys.stderr)
        return EXIT_INTERRUPTED


def _leave_process_group() -> None:
    import torch.distributed as dist
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


if __name__ == "__main__":
    sys.exit(main())

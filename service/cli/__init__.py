"""The ``demcal`` command line.

Each part of the project registers its own sub-commands here; this module only dispatches, so
that ``demcal design`` works without the service and ``demcal simulate`` without the statistics.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

# Modules that provide ``register(subparsers)``; each adds sub-commands that set ``func``.
_COMMAND_MODULES = (
    "engine.scenes.cli",  # simulate, scene run
    "engine.doe.cli",  # design, analyse
    "service.cli.commands",  # serve, worker, calibrate, and the client commands
    "service.cli.gap",  # gap diagnose, gap benchmark, gap effects
)


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = argparse.ArgumentParser(
        prog="demcal", description="DEM calibration: simulate, design, analyse, serve, calibrate"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a part not built yet must not break the others
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] | None = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""``python -m worker`` and ``demcal worker``: the flags of a worker process and its start."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from service.config import add_store_arguments, settings_from_args


def add_worker_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``demcal worker`` (and ``python -m worker``)."""
    add_store_arguments(p)
    p.add_argument("--poll-seconds", type=float, help="idle poll interval (DEMCAL_POLL_SECONDS)")
    p.add_argument("--no-warm-up", dest="warm_up", action="store_false", default=None,
                   help="skip compiling/loading the numba kernels at start")
    p.add_argument("--max-jobs", type=int, default=None, help="exit after this many jobs")
    p.add_argument("--exit-when-idle", action="store_true", help="exit when the queue is empty")


def worker_cmd(args: argparse.Namespace) -> int:
    from worker.runner import main

    return main(settings_from_args(args), max_jobs=args.max_jobs,
                exit_when_idle=args.exit_when_idle)


def worker_main(argv: Sequence[str]) -> int:
    """``python -m worker [flags]``."""
    p = argparse.ArgumentParser(prog="python -m worker", description="a demcal worker process")
    add_worker_arguments(p)
    return worker_cmd(p.parse_args(list(argv)))

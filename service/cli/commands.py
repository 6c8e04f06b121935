"""``demcal serve``, ``demcal worker``, ``demcal calibrate`` and the client commands.

``service.cli`` imports this module and calls :func:`register`; the commands themselves live in
``service.cli.server`` (serve), ``worker.cli`` (worker), ``service.cli.calibrate`` and here
(status, submit). Every flag has a ``DEMCAL_*``
environment twin (see :class:`service.config.Settings`); a flag given wins.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from engine.scenes.presets import PRESET_NAMES
from service.cli.calibrate import add_calibrate_arguments, calibrate_main
from service.cli.server import add_serve_arguments, serve_main
from worker.cli import add_worker_arguments, worker_cmd


def _add_client_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--url", default=None,
                   help="server URL (DEMCAL_URL; default http://127.0.0.1:8000)")
    p.add_argument("--token", default=None, help="bearer token (DEMCAL_API_TOKEN)")


def _client(args: argparse.Namespace) -> Any:
    from service.client import Client

    return Client(args.url, token=args.token)


def _status_cmd(args: argparse.Namespace) -> int:
    with _client(args) as c:
        out = {"health": c.health().model_dump(mode="json"),
               "queue": c.queue().model_dump(mode="json"),
               "workers": [w.model_dump(mode="json") for w in c.workers().data],
               "throughput": c.throughput().model_dump(mode="json")}
    print(json.dumps(out, indent=2))
    return 0


def _submit_cmd(args: argparse.Namespace) -> int:
    from engine.params import ParameterError, parse_assignment

    try:
        values = dict(parse_assignment(a) for a in args.set or [])
    except ParameterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    with _client(args) as c:
        sim = c.create_simulation(parameter_set=args.parameter_set, parameters=values,
                                  preset=args.preset, replicates=args.replicates, seed=args.seed,
                                  force=args.force)
        print(f"simulation {sim.id}: {len(sim.jobs)} job(s) {sim.status}", file=sys.stderr)
        if args.no_wait:
            print(sim.model_dump_json(indent=2))
            return 0
        sim = c.wait_simulation(sim.id, progress=True)
        for row in c.simulation_rows(sim.id):
            print(json.dumps(row))
        return 0 if sim.status == "succeeded" else 1


def register(subparsers: Any) -> None:
    """Add ``serve``, ``worker``, ``calibrate``, ``status`` and ``submit``."""
    p = subparsers.add_parser("serve", help="run the HTTP API and a local worker pool")
    add_serve_arguments(p)
    p.set_defaults(func=serve_main)

    p = subparsers.add_parser("worker", help="run a worker against the database")
    add_worker_arguments(p)
    p.set_defaults(func=worker_cmd)

    p = subparsers.add_parser("calibrate", help="run the study's whole calibration workflow")
    add_calibrate_arguments(p)
    _add_client_args(p)
    p.set_defaults(func=calibrate_main)

    p = subparsers.add_parser("status", help="health, queue, workers and throughput of a server")
    _add_client_args(p)
    p.set_defaults(func=_status_cmd)

    p = subparsers.add_parser("submit", help="submit a simulation to a server and wait for it")
    _add_client_args(p)
    p.add_argument("--parameter-set", default="study-calibrated")
    p.add_argument("--set", action="append", metavar="NAME=VALUE", help="parameter, SI units")
    p.add_argument("--preset", choices=PRESET_NAMES, default="quick")
    p.add_argument("--replicates", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--force", action="store_true", help="run even if stored")
    p.add_argument("--no-wait", action="store_true", help="print the submission and exit")
    p.set_defaults(func=_submit_cmd)

"""``demcal serve``, ``demcal worker``, ``demcal calibrate`` and the client commands.

``service.cli`` imports this module and calls :func:`register`. Every flag has a ``DEMCAL_*``
environment twin (see :class:`service.config.Settings`); a flag given wins.
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from engine.scenes.presets import PRESET_NAMES
from service.config import Settings, get_settings


def _add_store_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--db", dest="db_path", help="SQLite file (DEMCAL_DB_PATH; demcal.sqlite)")
    p.add_argument("--data-dir", dest="data_dir", help="result files (DEMCAL_DATA_DIR)")
    p.add_argument("--lease-seconds", type=float, help="job lease (DEMCAL_LEASE_SECONDS; 60)")
    p.add_argument("--heartbeat-seconds", type=float,
                   help="lease renewal interval (DEMCAL_HEARTBEAT_SECONDS; lease/3)")
    p.add_argument("--max-attempts", type=int, help="tries per job (DEMCAL_MAX_ATTEMPTS; 3)")
    p.add_argument("--log-level", help="debug, info, warning (DEMCAL_LOG_LEVEL)")


def add_worker_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``demcal worker`` (and ``python -m worker``)."""
    _add_store_args(p)
    p.add_argument("--poll-seconds", type=float, help="idle poll interval (DEMCAL_POLL_SECONDS)")
    p.add_argument("--no-warm-up", dest="warm_up", action="store_false", default=None,
                   help="skip compiling/loading the numba kernels at start")
    p.add_argument("--max-jobs", type=int, default=None, help="exit after this many jobs")
    p.add_argument("--exit-when-idle", action="store_true", help="exit when the queue is empty")


def add_serve_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``demcal serve``."""
    _add_store_args(p)
    p.add_argument("--host", help="interface (DEMCAL_HOST; 127.0.0.1)")
    p.add_argument("--port", type=int, help="port (DEMCAL_PORT; 8000)")
    p.add_argument("--workers", type=int,
                   help="local worker processes, 0 for none (DEMCAL_WORKERS; 2)")
    p.add_argument("--allow-open", action="store_true",
                   help="listen on a non-loopback interface without DEMCAL_API_TOKEN "
                        "(anyone who can reach it may write)")


def _is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


_SETTING_FLAGS = ("db_path", "data_dir", "lease_seconds", "heartbeat_seconds", "max_attempts",
                  "log_level", "poll_seconds", "warm_up", "host", "port", "workers")


def settings_from_args(args: argparse.Namespace) -> Settings:
    """Settings from the environment with the flags that were given on top."""
    return get_settings(**{k: getattr(args, k, None) for k in _SETTING_FLAGS})


# -- serve -----------------------------------------------------------------------------------
def open_store(settings: Settings) -> str | None:
    """Create (or upgrade) the database and the files folder and check that both take writes;
    None when they do, else one sentence saying why not."""
    from sqlalchemy.exc import DatabaseError

    from service.db import Database, storage_reason

    path = settings.db_path
    try:
        db = Database(path, settings.busy_timeout_ms)
        try:
            db.create_all()
            writable, reason = db.writable()
        finally:
            db.dispose()
        if not writable:
            return f"the database {path} does not take writes ({reason})"
        settings.files_dir.mkdir(parents=True, exist_ok=True)
        probe = settings.files_dir / ".demcal-write-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except DatabaseError as exc:
        return f"cannot use the database {path} ({storage_reason(exc)})"
    except OSError as exc:
        where = exc.filename or path
        return f"cannot write {where} ({exc.strerror or exc})"
    return None


@contextmanager
def running_server(settings: Settings, *, pool: bool = True,
                   sock: socket.socket | None = None) -> Iterator[str]:
    """Run uvicorn (and the local worker pool) in this process; yields the base URL.

    Used by ``demcal calibrate`` without ``--url`` (an embedded server on a free port).
    """
    import uvicorn

    from service.app import create_app
    from service.pool import WorkerPool

    problem = open_store(settings)
    if problem is not None:
        raise RuntimeError(problem)
    if sock is None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((settings.host, settings.port))
    host, port = sock.getsockname()[:2]
    config = uvicorn.Config(create_app(settings), log_level="warning", lifespan="on")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    workers = WorkerPool(settings) if pool else None
    try:
        while not server.started:
            if not thread.is_alive():
                raise RuntimeError("embedded server failed to start")
            threading.Event().wait(0.05)
        if workers is not None:
            workers.start()
        yield f"http://{host}:{port}"
    finally:
        if workers is not None:
            workers.stop()
        server.should_exit = True
        thread.join(timeout=15)
        sock.close()


def serve_main(args: argparse.Namespace) -> int:
    """``demcal serve``: uvicorn in the foreground plus the local worker pool."""
    import uvicorn

    from service.app import create_app
    from service.pool import WorkerPool

    settings = settings_from_args(args)
    if not _is_loopback(settings.host) and settings.token is None and \
            not getattr(args, "allow_open", False):
        print(f"demcal serve: error: host {settings.host!r} is reachable from other machines "
              "and no DEMCAL_API_TOKEN is set, so every write endpoint would be open; set a "
              "token or pass --allow-open", file=sys.stderr)
        return 2
    logging.basicConfig(level=settings.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    problem = open_store(settings)
    if problem is not None:
        print(f"demcal serve: error: {problem}", file=sys.stderr)
        return 2
    pool = WorkerPool(settings)
    pool.start()
    print(f"demcal: database {settings.db_path.resolve()}, {pool.size} local worker(s), "
          f"http://{settings.host}:{settings.port}/docs", file=sys.stderr, flush=True)
    try:
        uvicorn.run(create_app(settings), host=settings.host, port=settings.port,
                    log_level=settings.log_level.lower())
    finally:
        pool.stop()
    return 0


# -- worker ----------------------------------------------------------------------------------
def _worker_cmd(args: argparse.Namespace) -> int:
    from worker.runner import main

    return main(settings_from_args(args), max_jobs=args.max_jobs,
                exit_when_idle=args.exit_when_idle)


def worker_main(argv: Sequence[str]) -> int:
    """``python -m worker [flags]``."""
    p = argparse.ArgumentParser(prog="python -m worker", description="a demcal worker process")
    add_worker_arguments(p)
    return _worker_cmd(p.parse_args(list(argv)))


# -- client commands -------------------------------------------------------------------------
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
    p.set_defaults(func=_worker_cmd)

    from service.calibrate_cmd import add_calibrate_arguments, calibrate_main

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

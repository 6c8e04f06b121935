"""``demcal serve`` and the embedded server of ``demcal calibrate``: uvicorn over the HTTP app,
with the local worker pool beside it."""

from __future__ import annotations

import argparse
import logging
import socket
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from service.config import Settings, add_store_arguments, settings_from_args


def add_serve_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``demcal serve``."""
    add_store_arguments(p)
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


def open_store(settings: Settings) -> str | None:
    """Create (or upgrade) the database and the files folder and check that both take writes;
    None when they do, else one sentence saying why not."""
    from sqlalchemy.exc import DatabaseError

    from service.store.db import Database, storage_reason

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

    from service.cli.pool import WorkerPool
    from service.http.app import create_app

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

    from service.cli.pool import WorkerPool
    from service.http.app import create_app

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

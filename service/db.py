"""SQLite engine and sessions: WAL journal, busy timeout, explicit transactions.

pysqlite's own transaction handling is switched off (``isolation_level=None``) and every
transaction is begun here, as SQLAlchemy's SQLite notes recommend. Sessions from
:func:`write_session` begin with ``BEGIN IMMEDIATE``: they take SQLite's write lock at the start,
so a read-then-write inside them (claim, idempotency check, calibration step) cannot interleave
with another process's write. Read sessions begin deferred and, under WAL, never block writers.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

_IMMEDIATE = "demcal_begin_immediate"


class Database:
    """One SQLite file: an engine, a read session factory and a write session factory."""

    def __init__(self, path: str | Path, busy_timeout_ms: int = 30000):
        self.path = Path(path).resolve()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.busy_timeout_ms = busy_timeout_ms
        self.engine: Engine = create_engine(
            f"sqlite+pysqlite:///{self.path}",
            connect_args={"timeout": busy_timeout_ms / 1000.0, "check_same_thread": False},
        )
        _install_pragmas(self.engine, busy_timeout_ms)
        self._write_engine = self.engine.execution_options(**{_IMMEDIATE: True})
        self._read = sessionmaker(bind=self.engine, expire_on_commit=False)
        self._write = sessionmaker(bind=self._write_engine, expire_on_commit=False)
        self._init_lock = threading.Lock()

    def create_all(self) -> None:
        """Create missing tables and seed the built-in parameter sets (idempotent)."""
        from service.models import Base
        from service.seed import seed_builtin_parameter_sets

        with self._init_lock:
            Base.metadata.create_all(self._write_engine)
            with self.write_session() as session:
                seed_builtin_parameter_sets(session)

    @contextmanager
    def read_session(self) -> Iterator[Session]:
        """A session for reads; rolled back at the end."""
        session = self._read()
        try:
            yield session
        finally:
            session.rollback()
            session.close()

    @contextmanager
    def write_session(self) -> Iterator[Session]:
        """A ``BEGIN IMMEDIATE`` transaction, committed on success and rolled back on error."""
        session = self._write()
        try:
            yield session
            session.commit()
        except BaseException:
            session.rollback()
            raise
        finally:
            session.close()

    def dispose(self) -> None:
        self.engine.dispose()


def _install_pragmas(engine: Engine, busy_timeout_ms: int) -> None:
    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None  # we emit BEGIN ourselves
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Any) -> None:
        immediate = conn.get_execution_options().get(_IMMEDIATE, False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

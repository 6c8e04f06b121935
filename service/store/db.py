"""SQLite engine and sessions: WAL journal, busy timeout, explicit transactions.

pysqlite's own transaction handling is switched off (``isolation_level=None``) and every
transaction is begun here, as SQLAlchemy's SQLite notes recommend. Sessions from
:func:`write_session` begin with ``BEGIN IMMEDIATE``: they take SQLite's write lock at the start,
so a read-then-write inside them (claim, idempotency check, calibration step) cannot interleave
with another process's write. Read sessions begin deferred and, under WAL, never block writers.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.exc import DatabaseError, IntegrityError
from sqlalchemy.orm import Session, sessionmaker

_IMMEDIATE = "demcal_begin_immediate"
LIST_STAMP_TABLES = ("simulations", "jobs", "results")
"""Tables whose every change bumps ``list_stamp.n`` (a trigger in the file, so that writes of
every process count): a page of the simulation list built at stamp n is that page while the
stamp stays n (see ``service.domain.views.SimulationPages``)."""
_STAMP_DDL = [
    "CREATE TABLE IF NOT EXISTS list_stamp (id INTEGER PRIMARY KEY CHECK (id = 1), "
    "n INTEGER NOT NULL)",
    "INSERT OR IGNORE INTO list_stamp (id, n) VALUES (1, 0)",
    *(f"CREATE TRIGGER IF NOT EXISTS list_stamp_{table}_{op.lower()} AFTER {op} ON {table} "
      "BEGIN UPDATE list_stamp SET n = n + 1 WHERE id = 1; END"
      for table in LIST_STAMP_TABLES for op in ("INSERT", "UPDATE", "DELETE")),
]
_CHANGES_AT_BEGIN = "demcal_changes_at_begin"
PROBE_SECONDS = 2.0  # least interval between two write probes of :meth:`Database.writable`


def is_storage_error(exc: BaseException) -> bool:
    """True for a failure of the store itself (full disk, read-only file, I/O error, lock
    timeout), as opposed to a constraint the data broke."""
    return isinstance(exc, DatabaseError) and not isinstance(exc, IntegrityError)


def storage_reason(exc: BaseException) -> str:
    """SQLite's one-line reason for a failed operation."""
    return str(getattr(exc, "orig", None) or exc).splitlines()[0].strip()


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
        # the last write that failed for a storage reason and the last that committed: the
        # database counts as unwritable while the failure is the newer of the two
        self._state_lock = threading.Lock()
        self.last_failure: tuple[float, str] | None = None
        self.last_commit = 0.0
        self._probed: tuple[float, str | None] = (0.0, None)

    def create_all(self) -> None:
        """Create missing tables and seed the built-in parameter sets (idempotent)."""
        from service.store.models import Base
        from service.store.seed import seed_builtin_parameter_sets

        with self._init_lock:
            Base.metadata.create_all(self._write_engine)
            with self.write_session() as session:
                for statement in _STAMP_DDL:
                    session.connection().exec_driver_sql(statement)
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
        changed = False
        try:
            yield session
            session.flush()
            if session.in_transaction():
                conn = session.connection()
                changed = _changes(conn) != conn.info.get(_CHANGES_AT_BEGIN)
            session.commit()
        except BaseException as exc:
            if is_storage_error(exc):
                self.note_failure(exc)
            try:
                session.rollback()
            except DatabaseError:  # the failure that brought us here may forbid it too
                pass
            raise
        finally:
            session.close()
        if changed:  # a commit that wrote rows: the store takes writes again
            self.last_commit = time.time()

    # -- storage health ----------------------------------------------------------------------
    def note_failure(self, exc: BaseException | str) -> None:
        reason = exc if isinstance(exc, str) else storage_reason(exc)
        with self._state_lock:
            self.last_failure = (time.time(), reason)

    def _probe(self) -> str | None:
        """One real write (the header's user_version, rewritten unchanged) in its own
        transaction; None when it committed, else SQLite's reason."""
        try:
            with self.engine.connect() as conn:
                conn = conn.execution_options(**{_IMMEDIATE: True})
                with conn.begin():
                    v = int(conn.exec_driver_sql("PRAGMA user_version").scalar() or 0)
                    conn.exec_driver_sql(f"PRAGMA user_version = {v}")
        except DatabaseError as exc:
            return storage_reason(exc)
        except OSError as exc:
            return str(exc)
        return None

    def writable(self) -> tuple[bool, str | None]:
        """(whether writes succeed now, the reason when not).

        A write probe runs at most every ``PROBE_SECONDS``; a storage failure of any write
        since the last successful commit counts too (a full disk may still take the probe's
        one page while refusing a larger write).
        """
        t = time.time()
        with self._state_lock:
            probed_at, reason = self._probed
            due = t - probed_at >= PROBE_SECONDS
        if due:
            reason = self._probe()
            with self._state_lock:
                self._probed = (t, reason)
        if reason is not None:
            return False, reason
        failure = self.last_failure
        if failure is not None and failure[0] > self.last_commit:
            return False, failure[1]
        return True, None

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
        if immediate:
            conn.info[_CHANGES_AT_BEGIN] = _changes(conn)


def _changes(conn: Any) -> int:
    """Rows this SQLite connection has changed since it opened (``sqlite3_total_changes``)."""
    return int(conn.connection.dbapi_connection.total_changes)

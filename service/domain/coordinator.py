"""The server's background loop: reclaim expired leases and move calibrations forward.

It runs in a thread of the API process, once a second. Every step it takes is idempotent and
made in a ``BEGIN IMMEDIATE`` transaction, so a restarted server (or two servers on one file)
picks up exactly where the last one stopped.
"""

from __future__ import annotations

import logging
import threading

from sqlalchemy.exc import DatabaseError

from service.config import Settings
from service.store import queue
from service.store.db import Database, is_storage_error, storage_reason

log = logging.getLogger("demcal.coordinator")
MAX_BACKOFF_SECONDS = 30.0


class Coordinator:
    def __init__(self, db: Database, settings: Settings, interval: float = 1.0):
        self.db = db
        self.settings = settings
        self.interval = interval
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="coordinator", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    def tick(self) -> None:
        """One pass: reclaim leases, then advance every active calibration."""
        with self.db.write_session() as session:
            requeued, failed = queue.reclaim_expired(session)
        if requeued or failed:
            log.info("leases expired: requeued %s, failed %s", requeued, failed)
        from service.domain.workflow import advance_all

        advance_all(self.db, self.settings)

    def _loop(self) -> None:
        # while the database refuses writes (disk full, read-only file) the pass is retried with
        # a back-off, and the log says so once, not with a traceback every second
        delay = self.interval
        down: str | None = None
        while not self._stop.wait(delay):
            try:
                self.tick()
            except DatabaseError as exc:
                if not is_storage_error(exc):
                    log.exception("coordinator pass failed")
                    continue
                reason = storage_reason(exc)
                if down is None:
                    log.warning("the database refuses writes (%s); the coordinator retries with "
                                "back-off up to %.0f s", reason, MAX_BACKOFF_SECONDS)
                down = reason
                delay = min(max(delay * 2, 1.0), MAX_BACKOFF_SECONDS)
                continue
            except Exception:
                log.exception("coordinator pass failed")
                delay = min(max(delay * 2, 1.0), MAX_BACKOFF_SECONDS)
                continue
            if down is not None:
                log.warning("the database takes writes again; the coordinator goes on")
                down = None
            delay = self.interval

"""The server's background loop: reclaim expired leases and move calibrations forward.

It runs in a thread of the API process, once a second. Every step it takes is idempotent and
made in a ``BEGIN IMMEDIATE`` transaction, so a restarted server (or two servers on one file)
picks up exactly where the last one stopped.
"""

from __future__ import annotations

import logging
import threading

from service import queue
from service.config import Settings
from service.db import Database

log = logging.getLogger("demcal.coordinator")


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
        from service.workflow import advance_all

        advance_all(self.db, self.settings)

    def _loop(self) -> None:
        while not self._stop.wait(self.interval):
            try:
                self.tick()
            except Exception:
                log.exception("coordinator pass failed")

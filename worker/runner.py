"""The worker process: warm up, then claim jobs from the SQLite queue and run them.

A worker holds one job at a time. A background thread beats every ``heartbeat_interval``: it
renews the lease of the job in hand and records the worker's own heartbeat (``workers`` table).
The engine's progress callback stores the latest report at most once per ``progress_seconds``
(and renews the lease as well, in case a long kernel call starves the heartbeat thread). When
the lease is found lost (the job was cancelled, or reclaimed after this worker stalled), the
callback raises :class:`JobAborted` and the run is dropped without writing anything.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
import traceback
import uuid
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.exc import DatabaseError

from service.config import Settings
from service.store import queue
from service.store.db import Database, is_storage_error, storage_reason
from service.store.models import WorkerRecord, now
from worker.tasks import PermanentError, run_job

log = logging.getLogger("demcal.worker")

MAX_STORAGE_BACKOFF_SECONDS = 30.0


def error_summary(exc: BaseException) -> str:
    """The error's last line (type and message): what a job's public record shows. The whole
    traceback, with the server's source paths, goes to the worker's log only."""
    return "".join(traceback.format_exception_only(type(exc), exc)).strip()[-2000:]


class JobAborted(Exception):
    """Raised inside a run when its job must stop (lease lost, cancelled, worker stopping)."""


class Worker:
    """One worker process's loop. ``run()`` returns when stopped (signal or ``stop()``)."""

    def __init__(self, settings: Settings, worker_id: str | None = None,
                 db: Database | None = None):
        self.settings = settings
        self.db = db or Database(settings.db_path, settings.busy_timeout_ms)
        # opaque: it is shown on public reads (jobs' lease owner, events); the host and pid are
        # in the worker's record, shown to the operator only
        self.id = worker_id or f"worker-{uuid.uuid4().hex[:12]}"
        self.retry = queue.RetryStrategy(max_attempts=settings.max_attempts)
        self._stop = threading.Event()
        self._lost = threading.Event()
        self._job: queue.ClaimedJob | None = None
        self._job_lock = threading.Lock()
        self._last_progress = 0.0
        self._last_renew = 0.0
        self.succeeded = 0
        self.failed = 0
        self._storage_down: str | None = None  # the reason, while the database refuses us
        self._storage_delay = 0.0

    # -- lifecycle -------------------------------------------------------------------------
    def stop(self, *_: Any) -> None:
        """Ask the loop to end; a job in hand is released back to the queue."""
        self._stop.set()

    def install_signal_handlers(self) -> None:
        signal.signal(signal.SIGTERM, self.stop)
        signal.signal(signal.SIGINT, self.stop)

    # -- the database failing (disk full, read-only): wait and retry, one line per change ---
    def _storage_failed(self, exc: BaseException) -> None:
        reason = storage_reason(exc)
        self._storage_delay = min(max(self._storage_delay * 2, 1.0), MAX_STORAGE_BACKOFF_SECONDS)
        if self._storage_down is None:
            log.warning("worker %s: the database refuses writes (%s); retrying with back-off "
                        "up to %.0f s", self.id, reason, MAX_STORAGE_BACKOFF_SECONDS)
        self._storage_down = reason
        self._stop.wait(self._storage_delay)

    def _storage_ok(self) -> None:
        if self._storage_down is not None:
            log.warning("worker %s: the database takes writes again", self.id)
        self._storage_down, self._storage_delay = None, 0.0

    def _start(self) -> bool:
        """Create the tables and record this worker, waiting while the database fails."""
        while not self._stop.is_set():
            try:
                self.db.create_all()
                self._record(state="warming")
                self._storage_ok()
                return True
            except DatabaseError as exc:
                if not is_storage_error(exc):
                    raise
                self._storage_failed(exc)
        return False

    def run(self, max_jobs: int | None = None, exit_when_idle: bool = False) -> int:
        """Warm up, then work until stopped; returns the number of jobs finished.

        While the database refuses writes (full disk, read-only file, lock timeout) the worker
        waits with a back-off instead of failing, and goes on when it takes writes again.
        """
        done = 0
        if not self._start():
            self.db.dispose()
            return done
        beat = threading.Thread(target=self._beat_loop, name="heartbeat", daemon=True)
        beat.start()
        if self.settings.warm_up:
            self._warm_up()
        try:
            self._record(state="idle")
            while not self._stop.is_set():
                try:
                    job = queue.claim(self.db, self.id, self.settings.lease_seconds)
                    self._storage_ok()
                except DatabaseError as exc:
                    if not is_storage_error(exc):
                        raise
                    self._storage_failed(exc)
                    continue
                if job is None:
                    if exit_when_idle:
                        break
                    self._stop.wait(self.settings.poll_seconds)
                    continue
                self._run_one(job)
                done += 1
                if max_jobs is not None and done >= max_jobs:
                    break
        except DatabaseError as exc:
            if not is_storage_error(exc):
                raise
        finally:
            self._stop.set()
            beat.join(timeout=5)
            try:
                self._record(state="stopped", current_job_id=None)
            except DatabaseError as exc:
                log.warning("worker %s: could not record its stop (%s)", self.id,
                            storage_reason(exc))
            self.db.dispose()
        return done

    def _warm_up(self) -> None:
        t0 = time.perf_counter()
        try:
            from engine.api import warm_up

            warm_up()
            log.info("worker %s warmed up in %.1f s", self.id, time.perf_counter() - t0)
        except Exception:  # a broken engine shows up as failed jobs, with the traceback
            log.exception("warm-up failed")

    # -- one job ---------------------------------------------------------------------------
    def _run_one(self, job: queue.ClaimedJob) -> None:
        with self._job_lock:
            self._job = job
            self._lost.clear()
            self._last_renew = self._last_progress = 0.0
        self._record(state="busy", current_job_id=job.id)
        log.info("worker %s: job %d (%s) attempt %d", self.id, job.id, job.kind, job.attempt)
        try:
            outcome = run_job(job, self._progress, self.settings.files_dir.resolve())
        except JobAborted:
            if self._stop.is_set() and not self._lost.is_set():
                queue.release(self.db, job)
            log.info("job %d aborted", job.id)
        except PermanentError as exc:
            reason = str(exc)
            log.warning("job %d attempt %d failed for good: %s", job.id, job.attempt, reason)
            self._store(job, lambda: queue.fail(self.db, job, reason, retryable=False,
                                                retry=self.retry))
            self.failed += 1
        except Exception as exc:
            log.warning("job %d attempt %d failed", job.id, job.attempt, exc_info=True)
            summary = error_summary(exc)
            status = self._store(job, lambda: queue.fail(self.db, job, summary,
                                                         retry=self.retry))
            log.warning("job %d attempt %d -> %s", job.id, job.attempt, status)
            self.failed += 1
        else:
            try:
                self._store(job, lambda: queue.complete(
                    self.db, job, outcome.payload, angle_deg=outcome.angle_deg,
                    files_dir=outcome.files_dir, wall_s=outcome.wall_s))
                self.succeeded += 1
            except queue.LeaseLost:
                log.warning("job %d finished after its lease was lost; result dropped", job.id)
        finally:
            with self._job_lock:
                self._job = None
            self._store(None, lambda: self._record(state="idle", current_job_id=None))

    def _store(self, job: queue.ClaimedJob | None, write: Any) -> Any:
        """Run ``write`` (one transaction), retrying while the database refuses writes, until
        the job's lease would have expired (then the queue reclaims the job anyway)."""
        deadline = time.monotonic() + self.settings.lease_seconds
        while True:
            try:
                out = write()
                self._storage_ok()
                return out
            except DatabaseError as exc:
                if not is_storage_error(exc):
                    raise
                self._storage_failed(exc)
                if self._stop.is_set() or time.monotonic() > deadline:
                    if job is not None:
                        log.warning("job %d: its outcome could not be stored; the queue will "
                                    "retry it once its lease expires", job.id)
                    return None

    def _progress(self, report: dict[str, Any]) -> None:
        """Engine progress callback: throttled store + lease renewal; aborts when told to."""
        if self._stop.is_set() or self._lost.is_set():
            raise JobAborted()
        job = self._job
        if job is None:
            return
        t = time.monotonic()
        due_progress = t - self._last_progress >= self.settings.progress_seconds
        due_renew = t - self._last_renew >= self.settings.heartbeat_interval
        if not (due_progress or due_renew):
            return
        report = {**report, "updated_at": now()}
        if not queue.save_progress(self.db, job, report, self.settings.lease_seconds):
            self._lost.set()
            raise JobAborted()
        self._last_progress = self._last_renew = t

    # -- heartbeat -------------------------------------------------------------------------
    def _beat_loop(self) -> None:
        # a pool member whose server died (even by SIGKILL) must not live on as an orphan: the
        # pool names its pid, and a changed parent means it is gone
        parent = os.environ.get("DEMCAL_PARENT_PID")
        while not self._stop.wait(self.settings.heartbeat_interval):
            if parent is not None and os.getppid() != int(parent):
                log.warning("worker %s: parent %s is gone; stopping", self.id, parent)
                self.stop()
                break
            try:
                with self._job_lock:
                    job = self._job
                if job is not None and not queue.heartbeat(self.db, job,
                                                           self.settings.lease_seconds):
                    # the main thread may have finished this job and claimed the next one while
                    # we beat outside the lock: a late False for the old job must not abort it
                    with self._job_lock:
                        if self._job is job:
                            self._lost.set()
                self._record()
            except DatabaseError as exc:  # keep beating through a full disk or a lock timeout
                if is_storage_error(exc):
                    if self._storage_down is None:
                        log.warning("worker %s: heartbeat not stored (%s)", self.id,
                                    storage_reason(exc))
                    self._storage_down = storage_reason(exc)
                else:
                    log.exception("heartbeat failed")
            except Exception:
                log.exception("heartbeat failed")

    def _record(self, state: str | None = None, **fields: Any) -> None:
        """Upsert this worker's row with its heartbeat time and counters."""
        from engine import ENGINE_VERSION

        values: dict[str, Any] = {"heartbeat_at": now(), "jobs_succeeded": self.succeeded,
                                  "jobs_failed": self.failed, **fields}
        if state is not None:
            values["state"] = state
        with self.db.write_session() as session:
            exists = session.scalar(select(WorkerRecord.id).where(WorkerRecord.id == self.id))
            if exists is None:
                session.add(WorkerRecord(id=self.id, hostname=socket.gethostname(),
                                         pid=os.getpid(), engine_version=ENGINE_VERSION,
                                         started_at=now(), **values))
            else:
                session.execute(update(WorkerRecord).where(WorkerRecord.id == self.id)
                                .values(**values))


def main(settings: Settings, max_jobs: int | None = None, exit_when_idle: bool = False) -> int:
    """Entry point of ``demcal worker`` and of each pool process."""
    logging.basicConfig(level=settings.log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    w = Worker(settings)
    w.install_signal_handlers()
    w.run(max_jobs=max_jobs, exit_when_idle=exit_when_idle)
    return 0

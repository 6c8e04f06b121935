"""The job queue on SQLite: submit, claim, heartbeat, progress, complete, fail, cancel, reclaim.

Semantics (vocabulary as procrastinate/arq):

- A job is ``queued`` until a worker claims it. The claim is one statement,
  ``UPDATE jobs ... WHERE id = (SELECT id ... LIMIT 1) RETURNING ...``, inside a
  ``BEGIN IMMEDIATE`` transaction, so two workers can never take the same job.
- A claimed job is ``running`` under a lease (owner, expiry). The worker renews the lease with a
  heartbeat; a lease that expires is reclaimed: the job goes back to ``queued`` (attempts left)
  or to ``failed`` (no attempts left). Every claim counts an attempt.
- Completion writes the result row and flips the status in one transaction, and only while the
  worker still holds the lease for that attempt; ``results.job_id`` is unique, so a job's result is
  written exactly once even if a lost worker comes back.
- Identical (kind, parameters, preset, seed, engine version, model, overrides) share a cache key;
  unless ``force`` is set, a new job with a key that already has a result is born ``succeeded``
  and points at that result (``reused``); a worker makes the same check at claim time.
- ``cancel`` stops a queued job at once and a running one at its next heartbeat/progress report.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, or_, select, update
from sqlalchemy.orm import Session

from service.store.db import Database
from service.store.models import Job, JobEvent, JobKind, JobStatus, Result, now


class LeaseLost(RuntimeError):
    """The worker no longer holds the job's lease (expired and reclaimed, or cancelled)."""


@dataclass(frozen=True)
class RetryStrategy:
    """How many times a job is tried and how long a failed attempt waits before the next."""

    max_attempts: int = 3
    backoff_seconds: float = 1.0
    backoff_factor: float = 2.0
    max_backoff_seconds: float = 60.0

    def delay(self, attempt: int) -> float:
        """Seconds to wait after failed attempt number ``attempt`` (1-based)."""
        d = self.backoff_seconds * self.backoff_factor ** max(attempt - 1, 0)
        return float(min(d, self.max_backoff_seconds))


@dataclass(frozen=True)
class ClaimedJob:
    """A job as a worker holds it: immutable, with the lease it was claimed under."""

    id: int
    kind: str
    payload: dict[str, Any]
    attempt: int
    max_attempts: int
    cache_key: str
    worker_id: str


def _rowcount(result: Any) -> int:
    """Rows an UPDATE matched (``CursorResult.rowcount``)."""
    return int(result.rowcount)


def cache_key(kind: str, payload: Mapping[str, Any]) -> str:
    """Hash of everything that determines a job's result (sorted JSON, SHA-256)."""
    canonical = json.dumps({"kind": kind, **payload}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode()).hexdigest()


def request_hash(body: Mapping[str, Any]) -> str:
    """Hash of a create request, to tell a repeated idempotent request from a different one.

    Non-finite numbers never get here (refused at the edge); should one, the hash fails
    rather than confuse NaN with Infinity (``mode="json"`` dumps both as null).
    """
    text = json.dumps(body, sort_keys=True, default=str, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _event(session: Session, job_id: int, event: str, worker: str | None = None,
           attempt: int = 0, detail: str | None = None) -> None:
    session.add(JobEvent(job_id=job_id, event=event, worker_id=worker, attempt=attempt,
                         detail=detail))


def find_result(session: Session, key: str) -> Result | None:
    """The oldest stored result with this cache key, if any. A stacking result without an
    angle (stored before such runs counted as failed) is never handed out again."""
    q = (select(Result)
         .where(Result.cache_key == key,
                or_(Result.kind != JobKind.stacking_angle.value, Result.angle_deg.is_not(None)))
         .order_by(Result.id).limit(1))
    return session.scalar(q)


def submit(
    session: Session,
    kind: JobKind | str,
    payload: dict[str, Any],
    *,
    force: bool = False,
    max_attempts: int = 3,
    priority: int = 0,
    simulation_id: int | None = None,
) -> Job:
    """Add a job in the caller's transaction; reuse a stored result unless ``force``."""
    kind = JobKind(kind).value
    key = cache_key(kind, payload)
    job = Job(kind=kind, payload=payload, cache_key=key, force=force, max_attempts=max_attempts,
              priority=priority, simulation_id=simulation_id, created_at=now(), available_at=now())
    existing = None if force else find_result(session, key)
    if existing is not None:
        job.status = JobStatus.succeeded.value
        job.result_id = existing.id
        job.reused = True
        job.finished_at = job.created_at
    session.add(job)
    session.flush()
    _event(session, job.id, "reused" if job.reused else "queued", detail=None)
    return job


def reclaim_expired(session: Session, at: float | None = None) -> tuple[list[int], list[int]]:
    """Return running jobs whose lease expired to the queue, or fail them when out of attempts.

    Returns (requeued ids, failed ids). Runs in the caller's (write) transaction.
    """
    t = now() if at is None else at
    expired = Job.status == JobStatus.running.value, Job.lease_expires_at < t
    failed = list(
        session.scalars(
            update(Job)
            .where(*expired, Job.attempts >= Job.max_attempts)
            .values(status=JobStatus.failed.value, finished_at=t, lease_owner=None,
                    lease_expires_at=None,
                    error="lease expired (worker lost) and no attempts left")
            .returning(Job.id)
        )
    )
    requeued = list(
        session.scalars(
            update(Job)
            .where(*expired, Job.attempts < Job.max_attempts)
            .values(status=JobStatus.queued.value, lease_owner=None, lease_expires_at=None,
                    available_at=t)
            .returning(Job.id)
        )
    )
    for job_id in failed:
        _event(session, job_id, "lease_expired_failed")
    for job_id in requeued:
        _event(session, job_id, "lease_expired_requeued")
    return requeued, failed


def claim(db: Database, worker_id: str, lease_seconds: float) -> ClaimedJob | None:
    """Atomically take the next queued job (highest priority, oldest first) under a lease.

    Expired leases are reclaimed first. A claimed job whose result already exists (same cache key,
    not forced) is completed as reused on the spot and the next job is tried.
    """
    while True:
        with db.write_session() as session:
            t = now()
            reclaim_expired(session, t)
            next_id = (
                select(Job.id)
                .where(Job.status == JobStatus.queued.value, Job.available_at <= t)
                .order_by(Job.priority.desc(), Job.id)
                .limit(1)
                .scalar_subquery()
            )
            row = session.execute(
                update(Job)
                .where(Job.id == next_id, Job.status == JobStatus.queued.value)
                .values(status=JobStatus.running.value, lease_owner=worker_id,
                        lease_expires_at=t + lease_seconds, heartbeat_at=t,
                        attempts=Job.attempts + 1, worker_id=worker_id,
                        started_at=func.coalesce(Job.started_at, t), error=None)
                .returning(Job.id, Job.kind, Job.payload, Job.attempts, Job.max_attempts,
                           Job.cache_key, Job.force)
            ).first()
            if row is None:
                return None
            existing = None if row.force else find_result(session, row.cache_key)
            if existing is not None:
                session.execute(
                    update(Job).where(Job.id == row.id)
                    .values(status=JobStatus.succeeded.value, result_id=existing.id,
                            reused=True, finished_at=t, lease_owner=None, lease_expires_at=None)
                )
                _event(session, row.id, "reused", worker_id, row.attempts)
                continue
            _event(session, row.id, "claimed", worker_id, row.attempts)
            return ClaimedJob(id=row.id, kind=row.kind, payload=dict(row.payload),
                              attempt=row.attempts, max_attempts=row.max_attempts,
                              cache_key=row.cache_key, worker_id=worker_id)


def _held(job: ClaimedJob) -> tuple[Any, ...]:
    return (Job.id == job.id, Job.status == JobStatus.running.value,
            Job.lease_owner == job.worker_id, Job.attempts == job.attempt)


def heartbeat(db: Database, job: ClaimedJob, lease_seconds: float) -> bool:
    """Renew the lease; False when it was lost (reclaimed or cancelled)."""
    with db.write_session() as session:
        t = now()
        n = _rowcount(session.execute(
            update(Job).where(*_held(job)).values(lease_expires_at=t + lease_seconds,
                                                  heartbeat_at=t)
        ))
        return n == 1


def save_progress(db: Database, job: ClaimedJob, progress: Mapping[str, Any],
                  lease_seconds: float) -> bool:
    """Store the job's latest progress report and renew its lease; False when the lease is lost."""
    with db.write_session() as session:
        t = now()
        n = _rowcount(session.execute(
            update(Job).where(*_held(job)).values(progress=dict(progress), heartbeat_at=t,
                                                  lease_expires_at=t + lease_seconds)
        ))
        return n == 1


def complete(db: Database, job: ClaimedJob, payload: dict[str, Any], *,
             angle_deg: float | None = None, files_dir: str | None = None,
             wall_s: float | None = None) -> int:
    """Write the result and mark the job succeeded in one transaction; return the result id.

    Raises :class:`LeaseLost` (and writes nothing) when the worker no longer holds the lease.
    """
    with db.write_session() as session:
        t = now()
        held = session.scalar(select(Job.id).where(*_held(job)))
        if held is None:
            raise LeaseLost(f"job {job.id}: lease lost before completion")
        result = Result(job_id=job.id, kind=job.kind, cache_key=job.cache_key,
                        angle_deg=angle_deg, payload=payload, files_dir=files_dir, wall_s=wall_s,
                        created_at=t)
        session.add(result)
        session.flush()
        n = _rowcount(session.execute(
            update(Job).where(*_held(job))
            .values(status=JobStatus.succeeded.value, result_id=result.id, finished_at=t,
                    lease_owner=None, lease_expires_at=None)
        ))
        if n != 1:  # cannot happen under BEGIN IMMEDIATE; rolled back if it does
            raise LeaseLost(f"job {job.id}: lease lost during completion")
        _event(session, job.id, "succeeded", job.worker_id, job.attempt)
        return result.id


def fail(db: Database, job: ClaimedJob, error: str, *, retryable: bool = True,
         retry: RetryStrategy | None = None) -> str | None:
    """Record a failed attempt: back to ``queued`` after a delay if attempts are left and the
    error is retryable, else ``failed``. Returns the new status, or None if the lease was lost."""
    retry = retry or RetryStrategy(max_attempts=job.max_attempts)
    with db.write_session() as session:
        t = now()
        again = retryable and job.attempt < job.max_attempts
        values: dict[str, Any] = {"error": error[-4000:], "lease_owner": None,
                                  "lease_expires_at": None}
        if again:
            values.update(status=JobStatus.queued.value, available_at=t + retry.delay(job.attempt))
        else:
            values.update(status=JobStatus.failed.value, finished_at=t)
        n = _rowcount(session.execute(update(Job).where(*_held(job)).values(**values)))
        if n != 1:
            return None
        _event(session, job.id, "retry" if again else "failed", job.worker_id, job.attempt,
               error[-1000:])
        return values["status"]


def cancel(session: Session, job_ids: list[int]) -> int:
    """Cancel the unfinished jobs among ``job_ids`` (caller's transaction); return how many."""
    if not job_ids:
        return 0
    ids = list(
        session.scalars(
            update(Job)
            .where(Job.id.in_(job_ids), Job.status.in_([JobStatus.queued.value,
                                                        JobStatus.running.value]))
            .values(status=JobStatus.cancelled.value, finished_at=now(), lease_owner=None,
                    lease_expires_at=None)
            .returning(Job.id)
        )
    )
    for job_id in ids:
        _event(session, job_id, "cancelled")
    return len(ids)


def depth(session: Session) -> dict[str, int]:
    """Number of jobs in each status (every status present, zero when none)."""
    counts = {s.value: 0 for s in JobStatus}
    for status, n in session.execute(select(Job.status, func.count()).group_by(Job.status)):
        counts[status] = n
    return counts


def release(db: Database, job: ClaimedJob, reason: str = "worker stopping") -> bool:
    """Give a running job back to the queue without counting the attempt (graceful shutdown)."""
    with db.write_session() as session:
        n = _rowcount(session.execute(
            update(Job).where(*_held(job))
            .values(status=JobStatus.queued.value, lease_owner=None, lease_expires_at=None,
                    attempts=Job.attempts - 1, available_at=now())
        ))
        if n == 1:
            _event(session, job.id, "released", job.worker_id, job.attempt, reason)
        return n == 1

"""The SQLite job queue on its own: claim atomicity, leases, retries, exactly-once results, reuse.

These use probe payloads or plain dictionaries: nothing here runs (or pretends to run) physics.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path

import pytest
from sqlalchemy import func, select, update

from service.store import queue
from service.store.db import Database
from service.store.models import Job, JobEvent, Result


@pytest.fixture
def db(tmp_path: Path) -> Database:
    d = Database(tmp_path / "q.sqlite")
    d.create_all()
    yield d
    d.dispose()


def _submit(db: Database, n: int, kind: str = "probe", **kw: object) -> list[int]:
    with db.write_session() as s:
        return [queue.submit(s, kind, {"label": f"p{i}", "duration_s": 0}, **kw).id
                for i in range(n)]


def test_wal_and_busy_timeout(db: Database) -> None:
    with db.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000


def test_claim_complete_exactly_once(db: Database) -> None:
    (job_id,) = _submit(db, 1)
    job = queue.claim(db, "w1", lease_seconds=30)
    assert job is not None and job.id == job_id and job.attempt == 1
    assert queue.claim(db, "w2", lease_seconds=30) is None  # nothing else queued
    rid = queue.complete(db, job, {"kind": "probe"}, wall_s=0.0)
    with pytest.raises(queue.LeaseLost):  # a second completion writes nothing
        queue.complete(db, job, {"kind": "probe"})
    with db.read_session() as s:
        row = s.get(Job, job_id)
        assert row is not None and row.status == "succeeded" and row.result_id == rid
        assert s.scalar(select(func.count()).select_from(Result)) == 1


def test_priority_then_age(db: Database) -> None:
    with db.write_session() as s:
        low = queue.submit(s, "probe", {"label": "low"}, force=True).id
        high = queue.submit(s, "probe", {"label": "high"}, force=True, priority=5).id
    first, second = queue.claim(db, "w", 30), queue.claim(db, "w", 30)
    assert first is not None and second is not None
    assert (first.id, second.id) == (high, low)


def test_expired_lease_is_reclaimed_and_old_owner_locked_out(db: Database) -> None:
    (job_id,) = _submit(db, 1)
    stale = queue.claim(db, "w1", lease_seconds=0.2)
    assert stale is not None
    time.sleep(0.3)
    fresh = queue.claim(db, "w2", lease_seconds=30)
    assert fresh is not None and fresh.id == job_id and fresh.attempt == 2
    assert not queue.heartbeat(db, stale, 30)  # the lost worker learns it lost the job
    with pytest.raises(queue.LeaseLost):
        queue.complete(db, stale, {"late": True})
    queue.complete(db, fresh, {"ok": True})
    with db.read_session() as s:
        assert s.scalar(select(func.count()).select_from(Result)) == 1
        events = [e.event for e in s.scalars(select(JobEvent).where(JobEvent.job_id == job_id))]
    assert events == ["queued", "claimed", "lease_expired_requeued", "claimed", "succeeded"]


def test_lease_expiry_without_attempts_left_fails(db: Database) -> None:
    (job_id,) = _submit(db, 1, max_attempts=1)
    assert queue.claim(db, "w1", lease_seconds=0.1) is not None
    time.sleep(0.2)
    assert queue.claim(db, "w2", lease_seconds=30) is None
    with db.read_session() as s:
        job = s.get(Job, job_id)
        assert job is not None and job.status == "failed" and "lease expired" in (job.error or "")


def test_heartbeat_keeps_lease(db: Database) -> None:
    _submit(db, 1)
    job = queue.claim(db, "w1", lease_seconds=2.0)
    assert job is not None
    for _ in range(6):  # 3 s in all: past the 2 s lease, but renewed every 0.5 s
        time.sleep(0.5)
        assert queue.heartbeat(db, job, 2.0)
    assert queue.claim(db, "w2", lease_seconds=30) is None


def test_failure_retries_with_backoff_then_fails(db: Database) -> None:
    (job_id,) = _submit(db, 1, max_attempts=2)
    retry = queue.RetryStrategy(max_attempts=2, backoff_seconds=60)
    job = queue.claim(db, "w", 30)
    assert job is not None
    t0 = time.time()
    assert queue.fail(db, job, "boom", retry=retry) == "queued"
    with db.read_session() as s:
        row = s.get(Job, job_id)
        assert row is not None and row.available_at >= t0 + 50
    assert queue.claim(db, "w", 30) is None  # not before the backoff delay
    with db.write_session() as s:  # let the delay pass without waiting for it
        s.execute(update(Job).where(Job.id == job_id).values(available_at=time.time() - 1))
    job = queue.claim(db, "w", 30)
    assert job is not None and job.attempt == 2
    assert queue.fail(db, job, "boom again", retry=retry) == "failed"
    with db.read_session() as s:
        row = s.get(Job, job_id)
        assert row is not None and row.status == "failed" and row.attempts == 2


def test_permanent_error_is_not_retried(db: Database) -> None:
    _submit(db, 1, max_attempts=5)
    job = queue.claim(db, "w", 30)
    assert job is not None
    assert queue.fail(db, job, "bad parameters", retryable=False) == "failed"


def test_cancel_queued_and_running(db: Database) -> None:
    a, b = _submit(db, 2)
    running = queue.claim(db, "w", 30)
    assert running is not None and running.id == a
    with db.write_session() as s:
        assert queue.cancel(s, [a, b]) == 2
    assert not queue.heartbeat(db, running, 30)
    assert not queue.save_progress(db, running, {"stage": "x"}, 30)
    with pytest.raises(queue.LeaseLost):
        queue.complete(db, running, {})
    with db.read_session() as s:
        assert {j.status for j in s.scalars(select(Job))} == {"cancelled"}


def test_release_does_not_count_an_attempt(db: Database) -> None:
    (job_id,) = _submit(db, 1)
    job = queue.claim(db, "w", 30)
    assert job is not None and queue.release(db, job)
    again = queue.claim(db, "w", 30)
    assert again is not None and again.id == job_id and again.attempt == 1


def test_identical_payload_reuses_result_unless_forced(db: Database) -> None:
    payload = {"parameters": {"a": 1.0}, "preset": "quick", "seed": 3, "engine_version": "x"}
    with db.write_session() as s:
        first = queue.submit(s, "stacking_angle", dict(payload)).id
        twin = queue.submit(s, "stacking_angle", dict(payload)).id  # queued before any result
    job = queue.claim(db, "w", 30)
    assert job is not None and job.id == first
    rid = queue.complete(db, job, {"angle_deg": 40.0}, angle_deg=40.0)
    assert queue.claim(db, "w", 30) is None  # the twin was completed as reused at claim time
    with db.write_session() as s:
        later = queue.submit(s, "stacking_angle", dict(payload))
        assert later.status == "succeeded" and later.reused and later.result_id == rid
        forced = queue.submit(s, "stacking_angle", dict(payload), force=True)
        assert forced.status == "queued"
        other_seed = queue.submit(s, "stacking_angle", {**payload, "seed": 4})
        assert other_seed.status == "queued"
    with db.read_session() as s:
        t = s.get(Job, twin)
        assert t is not None and t.reused and t.result_id == rid
        assert s.scalar(select(func.count()).select_from(Result)) == 1


def _claim_all(db_path: str, worker: str, out: mp.Queue) -> None:  # type: ignore[type-arg]
    d = Database(db_path)
    got = []
    while (job := queue.claim(d, worker, 60)) is not None:
        got.append(job.id)
        queue.complete(d, job, {"by": worker})
    out.put(got)
    d.dispose()


def test_claim_is_atomic_across_processes(db: Database) -> None:
    ids = _submit(db, 120)
    ctx = mp.get_context("spawn")
    out: mp.Queue = ctx.Queue()  # type: ignore[type-arg]
    procs = [ctx.Process(target=_claim_all, args=(str(db.path), f"w{i}", out)) for i in range(4)]
    try:
        for p in procs:
            p.start()
        claimed = [out.get(timeout=120) for _ in procs]
        for p in procs:
            p.join(timeout=30)
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
                p.join(timeout=10)
    flat = [i for got in claimed for i in got]
    assert sorted(flat) == ids  # every job once, none twice
    with db.read_session() as s:
        assert s.scalar(select(func.count()).select_from(Result)) == len(ids)
        assert s.scalar(select(func.count()).select_from(Job).where(Job.attempts != 1)) == 0


def test_stale_heartbeat_does_not_abort_the_next_job(db: Database, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """A heartbeat for job A that fails after the worker moved on to B leaves B running."""
    from service.config import Settings
    from worker import runner

    a_id, b_id = _submit(db, 2)
    settings = Settings(db_path=tmp_path / "q.sqlite", heartbeat_seconds=0.01, warm_up=False)
    worker = runner.Worker(settings, worker_id="w", db=db)
    job_a = queue.claim(db, "w", 30)
    job_b = queue.claim(db, "w", 30)
    assert job_a is not None and job_b is not None and job_a.id == a_id and job_b.id == b_id
    worker._job = job_a

    def late_false(_db: Database, job: queue.ClaimedJob, _lease: float) -> bool:
        # meanwhile the main thread finished A and claimed B (as _run_one does)
        with worker._job_lock:
            worker._job = job_b
            worker._lost.clear()
        worker._stop.set()
        return job is not job_a

    monkeypatch.setattr(runner.queue, "heartbeat", late_false)
    worker._beat_loop()
    assert not worker._lost.is_set()

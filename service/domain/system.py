"""What the server reports about itself: health, queue depth, workers, throughput."""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from engine import ENGINE_VERSION
from service import __version__
from service.config import Settings
from service.schemas.core import (
    HealthPublic,
    QueuePublic,
    ThroughputPublic,
    WorkerPublic,
    WorkersPublic,
)
from service.store import queue
from service.store.db import Database
from service.store.models import Job, WorkerRecord, now


def _alive_after(settings: Settings) -> float:
    # a worker is alive while its last beat is younger than three heartbeat intervals
    return now() - 3.0 * settings.heartbeat_interval - 1.0


def health(session: Session, db: Database, settings: Settings) -> HealthPublic:
    alive = session.scalar(select(func.count()).select_from(WorkerRecord).where(
        WorkerRecord.heartbeat_at >= _alive_after(settings), WorkerRecord.state != "stopped"))
    writable, reason = db.writable()
    return HealthPublic(status="ok" if writable else "degraded", version=__version__,
                        engine_version=ENGINE_VERSION, database=db.path.name,
                        database_writable=writable, database_error=reason,
                        auth=settings.token is not None, workers_alive=alive or 0)


def queue_state(session: Session) -> QueuePublic:
    d = queue.depth(session)
    oldest = session.scalar(select(func.min(Job.created_at)).where(Job.status == "queued"))
    return QueuePublic(depth=d, queued=d["queued"], running=d["running"],
                       oldest_queued_at=oldest)  # type: ignore[arg-type]


def workers(session: Session, settings: Settings, operator: bool,
            include_stopped: bool = False) -> WorkersPublic:
    """Workers by their last heartbeat; host name and pid only for an operator."""
    q = select(WorkerRecord)
    if not include_stopped:
        q = q.where(WorkerRecord.state != "stopped")
    rows = session.scalars(q.order_by(WorkerRecord.started_at)).all()
    cut = _alive_after(settings)
    data = []
    for w in rows:
        alive = w.heartbeat_at >= cut
        fields = {c: getattr(w, c) for c in (
            "id", "hostname", "pid", "state", "current_job_id", "jobs_succeeded", "jobs_failed",
            "engine_version", "started_at", "heartbeat_at")}
        if not alive and w.state != "stopped":  # it stopped beating without saying so
            fields.update(state="lost", current_job_id=None)
        if not operator:
            fields.update(hostname=None, pid=None)
        data.append(WorkerPublic.model_validate({**fields, "alive": alive}))
    return WorkersPublic(data=data, count=len(data))


def throughput(session: Session, window_s: float) -> ThroughputPublic:
    t0 = now() - window_s
    rows = session.execute(
        select(Job.status, Job.created_at, Job.started_at, Job.finished_at)
        .where(Job.finished_at >= t0, Job.reused.is_(False))
    ).all()
    ok = [r for r in rows if r.status == "succeeded"]
    runs = [r.finished_at - r.started_at for r in ok if r.started_at is not None]
    waits = [r.started_at - r.created_at for r in rows if r.started_at is not None]
    return ThroughputPublic(
        window_s=window_s, jobs_finished=len(rows), jobs_succeeded=len(ok),
        jobs_failed=sum(r.status == "failed" for r in rows),
        jobs_per_hour=len(ok) * 3600.0 / window_s if window_s else 0.0,
        mean_wall_s=sum(runs) / len(runs) if runs else None,
        mean_queue_wait_s=sum(waits) / len(waits) if waits else None,
    )

"""Jobs: the queue's records, one per simulation run (or probe)."""

from __future__ import annotations

from fastapi import APIRouter, status
from fastapi.responses import FileResponse
from sqlalchemy import func, select

from service.domain.errors import NotFound
from service.domain.views import fetch, job_public, pile_png, result_public
from service.http.deps import DB, Auth, CurrentSettings, Limit, ReadSession, Skip
from service.http.edge import Id
from service.schemas.core import (
    JobEventPublic,
    JobEventsPublic,
    JobPublic,
    JobsPublic,
    ProbeCreate,
    ResultPublic,
)
from service.store import queue
from service.store.models import Job, JobEvent, JobKind, Result
from service.store.states import JobStatusName

router = APIRouter(tags=["jobs"])


@router.get("/jobs", response_model=JobsPublic)
def list_jobs(session: ReadSession, status: JobStatusName | None = None, skip: Skip = 0,
              limit: Limit = 100) -> JobsPublic:
    """Jobs, newest first, optionally of one status."""
    q = select(Job)
    count_q = select(func.count()).select_from(Job)
    if status is not None:
        q, count_q = q.where(Job.status == status), count_q.where(Job.status == status)
    rows = session.scalars(q.order_by(Job.id.desc()).offset(skip).limit(limit)).all()
    return JobsPublic(data=[job_public(j) for j in rows], count=session.scalar(count_q) or 0)


def _job(session: ReadSession, job_id: int) -> Job:
    return fetch(session, Job, job_id, "job")


@router.get("/jobs/{job_id}", response_model=JobPublic)
def get_job(job_id: Id, session: ReadSession) -> JobPublic:
    """One job: status, attempts, lease, latest progress."""
    return job_public(_job(session, job_id))


@router.get("/jobs/{job_id}/events", response_model=JobEventsPublic)
def get_job_events(job_id: Id, session: ReadSession) -> JobEventsPublic:
    """The job's history: queued, claimed, lease expired, retried, succeeded, ..."""
    _job(session, job_id)
    rows = session.scalars(select(JobEvent).where(JobEvent.job_id == job_id)
                           .order_by(JobEvent.id)).all()
    return JobEventsPublic(data=[JobEventPublic.model_validate(r) for r in rows],
                           count=len(rows))


def _result(session: ReadSession, job: Job) -> Result:
    result = session.get(Result, job.result_id) if job.result_id is not None else None
    if result is None:
        raise NotFound("result of job", job.id)
    return result


@router.get("/jobs/{job_id}/result", response_model=ResultPublic)
def get_job_result(job_id: Id, session: ReadSession) -> ResultPublic:
    """The result a succeeded job computed or reused."""
    return result_public(_result(session, _job(session, job_id)))


def png_of(result: Result) -> FileResponse:
    """The pile PNG the engine wrote for a result."""
    return FileResponse(pile_png(result), media_type="image/png",
                        filename=f"pile-{result.id}.png")


@router.get("/jobs/{job_id}/pile.png", response_class=FileResponse,
            responses={200: {"content": {"image/png": {}}}})
def get_job_png(job_id: Id, session: ReadSession) -> FileResponse:
    """Side view of the pile of a finished stacking-angle job."""
    return png_of(_result(session, _job(session, job_id)))


@router.post("/jobs/{job_id}/cancel", response_model=JobPublic, dependencies=Auth)
def cancel_job(job_id: Id, db: DB) -> JobPublic:
    """Cancel a queued job, or a running one (it stops at its next heartbeat or report)."""
    with db.write_session() as session:
        job = _job(session, job_id)
        queue.cancel(session, [job_id])
        session.refresh(job)
        return job_public(job)


@router.post("/queue/probes", response_model=JobPublic, status_code=status.HTTP_201_CREATED,
             dependencies=Auth)
def create_probe(body: ProbeCreate, db: DB, settings: CurrentSettings) -> JobPublic:
    """Queue a probe job: no physics, a worker just waits ``duration_s`` reporting progress.

    It checks the pipeline end to end (claim, lease, heartbeat, retry, result) and measures the
    queue's latency. Probes are never reused.
    """
    payload = body.model_dump(exclude={"max_attempts", "priority"})
    with db.write_session() as session:
        job = queue.submit(session, JobKind.probe, payload, force=True,
                           max_attempts=body.max_attempts or settings.max_attempts,
                           priority=body.priority)
        return job_public(job)

"""Health, queue depth, worker heartbeats and throughput."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from service.domain import system
from service.http.deps import DB, CurrentSettings, Operator, ReadSession
from service.schemas.core import HealthPublic, QueuePublic, ThroughputPublic, WorkersPublic

router = APIRouter(tags=["system"])


@router.get("/health", response_model=HealthPublic)
def get_health(session: ReadSession, db: DB, settings: CurrentSettings) -> HealthPublic:
    """Liveness and what this server is: versions, database file name and whether it takes
    writes (``degraded`` when it does not: disk full, read-only), auth on/off, live workers."""
    return system.health(session, db, settings)


@router.get("/queue", response_model=QueuePublic)
def get_queue(session: ReadSession) -> QueuePublic:
    """How many jobs are in each status, and how long the oldest queued one has waited."""
    return system.queue_state(session)


@router.get("/workers", response_model=WorkersPublic)
def list_workers(session: ReadSession, settings: CurrentSettings, operator: Operator,
                 include_stopped: bool = False) -> WorkersPublic:
    """Workers by their last heartbeat; ``alive`` when it is recent. A worker that stopped
    beating without stopping (killed, its machine gone) shows as ``lost``, holding no job.
    Host name and pid only to a request with the token (when the server sets one)."""
    return system.workers(session, settings, operator, include_stopped)


@router.get("/throughput", response_model=ThroughputPublic)
def get_throughput(
    session: ReadSession,
    window_s: Annotated[float, Query(gt=0, le=3.2e7, description="seconds, up to a year")] = 3600.0,
) -> ThroughputPublic:
    """Jobs finished in the last ``window_s`` seconds, per hour, mean run and wait times."""
    return system.throughput(session, window_s)

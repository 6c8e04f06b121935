"""Simulations: one parameter set on a preset, n replicates (or adaptive replication), each a
queued stacking run; their jobs and results read back."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.config import Settings
from service.domain.errors import InvalidInput, NotFound
from service.domain.parameters import resolve
from service.domain.submit import replication_spec, resolve_model, submit_stacking
from service.domain.views import results_of
from service.schemas.core import SimulationCreate
from service.store import queue
from service.store.models import Job, Result, Simulation


def checked_replication(body: SimulationCreate) -> dict[str, Any] | None:
    """The request's rules across fields (a 422 before anything is written) and its adaptive
    replication spec (None: ``replicates`` fixed seeds)."""
    resolve_model(body.model)
    if body.target_se_deg is not None and body.replicates != 1:
        raise InvalidInput("replicates", "give replicates or target_se_deg, not both",
                           loc=("replicates",))
    if body.max_replicates is not None and body.target_se_deg is None:
        raise InvalidInput("max_replicates", "only with target_se_deg", loc=("max_replicates",))
    return replication_spec(body.target_se_deg, body.max_replicates)


def create_simulation(session: Session, settings: Settings, body: SimulationCreate,
                      replication: dict[str, Any] | None,
                      idempotency_key: str | None = None, request_hash: str = "") -> Simulation:
    """Store the simulation and queue its replicates (seeds seed, seed+1, ...)."""
    label, values = resolve(session, body.parameter_set, body.parameters)
    sim = Simulation(parameter_set=label, parameters=values, preset=body.preset,
                     replicates=body.replicates, seed=body.seed, force=body.force,
                     idempotency_key=idempotency_key, request_hash=request_hash)
    session.add(sim)
    session.flush()
    for i in range(body.replicates):
        submit_stacking(session, settings, values, body.preset, body.seed + i,
                        force=body.force, model=body.model, overrides=body.overrides,
                        simulation_id=sim.id, replication=replication)
    return sim


def simulation_jobs(session: Session, simulation_id: int) -> list[Job]:
    """The simulation's jobs, one per replicate, in seed order."""
    return list(session.scalars(select(Job).where(Job.simulation_id == simulation_id)
                                .order_by(Job.id)))


def replicate_result(session: Session, simulation_id: int, replicate: int) -> Result:
    """The result of replicate ``replicate`` (0-based; 404 when absent or unfinished)."""
    jobs = simulation_jobs(session, simulation_id)
    if not 0 <= replicate < len(jobs):
        raise NotFound("replicate", replicate)
    result = results_of(session, jobs).get(jobs[replicate].id)
    if result is None:
        raise NotFound("result of replicate", replicate)
    return result


def cancel_simulation(session: Session, simulation_id: int) -> None:
    """Cancel the replicates not yet finished."""
    ids = list(session.scalars(select(Job.id).where(Job.simulation_id == simulation_id)))
    queue.cancel(session, ids)

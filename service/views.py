"""Turning rows into public records (shared by the routers)."""

from __future__ import annotations

import json
import statistics
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.errors import Conflict, NotFound
from service.models import Job, Result, Simulation
from service.schemas import JobPublic, ResultPublic, SimulationPublic

_JOB_FIELDS = tuple(f for f in JobPublic.model_fields if f != "seed")


def job_record(job: Job) -> dict[str, Any]:
    """A job's public fields as plain data (validated once with whatever holds it)."""
    out = {f: getattr(job, f) for f in _JOB_FIELDS}
    seed = (job.payload or {}).get("seed")
    out["seed"] = int(seed) if seed is not None else None
    return out


def job_public(job: Job) -> JobPublic:
    return JobPublic.model_validate(job_record(job))


def aggregate_status(statuses: Iterable[str]) -> str:
    """One status for a group of jobs: running/queued while any is unfinished, then failed if
    any failed, cancelled if any was cancelled, else succeeded."""
    s = set(statuses)
    if not s:
        return "succeeded"
    if "running" in s:
        return "running"
    if "queued" in s:
        return "queued"
    if "failed" in s:
        return "failed"
    if "cancelled" in s:
        return "cancelled"
    return "succeeded"


def result_files(result: Result) -> list[str]:
    if not result.files_dir:
        return []
    d = Path(result.files_dir)
    return sorted(p.name for p in d.iterdir() if p.is_file()) if d.is_dir() else []


def result_public(result: Result) -> ResultPublic:
    """A result as the API shows it: its files by name (no server path)."""
    out = ResultPublic.model_validate(result)
    out.files = result_files(result)
    files = out.payload.get("files")
    if isinstance(files, dict):
        out.payload = {**out.payload, "files": {k: Path(str(v)).name for k, v in files.items()}}
    return out


def results_of(session: Session, jobs: Sequence[Job]) -> dict[int, Result]:
    """job id -> its result row (reused results included)."""
    ids = [j.result_id for j in jobs if j.result_id is not None]
    rows = {r.id: r for r in session.scalars(select(Result).where(Result.id.in_(ids)))}
    return {j.id: rows[j.result_id] for j in jobs if j.result_id in rows}


def simulations_public(session: Session, sims: Sequence[Simulation]) -> list[dict[str, Any]]:
    """Many simulations (as plain records) with their jobs and angles in two queries, not two
    per simulation; only the columns shown are read (a job's seed straight from its payload)."""
    ids = [s.id for s in sims]
    by_sim: dict[int, list[Any]] = {i: [] for i in ids}
    columns = [getattr(Job, f) for f in _JOB_FIELDS]
    seed = func.json_extract(Job.payload, "$.seed").label("seed")
    for j in session.execute(select(*columns, seed).where(Job.simulation_id.in_(ids))
                             .order_by(Job.id)):
        by_sim[j.simulation_id].append(j)
    seeds = func.json_extract(Result.payload, "$.angles_deg").label("seeds")
    angles: dict[int, list[float]] = {}
    for rid, angle, many in session.execute(
            select(Result.id, Result.angle_deg, seeds).join(Job, Job.result_id == Result.id)
            .where(Job.simulation_id.in_(ids)).distinct()):
        if angle is not None:  # an adaptive run's result lists every seed's angle
            angles[rid] = json.loads(many) if many else [angle]
    return [_record(s, by_sim[s.id], {j.id: angles[j.result_id] for j in by_sim[s.id]
                                      if j.result_id in angles}) for s in sims]


def simulation_public(session: Session, sim: Simulation) -> SimulationPublic:
    jobs = list(session.scalars(select(Job).where(Job.simulation_id == sim.id).order_by(Job.id)))
    results = results_of(session, jobs)
    return SimulationPublic.model_validate(_record(
        sim, [job_record(j) for j in jobs],
        {k: r.payload.get("angles_deg") or [r.angle_deg] for k, r in results.items()
         if r.angle_deg is not None}))


def _record(sim: Simulation, jobs: Sequence[Any], angles_of: dict[int, list[float]]
            ) -> dict[str, Any]:
    """A simulation's public record from its jobs' records and their angles by job id (an
    adaptive job holds every seed's angle)."""
    jobs = [j if isinstance(j, dict) else dict(j._mapping) for j in jobs]
    angles = [a for j in jobs for a in angles_of.get(j["id"], [])]
    sd = statistics.stdev(angles) if len(angles) > 1 else None
    summary = {
        "n_succeeded": sum(j["status"] == "succeeded" for j in jobs),
        "n_failed": sum(j["status"] == "failed" for j in jobs),
        "angles_deg": angles,
        "mean_angle_deg": statistics.fmean(angles) if angles else None,
        "sd_angle_deg": sd,
        "se_angle_deg": None if sd is None else sd / len(angles) ** 0.5,
    }
    return {
        "id": sim.id, "parameter_set": sim.parameter_set, "parameters": sim.parameters,
        "preset": sim.preset, "replicates": sim.replicates, "seed": sim.seed,
        "force": sim.force, "status": aggregate_status(j["status"] for j in jobs),
        "created_at": sim.created_at, "jobs": jobs, "summary": summary,
    }


def fetch(session: Session, model: Any, key: int, what: str) -> Any:
    """The row of ``model`` with primary key ``key``; a 404 naming ``what`` when there is none."""
    row = session.get(model, key)
    if row is None:
        raise NotFound(what, key)
    return row


def earlier_request(session: Session, model: Any, key: str | None, body_hash: str) -> Any:
    """The row an earlier request with this ``Idempotency-Key`` created, when this request is
    its replay; None for no key or a new one. The same key with another body is a 409."""
    if key is None:
        return None
    row = session.scalar(select(model).where(model.idempotency_key == key))
    if row is None:
        return None
    if getattr(row, "request_hash", body_hash) != body_hash:
        raise Conflict("idempotency key already used with a different request body")
    return row

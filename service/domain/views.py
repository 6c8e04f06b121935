"""Turning rows into the API's records, and the lookups every resource shares (404, replays)."""

from __future__ import annotations

import json
import statistics
import threading
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import orjson
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.domain.errors import Conflict, NotFound
from service.schemas.core import JobPublic, ProgressPublic, ResultPublic, SimulationPublic
from service.store.models import Job, Result, Simulation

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


def pile_png(result: Result) -> Path:
    """The pile PNG the engine wrote for a result (404 when there is none)."""
    candidates: list[Path] = []
    files = (result.payload or {}).get("files") or {}
    for name in files.values() if isinstance(files, dict) else files:
        p = Path(str(name))
        if not p.is_absolute() and result.files_dir:
            p = Path(result.files_dir) / p
        if p.suffix.lower() == ".png":
            candidates.append(p)
    if result.files_dir and Path(result.files_dir).is_dir():
        candidates += sorted(Path(result.files_dir).glob("*.png"))
    for p in candidates:
        if p.is_file():
            return p
    raise NotFound("pile PNG of result", result.id)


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


_SIM_FIELDS = ("id", "parameter_set", "parameters", "preset", "replicates", "seed", "force",
               "created_at")
_JOB_OUT = tuple(JobPublic.model_fields)  # the schema's order
_JOB_TIMES = ("lease_expires_at", "created_at", "started_at", "finished_at")
_ANGLES_SQL = ("SELECT DISTINCT results.id, results.angle_deg, "
               "json_extract(results.payload, '$.angles_deg') FROM results "
               "JOIN jobs ON jobs.result_id = results.id WHERE jobs.simulation_id IN ({})")


class SimulationPages:
    """The last few pages of the simulation list as written, by (stamp, skip, limit).

    The list is read far more often than simulations, jobs or results change; every change of
    those tables bumps the file's ``list_stamp`` (triggers, so writes of worker processes count
    too), and a page read in the same transaction as the stamp is that page until the stamp
    moves. A hit costs one small query instead of building and encoding hundreds of records."""

    def __init__(self, size: int = 16):
        self.size = size
        self._pages: OrderedDict[tuple[int, int, int], bytes] = OrderedDict()
        self._lock = threading.Lock()

    @staticmethod
    def stamp_and_count(session: Session) -> tuple[int, int]:
        """(the list stamp, how many simulations), the transaction's first read."""
        stamp, count = session.connection().exec_driver_sql(
            "SELECT (SELECT n FROM list_stamp WHERE id = 1), "
            "(SELECT count(*) FROM simulations)").one()
        return int(stamp or 0), int(count or 0)

    def get(self, key: tuple[int, int, int]) -> bytes | None:
        with self._lock:
            page = self._pages.get(key)
            if page is not None:
                self._pages.move_to_end(key)
            return page

    def put(self, key: tuple[int, int, int], page: bytes) -> None:
        with self._lock:
            self._pages[key] = page
            self._pages.move_to_end(key)
            stale = [k for k in self._pages if k[0] < key[0]]  # older stamps never come back
            for k in stale:
                del self._pages[k]
            while len(self._pages) > self.size:
                self._pages.popitem(last=False)


def simulation_rows(session: Session, skip: int, limit: int) -> list[Any]:
    """A page of simulations, newest first, as rows of the columns shown (no ORM objects)."""
    return list(session.connection().execute(
        select(*(getattr(Simulation, f) for f in _SIM_FIELDS))
        .order_by(Simulation.id.desc()).offset(skip).limit(limit)))


def _utc(t: float | None) -> datetime | None:
    """An epoch time as the UTC datetime pydantic makes of it (written as ISO text with 'Z',
    whole seconds without a fraction, by both pydantic and orjson)."""
    return None if t is None else datetime.fromtimestamp(t, UTC)


def _jobs_sql(n: int) -> str:
    """The jobs of ``n`` simulations, the public columns in the schema's order (raw SQL: the
    list reads hundreds of rows, and SQLAlchemy's per-row processing cost more than the query)."""
    cols = ", ".join("json_extract(payload, '$.seed')" if f == "seed" else f for f in _JOB_OUT)
    return (f"SELECT {cols} FROM {Job.__tablename__} WHERE simulation_id IN "
            f"({', '.join('?' * n)}) ORDER BY id")


def simulations_public(session: Session, sims: Sequence[Any]) -> list[dict[str, Any]]:
    """Many simulations with their jobs and angles in two queries, not two per simulation;
    only the columns shown are read (a job's seed straight from its payload), as plain records
    ready for JSON (times as UTC datetimes; see :func:`simulations_page_json`)."""
    ids = [s.id for s in sims]
    if not ids:
        return []
    by_sim: dict[int, list[Any]] = {i: [] for i in ids}
    conn = session.connection()
    utc, fromtimestamp = UTC, datetime.fromtimestamp
    for row in conn.exec_driver_sql(_jobs_sql(len(ids)), tuple(ids)).all():
        j = dict(zip(_JOB_OUT, row, strict=True))
        for f in _JOB_TIMES:
            t = j[f]
            if t is not None:
                j[f] = fromtimestamp(t, utc)  # the UTC datetime pydantic makes of it
        j["reused"] = bool(j["reused"])
        progress = j["progress"]
        if progress is not None:  # defaults filled in, its time written out
            progress = json.loads(progress)  # (a JSON null when stored as None)
            j["progress"] = None if progress is None else ProgressPublic.model_validate(
                progress).model_dump(mode="json")
        by_sim[j["simulation_id"]].append(j)
    angles: dict[int, list[float]] = {}
    for rid, angle, many in conn.exec_driver_sql(_ANGLES_SQL.format(", ".join("?" * len(ids))),
                                                 tuple(ids)):
        if angle is not None:  # an adaptive run's result lists every seed's angle
            angles[rid] = [float(a) for a in json.loads(many)] if many else [angle]
    return [_record(s, by_sim[s.id], {j["id"]: angles[j["result_id"]] for j in by_sim[s.id]
                                      if j["result_id"] in angles}) for s in sims]


def simulations_page_json(records: Sequence[dict[str, Any]], count: int) -> bytes:
    """A page of :func:`simulations_public` records as the JSON of :class:`SimulationsPublic`,
    written straight from them: validating a page of hundreds of job records with pydantic
    first cost several times the rest of the request. The records already hold the schema's
    types; tests check the page against the model, value for value."""
    return orjson.dumps({"data": [
        {**r, "parameters": {k: float(v) for k, v in r["parameters"].items()},
         "created_at": _utc(r["created_at"])} for r in records], "count": count},
        option=orjson.OPT_UTC_Z)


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
    jobs = [j if isinstance(j, dict) else j._asdict() for j in jobs]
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

"""Sim-to-real gap diagnoses, queued as jobs of kind ``gap_diagnosis`` (docs/gap.md).

A request is checked by its schema (observations, parameter set) and here as far as the API
process can without the simulator (parameter ranges, the contact model, an observation given
twice: a 422 naming the field), then queued; a worker runs it
(``worker.tasks.run_gap_diagnosis``), storing the step it finished last as the job's progress,
and writes the report once, as the job's result. The rules only the engine knows (the effects,
the calibration split) refuse a request there: the diagnosis fails, its error naming the field.

A diagnosis is its job: the same id, its state read off the job's status.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy.orm import Session

from engine import ENGINE_VERSION
from engine.params import ParameterError, validate_parameters
from service.config import Settings
from service.domain.errors import InvalidInput, NotFound
from service.domain.submit import resolve_model
from service.schemas.gap import GapDiagnosisCreate, GapDiagnosisPublic, GapProgressPublic
from service.store import queue
from service.store.models import Job, JobKind, Result
from service.store.states import GapDiagnosisState

STATE_OF_STATUS: dict[str, GapDiagnosisState] = {
    "queued": "queued", "running": "running", "succeeded": "done", "failed": "failed",
    "cancelled": "failed"}
"""A diagnosis's state by its job's status."""


def engine_request(body: GapDiagnosisCreate) -> dict[str, Any]:
    """The request as ``engine.gap.report`` reads it (a condition not given takes the test's
    default, so it is left out)."""
    request = body.model_dump()
    for o in request["observations"]:
        o["conditions"] = {k: v for k, v in o["conditions"].items() if v is not None}
    return request


def _check_observations(observations: Sequence[Mapping[str, Any]]) -> None:
    """Each observable under each set of conditions at most once."""
    seen: set[tuple[str, tuple[tuple[str, Any], ...]]] = set()
    for i, o in enumerate(observations):
        key = (o["observable"], tuple(sorted(o["conditions"].items())))
        if key in seen:
            raise InvalidInput(f"observations.{i}", "each observable and condition set once",
                               loc=("observations", str(i)))
        seen.add(key)


def _check_parameters(parameters: Mapping[str, float]) -> None:
    """The values on top of the set, each within its range (the schema only shows them)."""
    try:
        validate_parameters(parameters, complete=False)
    except ParameterError as exc:
        raise InvalidInput.from_parameter_error(exc, "parameters") from None


def create_diagnosis(session: Session, settings: Settings,
                     body: GapDiagnosisCreate) -> GapDiagnosisPublic:
    """Check the request and queue its diagnosis (in the caller's transaction). The same
    request on the same engine version reuses a stored report: born done."""
    request = engine_request(body)
    _check_observations(request["observations"])
    _check_parameters(request["parameters"])
    resolve_model(request["model"])  # the sub-model names (engine.dem.materials: no kernels)
    job = queue.submit(session, JobKind.gap_diagnosis,
                       {"request": request, "engine_version": ENGINE_VERSION},
                       max_attempts=settings.max_attempts)
    return diagnosis_public(session, job)


def get_diagnosis(session: Session, diagnosis_id: int) -> GapDiagnosisPublic:
    """A diagnosis by id (404 when there is none)."""
    job = session.get(Job, diagnosis_id)
    if job is None or job.kind != JobKind.gap_diagnosis.value:
        raise NotFound("gap diagnosis", diagnosis_id)
    return diagnosis_public(session, job)


def _progress(job: Job, state: GapDiagnosisState) -> GapProgressPublic | None:
    """Nothing while queued, the worker's latest report while running (or where a failed
    one stopped), all of it once done."""
    if state == "done":
        return GapProgressPublic(stage="done", fraction=1.0, updated_at=job.finished_at)
    if state == "queued" or not job.progress:
        return None
    return GapProgressPublic.model_validate(job.progress)


def _error(job: Job, state: GapDiagnosisState) -> str | None:
    if state != "failed":
        return None
    if job.status == "cancelled":
        return job.error or "the diagnosis was cancelled"
    return job.error or "the diagnosis failed"


def diagnosis_public(session: Session, job: Job) -> GapDiagnosisPublic:
    """A diagnosis job as the API shows it: state, progress, the report once done."""
    state = STATE_OF_STATUS[job.status]
    result = session.get(Result, job.result_id) if job.result_id is not None else None
    return GapDiagnosisPublic(
        id=job.id, state=state, progress=_progress(job, state),
        report=dict(result.payload) if result is not None and state == "done" else None,
        error=_error(job, state), attempts=job.attempts, created_at=job.created_at,
        started_at=job.started_at, finished_at=job.finished_at)

"""Studies: expanding a design request into queued runs (the designs are ``engine.doe``'s;
reading the runs back is ``service.domain.study_runs``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from engine.doe.ascent import AscentPlan, steepest_ascent
from engine.doe.designs import Design, make_design
from engine.doe.errors import DoeError
from engine.doe.factors import Factor, as_factors, coded_matrix
from engine.params import ParameterError
from service.config import Settings
from service.domain.analysis import screening_of
from service.domain.errors import Conflict, InvalidInput
from service.domain.parameters import resolve
from service.domain.study_runs import get_study, study_job_ids
from service.domain.submit import replication_spec, resolve_model, submit_stacking
from service.schemas.study import FactorIn, StudyCreate
from service.store import queue
from service.store.models import Job, Result, Study, StudyRun

MAX_STUDY_RUNS = 2000
"""Most runs one study may plan: each is a queued job written in one transaction."""


@dataclass
class PlannedRun:
    std_order: int
    coded: dict[str, float]
    factors: dict[str, float]
    parameters: dict[str, float]


def _factors(items: Sequence[FactorIn]) -> list[Factor]:
    return as_factors([Factor(f.name, f.low, f.high) for f in items])


def _base_values(session: Session, body: StudyCreate | Any) -> dict[str, float]:
    _, values = resolve(session, body.parameter_set, body.fixed, field="fixed")
    return values


def _from_design(design: Design) -> list[PlannedRun]:
    runs = []
    params = design.parameter_sets()
    for i, natural in enumerate(design.runs()):
        coded = {f.name: float(design.coded[i, j]) for j, f in enumerate(design.factors)}
        runs.append(PlannedRun(int(design.std_order[i]), coded, natural, params[i]))
    return runs


def _too_many_runs(field: str, n: int) -> InvalidInput:
    return InvalidInput(field, f"the design has {n} runs, more than the {MAX_STUDY_RUNS} allowed",
                        allowed={"max_runs": MAX_STUDY_RUNS})


def _check_size(body: StudyCreate, n_runs: int | None = None) -> None:
    """Refuse a design of more than ``MAX_STUDY_RUNS`` runs, naming the field to reduce.

    Without ``n_runs`` this is the early estimate of a full factorial (``levels ** k``), made
    before the design is expanded at all; with it, the planned count of any design.
    """
    center = body.center or 0
    if n_runs is None:
        if body.design != "full-factorial":
            return
        base = body.levels ** len(body.factors)
        n_runs = (base + center) * body.replicates  # replicates copy the centre points too
    else:
        base = max(n_runs // body.replicates - center, 0)
    if n_runs <= MAX_STUDY_RUNS:
        return
    if base > MAX_STUDY_RUNS:
        field = {"full-factorial": "levels", "latin-hypercube": "n_runs",
                 "plackett-burman": "n_runs", "table": "table"}.get(body.design, "factors")
    elif base * body.replicates > MAX_STUDY_RUNS:
        field = "replicates"
    else:
        field = "center"
    raise _too_many_runs(field, n_runs)


def plan_study(session: Session, body: StudyCreate) -> tuple[list[PlannedRun], dict[str, Any]]:
    """The runs of a design request (run order) and the design record; nothing is written.

    Raises ``DoeError``/``ParameterError``/``InvalidInput`` (422) on bad requests, among them a
    design of more than ``MAX_STUDY_RUNS`` runs.
    """
    _check_size(body)
    base = _base_values(session, body)
    if body.design == "steepest-ascent":
        runs, info = _plan_path(session, body, base)
        _check_size(body, len(runs))
        return runs, info
    factors = _factors(body.factors)
    fixed = {k: v for k, v in base.items() if k not in {f.name for f in factors}}
    if body.design == "table":
        design = _table_design(factors, body.table, fixed, body.replicates)
    else:
        design = make_design(body.design, factors, n_runs=body.n_runs, center=body.center,
                             levels=body.levels, variant=body.variant, fraction=body.fraction,
                             generators=body.generators, seed=body.design_seed, fixed=fixed,
                             replicates=body.replicates)
    _check_size(body, len(design.coded))
    return _from_design(design), {"kind": "design", "design": design.to_dict()}


def _table_design(factors: list[Factor], table: list[dict[str, float]] | None,
                  fixed: dict[str, float], replicates: int) -> Design:
    if not table:
        raise InvalidInput("table", "a table design needs at least one row")
    names = [f.name for f in factors]
    rows = []
    for i, row in enumerate(table):
        missing = [n for n in names if n not in row]
        if missing:
            raise InvalidInput("table", f"row {i + 1} lacks {missing[0]}", loc=("table", str(i)))
        extra = [n for n in row if n not in names]
        if extra:
            raise InvalidInput("table", f"row {i + 1}: {extra[0]} is not a factor",
                               loc=("table", str(i)))
        rows.append([float(row[n]) for n in names])
    natural = np.tile(np.array(rows), (replicates, 1))
    n = natural.shape[0]
    return Design(kind="custom", factors=factors, coded=coded_matrix(factors, natural),
                  std_order=np.arange(1, n + 1), run_order=np.arange(1, n + 1), fixed=fixed,
                  info={"replicates": replicates, "source": "table"})


def _plan_path(session: Session, body: StudyCreate,
               base: dict[str, float]) -> tuple[list[PlannedRun], dict[str, Any]]:
    path = body.path
    if path is None:
        raise InvalidInput("path", "a steepest-ascent study needs a path")
    model = None
    factors: list[Factor | str] | None = None
    if path.from_study is not None:
        source = get_study(session, path.from_study)
        model = screening_of(session, source, alpha=path.alpha)
    if body.factors:
        factors = list(_factors(body.factors))
    elif path.factors:
        known = {f.name: f for f in (model.factors or [])} if model is not None else {}
        factors = [known.get(n, n) for n in path.factors]
    elif model is not None:
        factors = list(model.significant_factors)
        if not factors:
            raise InvalidInput("path.factors", "the screening found no significant factor; "
                               "name the path factors")
    if not factors:
        raise InvalidInput("path.factors", "name the path factors (or give from_study)")
    names = [f.name if isinstance(f, Factor) else f for f in factors]
    held = {k: v for k, v in base.items() if k not in names}
    if model is not None:  # the screening's non-path factors sit at their centres (doe rule)
        held = {k: v for k, v in held.items()
                if k not in {f.name for f in model.factors or []}}
    plan = steepest_ascent(factors, model, start=path.start, step_sizes=path.step_sizes,
                           base_step=path.base_step, n_steps=path.n_steps,
                           direction=path.direction, fixed=held)
    return path_runs(plan), {"kind": "path", "plan": plan.to_dict()}


def path_runs(plan: AscentPlan) -> list[PlannedRun]:
    params = plan.parameter_sets()
    return [PlannedRun(i + 1, {}, dict(pt), params[i]) for i, pt in enumerate(plan.points)]


def create_study(session: Session, settings: Settings, body: StudyCreate, *,
                 calibration_id: int | None = None, stage: str | None = None,
                 idempotency_key: str | None = None, request_hash: str = "",
                 planned: tuple[list[PlannedRun], dict[str, Any]] | None = None) -> Study:
    """Plan the design, store the study and queue one job per run (caller's transaction)."""
    resolve_model(body.model)
    try:
        runs, info = planned if planned is not None else plan_study(session, body)
    except ParameterError as exc:
        raise InvalidInput.from_parameter_error(exc, "factors") from None
    base = _base_values(session, body)
    study = Study(name=body.name, design=body.design, request=body.model_dump(mode="json"),
                  design_info=info, base_parameters=base, preset=body.preset,
                  calibration_id=calibration_id, stage=stage, idempotency_key=idempotency_key,
                  request_hash=request_hash)
    session.add(study)
    session.flush()
    add_runs(session, settings, study, runs, body.seed, force=body.force, model=body.model,
             overrides=body.overrides)
    return study


def add_runs(session: Session, settings: Settings, study: Study, runs: Sequence[PlannedRun],
             seed: int, *, force: bool = False, model: Mapping[str, Any] | None = None,
             overrides: Mapping[str, Any] | None = None,
             confirmation_id: int | None = None) -> list[StudyRun]:
    """Queue ``runs`` (run order; run i gets seed + i - 1) as jobs of ``study``; with the
    study's ``target_se_deg`` each design run replicates itself (seeds s, s + 1, ...);
    confirmation runs are replicates already and stay single."""
    request = study.request or {}
    replication = None if confirmation_id is not None else replication_spec(
        request.get("target_se_deg"), request.get("max_replicates"))
    stride = (replication["max_replicates"] or 10) if replication else 1
    out = []
    for i, run in enumerate(runs):
        s = seed + i * stride  # adaptive runs use seeds s .. s + stride - 1: never shared
        job = submit_stacking(session, settings, run.parameters, study.preset, s, force=force,
                              model=model, overrides=overrides, replication=replication)
        row = StudyRun(study_id=study.id, confirmation_id=confirmation_id, run_order=i + 1,
                       std_order=run.std_order, coded=run.coded,
                       parameters=run.parameters, seed=s, job_id=job.id)
        session.add(row)
        out.append(row)
    session.flush()
    return out



def cancel_study(session: Session, study: Study) -> None:
    """Cancel the study's unfinished runs."""
    study.cancelled = True
    queue.cancel(session, study_job_ids(session, study.id))


def _unmeasured(session: Session, job: Job) -> bool:
    if job.status != "succeeded" or job.result_id is None:
        return False
    result = session.get(Result, job.result_id)
    return result is not None and result.kind == "stacking_angle" and result.angle_deg is None


def retry_runs(session: Session, settings: Settings, study: Study) -> None:
    """Queue a new job for every failed or cancelled run (same parameters and seed), and for
    a run that succeeded without a measured angle (stored before such runs counted as
    failed)."""
    if study.superseded:
        raise Conflict(f"study {study.id} was superseded by a later decision")
    runs = session.scalars(select(StudyRun).where(StudyRun.study_id == study.id))
    req = study.request
    for run in runs:
        job = session.get(Job, run.job_id)
        if job is not None and (job.status in ("failed", "cancelled") or _unmeasured(session,
                                                                                    job)):
            new = submit_stacking(session, settings, run.parameters, study.preset, run.seed,
                                  force=bool(req.get("force")), model=req.get("model"),
                                  overrides=req.get("overrides"))
            run.job_id = new.id
    study.cancelled = False
    session.flush()


__all__ = ["DoeError", "PlannedRun", "create_study", "plan_study", "retry_runs"]

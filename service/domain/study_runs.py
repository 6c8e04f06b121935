"""A study's runs read back: the run sheet with job status and response, the design with its
measured responses for the statistics, the path plan, the public record (no statistics
are computed here: ``service.domain.analysis``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from engine.doe.ascent import AscentPlan
from engine.doe.designs import Design
from engine.doe.factors import Factor
from engine.params import ParameterError, validate_parameters
from service.domain.errors import Conflict, InvalidInput
from service.domain.views import aggregate_status, fetch
from service.schemas.study import FactorIn, StudyPublic, StudyRunPublic
from service.store.models import Job, Result, Study, StudyRun

RESPONSE_FIELDS = {
    "angle_deg": ("angle_deg",),
    "silhouette_deg": ("silhouette", "mean_deg"),
    "height_ratio_angle_deg": ("height_ratio_angle_deg",),
}


def get_study(session: Session, study_id: int) -> Study:
    return fetch(session, Study, study_id, "study")


def study_factors(study: Study) -> list[Factor]:
    info = study.design_info
    if info.get("kind") == "path":
        return []
    return [Factor.from_dict(f) for f in info["design"]["factors"]]


def factor_names(study: Study) -> list[str]:
    info = study.design_info
    if info.get("kind") == "path":
        return list(info["plan"]["factor_names"])
    return [f["name"] for f in info["design"]["factors"]]


def response_value(result: Result | None, response: str = "angle_deg") -> float | None:
    """The chosen response of a stored result (None when missing)."""
    if result is None:
        return None
    value: Any = result.payload
    if isinstance(value, Mapping) and "means_deg" in value:  # an adaptive run: its means
        mean = value["means_deg"].get(REPLICATE_KEYS[response])
        return None if mean is None else float(mean)
    for key in RESPONSE_FIELDS[response]:
        value = value.get(key) if isinstance(value, Mapping) else None
    return None if value is None else float(value)


def run_rows(session: Session, study: Study, confirmation_id: int | None = None,
             response: str = "angle_deg") -> list[StudyRunPublic]:
    """The study's runs (run order) with their job status and response."""
    return _runs_with_seeds(session, study, confirmation_id, response)[0]


def _runs_with_seeds(session: Session, study: Study, confirmation_id: int | None,
                     response: str) -> tuple[list[StudyRunPublic], list[list[float]]]:
    """``run_rows`` and, per run, the chosen response of each of its seeds when the run
    replicated itself (``target_se_deg``; an empty list for a single-seed run), from one read
    of the jobs and results."""
    runs = list(session.scalars(
        select(StudyRun).where(StudyRun.study_id == study.id,
                               StudyRun.confirmation_id.is_(None) if confirmation_id is None
                               else StudyRun.confirmation_id == confirmation_id)
        .order_by(StudyRun.run_order)))
    jobs = {j.id: j for j in session.scalars(select(Job).where(
        Job.id.in_([r.job_id for r in runs])))}
    result_ids = [j.result_id for j in jobs.values() if j.result_id is not None]
    results = {r.id: r for r in session.scalars(select(Result).where(Result.id.in_(result_ids)))}
    names = factor_names(study)
    out = []
    seeds: list[list[float]] = []
    for r in runs:
        job = jobs[r.job_id]
        res = results.get(job.result_id) if job.result_id is not None else None
        out.append(StudyRunPublic(
            run_order=r.run_order, std_order=r.std_order, coded=r.coded,
            factors={n: r.parameters[n] for n in names if n in r.parameters}, seed=r.seed,
            job_id=job.id, status=job.status,  # type: ignore[arg-type]
            angle_deg=res.angle_deg if res is not None else None,
            response=response_value(res, response)))
        values = (res.payload.get("values_deg") or {}) if res is not None else {}
        seeds.append([float(v) for v in values.get(REPLICATE_KEYS[response], [])])
    return out, seeds


def responses_or_409(rows: Sequence[StudyRunPublic]) -> list[float]:
    """All responses, or a 409 naming the runs that are not (successfully) finished."""
    pending = [r.run_order for r in rows if r.status in ("queued", "running")]
    if pending:
        raise Conflict(f"{len(pending)} run(s) not finished yet (runs {pending[:10]})")
    bad = [r.run_order for r in rows if r.status != "succeeded" or r.response is None]
    if bad:
        raise Conflict(f"run(s) {bad[:10]} failed or were cancelled; retry them first")
    return [float(r.response) for r in rows if r.response is not None]


def design_with_response(session: Session, study: Study,
                         response: str = "angle_deg") -> Design:
    """The study's design with the measured response column ``angle`` (run order)."""
    if study.design_info.get("kind") == "path":
        raise Conflict(f"study {study.id} is a steepest-ascent path: it has no design matrix "
                       "to fit")
    rows, per_run = _runs_with_seeds(session, study, None, response)
    y = responses_or_409(rows)
    design = Design.from_dict(study.design_info["design"])
    if not any(len(v) > 1 for v in per_run):
        return design.with_response("angle", y)
    # adaptive runs: every seed is an observation of its design point, so the fit is that of
    # the means (weighted by their counts) and the replicate scatter is the pure error
    counts = np.array([max(len(v), 1) for v in per_run])
    values = np.concatenate([v if len(v) else [yi] for v, yi in zip(per_run, y, strict=True)])
    d = design.to_dict()
    info = dict(d.get("info") or {}, replicates_per_run=counts.tolist())
    return Design(kind=design.kind, factors=design.factors,
                  coded=np.repeat(design.coded, counts, axis=0),
                  std_order=np.repeat(design.std_order, counts),
                  run_order=np.repeat(design.run_order, counts), fixed=design.fixed,
                  info=info, responses={"angle": values})


REPLICATE_KEYS = {"angle_deg": "angle_deg", "silhouette_deg": "silhouette_deg",
                  "height_ratio_angle_deg": "height_ratio_angle_deg"}


def path_plan(study: Study) -> AscentPlan:
    if study.design_info.get("kind") != "path":
        raise Conflict(f"study {study.id} is not a steepest-ascent path")
    return AscentPlan.from_dict(study.design_info["plan"])


def study_public(session: Session, study: Study) -> StudyPublic:
    rows = run_rows(session, study)
    counts: dict[str, int] = {}
    for r in rows:
        counts[r.status] = counts.get(r.status, 0) + 1
    info = study.design_info
    if info.get("kind") == "path":
        plan = info["plan"]
        factors = [FactorIn(name=n, low=min(p[n] for p in plan["points"]),
                            high=max(p[n] for p in plan["points"]))
                   for n in plan["factor_names"]]
        fixed = dict(plan.get("fixed") or {})
    else:
        factors = [FactorIn(**f) for f in info["design"]["factors"]]
        fixed = dict(info["design"].get("fixed") or {})
    return StudyPublic(
        id=study.id, name=study.name, design=study.design, preset=study.preset,
        status=aggregate_status(r.status for r in rows),  # type: ignore[arg-type]
        calibration_id=study.calibration_id, stage=study.stage, superseded=study.superseded,
        n_runs=len(rows), counts=counts, factors=factors, fixed=fixed, design_info=info,
        created_at=study.created_at,  # type: ignore[arg-type]
    )


def study_job_ids(session: Session, study_id: int) -> list[int]:
    return list(session.scalars(select(StudyRun.job_id).where(StudyRun.study_id == study_id)))


def validate_point(point: Mapping[str, float], names: Sequence[str]) -> dict[str, float]:
    """A natural point over exactly the study's factors, each within the engine's range."""
    missing = [n for n in names if n not in point]
    if missing:
        raise InvalidInput(missing[0], "the point lacks this factor", loc=("point", missing[0]))
    extra = [n for n in point if n not in names]
    if extra:
        raise InvalidInput(extra[0], "not a factor of the study", loc=("point", extra[0]))
    try:
        validate_parameters({n: point[n] for n in names}, complete=False)
    except ParameterError as exc:
        raise InvalidInput.from_parameter_error(exc, "point") from None
    return {n: float(point[n]) for n in names}


def run_sheet(session: Session, study: Study,
              response: str = "angle_deg") -> tuple[list[StudyRunPublic], str]:
    """The run sheet in run order and, once every run succeeded, its text table."""
    rows = run_rows(session, study, response=response)
    text = ""
    if all(r.status == "succeeded" for r in rows):
        if study.design_info.get("kind") == "path":
            text = path_plan(study).to_text([float(r.response or 0) for r in rows])
        else:
            text = design_with_response(session, study, response).to_text()
    return rows, text

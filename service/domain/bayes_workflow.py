"""Calibrations with ``method: bayes``: ``engine.calib``'s ask/tell driven over stored runs.

Each batch the calibration asks for is one ``table`` study of the calibration (stage
``bayes``), its ``design_info["bayes"]`` saying what the runs are for (start, search,
confirmation), their batch number and the search state they were chosen on. :func:`step`
rebuilds the :class:`~engine.calib.BayesCalibration` from every finished run -- ``ask`` is a
function of the runs told -- and either queues the next batch or, when it asks for nothing
more, records the result as the calibration's ``bayes`` decision and finishes. Like the recipe's
state machine it is idempotent and runs inside the caller's transaction.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from engine.calib import BayesCalibration, BayesResult, BayesSettings, Proposal, Target
from engine.doe.errors import DoeError
from engine.doe.factors import Factor
from service.config import Settings
from service.domain.analysis import reference_point
from service.domain.errors import InvalidInput
from service.domain.studies import create_study
from service.domain.study_runs import run_rows
from service.domain.views import aggregate_status
from service.schemas.bayes import BayesMethodSettings
from service.schemas.study import CalibrationCreate, FactorIn, StudyCreate, StudyRunPublic
from service.store.models import Calibration, CalibrationDecision, Study, now

STAGE = "bayes"
SEED_STRIDE = 100  # batch b's runs use seeds seed + 100 b + run - 1
MAIN_RESPONSE = "angle_deg"


def settings_of(req: CalibrationCreate) -> BayesMethodSettings:
    return req.bayes or BayesMethodSettings()


def _factors(bs: BayesMethodSettings) -> list[Factor]:
    try:
        return [Factor(f.name, f.low, f.high) for f in bs.factors]
    except (DoeError, ValueError) as exc:
        raise InvalidInput("bayes.factors", str(exc)) from None


def targets_of(req: CalibrationCreate) -> list[Target]:
    bs = settings_of(req)
    return [Target(MAIN_RESPONSE, req.target, bs.tolerance),
            *(Target(t.response, t.target, t.tolerance) for t in bs.extra_targets)]


def new_calibration(session: Session, req: CalibrationCreate) -> BayesCalibration:
    bs = settings_of(req)
    ref = reference_point(session, bs.reference) if bs.reference else None
    return calibration_for(req, ref)


def calibration_for(req: CalibrationCreate,
                    ref: Mapping[str, float] | None = None) -> BayesCalibration:
    """The ask/tell object of a request, nothing told (``ref``: the reference set's values)."""
    bs = settings_of(req)
    factors = _factors(bs)
    settings = BayesSettings(
        n_start=bs.n_start, batch_size=bs.batch_size, max_simulations=bs.max_simulations,
        confirmation_runs=bs.confirmation_runs,
        max_confirmation_runs=bs.max_confirmation_runs, p_stop=bs.p_stop, sd_stop=bs.sd_stop,
        alpha=bs.alpha, seed=req.seed,
        reference=None if ref is None else {f.name: ref[f.name] for f in factors
                                            if f.name in ref})
    try:
        return BayesCalibration(factors, targets_of(req), settings)
    except ValueError as exc:
        raise InvalidInput("bayes", str(exc)) from None


def studies_of(session: Session, cal: Calibration) -> list[Study]:
    """The calibration's batch studies, in the order they were queued."""
    return list(session.scalars(select(Study).where(
        Study.calibration_id == cal.id, Study.stage == STAGE).order_by(Study.id)))


def rebuild(session: Session, req: CalibrationCreate,
            studies: list[Study]) -> BayesCalibration:
    """The ask/tell object with every finished run of ``studies`` told, in order."""
    calib = new_calibration(session, req)
    names = [t.name for t in calib.targets]
    for study in studies:
        tell_study(calib, study.design_info,
                   {n: run_rows(session, study, response=n) for n in names})
    return calib


def tell_study(calib: BayesCalibration, design_info: Mapping[str, Any],
               rows: Mapping[str, Sequence[StudyRunPublic]]) -> None:
    """Tell ``calib`` one batch study's finished runs (``rows``: its run sheet per response
    name, as ``GET /v1/studies/{id}/runs?response=...`` returns it)."""
    meta = design_info.get("bayes", {})
    if meta.get("history") is not None:
        calib.history.append(meta["history"])
    names = [t.name for t in calib.targets]
    for i, row in enumerate(rows[names[0]]):
        values = {n: rows[n][i].response for n in names}
        if row.status != "succeeded" or any(v is None for v in values.values()):
            continue
        calib.tell({"point": row.factors, "purpose": meta.get("purpose", "search"),
                    "batch": int(meta.get("batch", 0))},
                   {n: float(v) for n, v in values.items() if v is not None})


def _queue_batch(session: Session, settings: Settings, cal: Calibration,
                 req: CalibrationCreate, calib: BayesCalibration,
                 batch: list[Proposal]) -> Study:
    first = batch[0]
    fixed = {k: v for k, v in req.fixed.items() if k not in {f.name for f in calib.factors}}
    body = StudyCreate(
        name=f"{req.name or 'calibration'}: bayes {first.purpose} (batch {first.batch})",
        design="table", factors=[FactorIn(**f.to_dict()) for f in calib.factors],
        table=[p.point for p in batch], parameter_set=req.parameter_set, fixed=fixed,
        preset=req.preset, seed=req.seed + SEED_STRIDE * first.batch, force=req.force,
        model=req.model, overrides=req.overrides)
    from service.domain.studies import plan_study

    runs, info = plan_study(session, body)
    history = calib.history[-1] if first.purpose != "start" and calib.history else None
    info = {**info, "bayes": {"purpose": first.purpose, "batch": first.batch,
                              "proposals": [p.to_dict() for p in batch], "history": history}}
    return create_study(session, settings, body, calibration_id=cal.id, stage=STAGE,
                        planned=(runs, info))


def start(session: Session, settings: Settings, cal: Calibration,
          req: CalibrationCreate) -> Study:
    """Queue the start design (a 422 here writes nothing)."""
    if req.target_se_deg is not None:  # the GP takes single runs; it chooses its replicates
        raise InvalidInput("target_se_deg", "method bayes replicates by its own choice (its "
                           "start and confirmations); leave target_se_deg unset")
    calib = new_calibration(session, req)
    return _queue_batch(session, settings, cal, req, calib, calib.ask())


def step(session: Session, settings: Settings, cal: Calibration,
         req: CalibrationCreate) -> bool:
    """Take at most one transition; True when something changed."""
    if cal.stage == "done":
        return False
    studies = studies_of(session, cal)
    if not studies:
        start(session, settings, cal, req)
        cal.updated_at = now()
        return True
    state = aggregate_status(r.status for r in run_rows(session, studies[-1]))
    if state in ("queued", "running"):
        return False
    if state != "succeeded":
        cal.status, cal.error = "failed", (
            f"bayes: some runs {state}; retry them (POST /v1/studies/{studies[-1].id}/retry) "
            "and continue the calibration")
        cal.revision += 1
        cal.updated_at = now()
        return True
    calib = rebuild(session, req, studies)
    batch = calib.ask()
    if batch:
        _queue_batch(session, settings, cal, req, calib, batch)
        cal.updated_at = now()
        return True
    result = calib.result()
    session.add(CalibrationDecision(calibration_id=cal.id, stage=STAGE, source="auto",
                                    value=result_value(result),
                                    evidence={"text": result.to_text(),
                                              "result": result.to_dict()}))
    cal.stage = "done"
    cal.status = "succeeded"
    cal.revision += 1
    cal.updated_at = now()
    return True


def result_value(result: BayesResult) -> dict[str, Any]:
    """The decision's value: everything but the sample (that is in the evidence)."""
    d = result.to_dict()
    d.pop("sample", None)
    return d


def progress_of(session: Session, cal: Calibration) -> tuple[dict[str, int], dict[str, Any]]:
    """(studies by label, run counts) for the calibration's public record."""
    studies: dict[str, int] = {}
    counts: dict[str, Any] = {"total": 0}
    for s in studies_of(session, cal):
        meta = s.design_info.get("bayes", {})
        studies[f"bayes_{meta.get('batch', 0)}_{meta.get('purpose', 'search')}"] = s.id
        for r in run_rows(session, s):
            counts[r.status] = counts.get(r.status, 0) + 1
            counts["total"] += 1
    return studies, {STAGE: counts} if studies else {}


def summary_of(value: dict[str, Any]) -> dict[str, Any]:
    """The summary lines of a finished bayes calibration (its decision's value)."""
    conf = value["confirmations"][-1] if value.get("confirmations") else None
    out: dict[str, Any] = {
        "method": "bayes", "verdict": value.get("status"),
        "optimum": value["recommended"]["point"], "rule": value["recommended"]["rule"],
        "probability": value["recommended"]["probability"],
        "n_simulations": value.get("n_simulations"),
        "spread": value["equivalent_set"]["spread"],
        "no_effect": [f["name"] for f in value.get("factor_effects", []) if f["no_effect"]],
        "resolution": value.get("resolution", {}), "warnings": value.get("warnings", [])}
    if conf is not None:
        main = conf["per_target"].get(MAIN_RESPONSE, {})
        out["confirmation"] = {"observed_mean": main.get("mean"), "observed_sd": main.get("sd"),
                               "n": conf["n"], "ci_low": main.get("low"),
                               "ci_high": main.get("high"),
                               "verdict": "confirmed" if conf["confirmed"] else
                               "not confirmed"}
    return out


def decision_text(value: dict[str, Any]) -> str:
    """One line: the verdict, the recommended point and the runs used."""
    rec = value.get("recommended", {})
    pt = ", ".join(f"{k} = {x:.4g}" for k, x in (rec.get("point") or {}).items())
    return (f"{value.get('status')} after {value.get('n_simulations')} runs; recommended "
            f"{pt} ({rec.get('rule')}, P {rec.get('probability', float('nan')):.2f})")

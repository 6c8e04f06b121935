"""Calibrations: the study's workflow as a state machine over studies and recorded decisions.

    screening (Plackett-Burman) -> decision: the factors to carry on
    steepest_ascent (path)      -> decision: the step nearest the target, next levels
    box_behnken                 -> decision: the model terms (backward reduction)
    optimum                     -> decision: the point chosen on the target contour
    confirmation (replicates)   -> outcome: prediction interval, verdict, relative error

:func:`advance` moves one calibration forward as far as its finished runs allow. It is
idempotent and runs inside one ``BEGIN IMMEDIATE`` transaction, so the server's coordinator can
call it every second, from any process, across restarts. Every decision is stored with the
evidence it was made on (the ``engine.doe`` record) and may be overridden by a user: later
stages are then superseded (their unfinished jobs cancelled) and redone from the new decision;
identical runs are reused from the store, so nothing is simulated twice.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from engine.doe.ascent import AscentPlan, nearest_step, steepest_ascent
from engine.doe.errors import DoeError
from engine.doe.factors import Factor
from engine.params import ParameterError
from service import queue
from service.analysis import (
    ascent_of,
    confirmation_of,
    fit_of,
    optimum_of,
    reference_point,
    screening_of,
)
from service.config import Settings
from service.db import Database, is_storage_error
from service.errors import Conflict, InvalidInput
from service.models import Calibration, CalibrationDecision, Confirmation, Study, now
from service.studies import (
    create_study,
    path_plan,
    path_runs,
    run_rows,
    study_job_ids,
    validate_point,
)
from service.study_schemas import (
    CalibrationCreate,
    ConfirmationCreate,
    FactorIn,
    ModelChoice,
    PathSpec,
    StudyCreate,
)
from service.views import aggregate_status

log = logging.getLogger("demcal.workflow")

STAGES = ("screening", "steepest_ascent", "box_behnken", "optimum", "confirmation", "done")
DECIDED = ("screening", "steepest_ascent", "box_behnken", "optimum")
SEED_STRIDE = 1000  # stage i's runs use seeds seed + i*1000 + run - 1


def stage_index(stage: str) -> int:
    return STAGES.index(stage)


# -- reading state ---------------------------------------------------------------------------
def active_study(session: Session, cal: Calibration, stage: str) -> Study | None:
    return session.scalar(select(Study).where(
        Study.calibration_id == cal.id, Study.stage == stage, Study.superseded.is_(False))
        .order_by(Study.id.desc()).limit(1))


def active_decision(session: Session, cal: Calibration, stage: str) -> CalibrationDecision | None:
    return session.scalar(select(CalibrationDecision).where(
        CalibrationDecision.calibration_id == cal.id, CalibrationDecision.stage == stage,
        CalibrationDecision.superseded.is_(False)).order_by(CalibrationDecision.id.desc())
        .limit(1))


def active_confirmation(session: Session, cal: Calibration) -> Confirmation | None:
    bbd = active_study(session, cal, "box_behnken")
    if bbd is None:
        return None
    return session.scalar(select(Confirmation).where(
        Confirmation.study_id == bbd.id, Confirmation.superseded.is_(False))
        .order_by(Confirmation.id.desc()).limit(1))


def _need(session: Session, cal: Calibration, stage: str) -> CalibrationDecision:
    d = active_decision(session, cal, stage)
    if d is None:
        raise RuntimeError(f"calibration {cal.id}: no {stage} decision")
    return d


def _runs_state(session: Session, study: Study, confirmation_id: int | None = None) -> str:
    return aggregate_status(r.status for r in run_rows(session, study, confirmation_id))


# -- creating stages -------------------------------------------------------------------------
def _stage_seed(req: CalibrationCreate, stage: str) -> int:
    return req.seed + stage_index(stage) * SEED_STRIDE


def _common(req: CalibrationCreate, stage: str) -> dict[str, Any]:
    return {"parameter_set": req.parameter_set, "preset": req.preset, "force": req.force,
            "model": req.model, "overrides": req.overrides, "seed": _stage_seed(req, stage),
            "target_se_deg": req.target_se_deg, "max_replicates": req.max_replicates,
            "name": f"{req.name or 'calibration'}: {stage}"}


def _screening_study(session: Session, settings: Settings, cal: Calibration,
                     req: CalibrationCreate) -> Study:
    body = StudyCreate(design="plackett-burman", factors=req.screening.factors,
                       n_runs=req.screening.n_runs, replicates=req.screening.replicates,
                       fixed=req.fixed, **_common(req, "screening"))
    return create_study(session, settings, body, calibration_id=cal.id, stage="screening")


def _path_study(session: Session, settings: Settings, cal: Calibration,
                req: CalibrationCreate) -> Study:
    decision = _need(session, cal, "screening")
    screening = active_study(session, cal, "screening")
    assert screening is not None
    names = list(decision.value["factors"])
    st = req.ascent
    spec = PathSpec(factors=names, from_study=screening.id, alpha=req.screening.alpha,
                    n_steps=st.n_steps, direction=st.direction, step_sizes=st.step_sizes,
                    start=st.start, base_step=2.0 / (st.n_steps - 1))
    if st.start is None:
        spec.start = _centred_start(session, screening, names, spec)
    fixed = {k: v for k, v in req.fixed.items() if k not in names}
    body = StudyCreate(design="steepest-ascent", path=spec, fixed=fixed,
                       **_common(req, "steepest_ascent"))
    return create_study(session, settings, body, calibration_id=cal.id,
                        stage="steepest_ascent")


def _centred_start(session: Session, screening: Study, names: list[str],
                   spec: PathSpec) -> dict[str, float]:
    """Start so that the path is centred on the design centre: with the base step of
    2/(n-1) coded units, the factor with the largest effect then runs from its low level to its
    high level (as the study's X4 0.4 -> 0.9 and X5 0.3 -> 0.8 did)."""
    model = screening_of(session, screening, alpha=spec.alpha)
    by_name = {f.name: f for f in model.factors or []}
    factors = [by_name[n] for n in names]
    probe = steepest_ascent(factors, model, step_sizes=spec.step_sizes, base_step=spec.base_step,
                            n_steps=1, direction=spec.direction)
    half = (spec.n_steps - 1) / 2.0
    return {f.name: f.center - probe.step[f.name] * half for f in factors}


def _bbd_study(session: Session, settings: Settings, cal: Calibration,
               req: CalibrationCreate) -> Study:
    decision = _need(session, cal, "steepest_ascent")
    path = active_study(session, cal, "steepest_ascent")
    assert path is not None
    levels = [FactorIn(**f) for f in decision.value["levels"]]
    names = {f.name for f in levels}
    held = path_plan(path).fixed
    fixed = {**{k: v for k, v in held.items() if k not in names},
             **{k: v for k, v in req.fixed.items() if k not in names}}
    bb = req.box_behnken
    body = StudyCreate(design="box-behnken", factors=levels, center=bb.center,
                       replicates=bb.replicates, fixed=fixed, **_common(req, "box_behnken"))
    return create_study(session, settings, body, calibration_id=cal.id, stage="box_behnken")


def _model_choice(req: CalibrationCreate, terms: list[str]) -> ModelChoice:
    return ModelChoice(model=",".join(terms) or "mean", reduce="none",
                       alpha=req.box_behnken.alpha)


# -- decisions -------------------------------------------------------------------------------
def _decide(session: Session, cal: Calibration, stage: str, value: dict[str, Any],
            evidence: dict[str, Any], source: str = "auto") -> CalibrationDecision:
    d = CalibrationDecision(calibration_id=cal.id, stage=stage, source=source, value=value,
                            evidence=evidence)
    session.add(d)
    session.flush()
    return d


def _screening_decision(session: Session, cal: Calibration, req: CalibrationCreate,
                        study: Study) -> tuple[dict[str, Any], dict[str, Any]]:
    res = screening_of(session, study, alpha=req.screening.alpha)
    significant = list(res.significant)
    by_effect = [res.factor_names[j] for j in
                 sorted(range(len(res.factor_names)), key=lambda j: -abs(res.effects[j]))]
    chosen = significant[: req.screening.max_factors]
    notes = []
    if len(significant) > len(chosen):
        notes.append(f"{len(significant)} significant; kept the {len(chosen)} largest effects")
    for name in by_effect:
        if len(chosen) >= req.screening.min_factors:
            break
        if name not in chosen:
            chosen.append(name)
            notes.append(f"{name} added by |effect| (not significant at "
                         f"alpha {req.screening.alpha:g}) to reach {req.screening.min_factors}")
    value = {"factors": chosen, "significant": significant, "notes": notes}
    return value, {"screening": res.to_dict(), "text": res.to_text()}


def _ascent_value(plan: AscentPlan, responses: list[float], target: float,
                  step: int | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    auto = nearest_step(plan, responses, target)
    choice = auto
    if step is not None:  # the user's step: the same rule on that step's own response picks it
        choice = nearest_step(plan, responses, responses[step - 1])
        choice.target = target
        choice.relative_errors_percent = auto.relative_errors_percent
    value = {"step": choice.step, "centre": choice.centre,
             "levels": [f.to_dict() for f in choice.next_factors], "at_end": choice.at_end,
             "relative_error_percent": auto.relative_errors_percent[choice.step - 1]}
    evidence = {"plan": plan.to_dict(), "responses": responses, "choice": choice.to_dict(),
                "text": plan.to_text(responses) + "\n\n" + choice.to_text()}
    return value, evidence


def _bbd_decision(session: Session, req: CalibrationCreate,
                  study: Study) -> tuple[dict[str, Any], dict[str, Any]]:
    bb = req.box_behnken
    choice = ModelChoice(model=bb.model, reduce=bb.reduce, alpha=bb.alpha,
                         hierarchy=bb.hierarchy)
    full, final = fit_of(session, study, choice)
    terms = [t for t in final.term_names if t != "Intercept"]
    value = {"terms": terms, "equation_coded": final.equation_coded(),
             "equation_natural": final.equation_natural() if final.factors else None}
    evidence = {"full": full.to_dict(), "full_text": full.to_text(), "reduced": final.to_dict(),
                "reduced_text": final.to_text()}
    return value, evidence


def _optimum_decision(session: Session, req: CalibrationCreate,
                      study: Study, terms: list[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    _, model = fit_of(session, study, _model_choice(req, terms))
    opt = optimum_of(model, req.target, reference_point(session, req.optimum.reference),
                     req.optimum.n_samples)
    value = {"point": opt.natural, "coded": opt.coded.tolist(), "predicted": opt.prediction[0],
             "reached": opt.reached}
    record = opt.to_dict()
    record.pop("candidates", None)  # the sampled contour is recomputable; keep the record small
    return value, {"optimum": record, "n_candidates": len(opt.desirability),
                   "text": opt.to_text()}


# -- the state machine -----------------------------------------------------------------------
def _move(cal: Calibration, req: CalibrationCreate, decided: str) -> None:
    cal.stage = STAGES[stage_index(decided) + 1]
    cal.revision += 1
    cal.updated_at = now()
    if decided in req.pause_after:
        cal.status = "paused"


def _fail(cal: Calibration, message: str) -> None:
    cal.status = "failed"
    cal.error = message
    cal.updated_at = now()
    cal.revision += 1


def step(session: Session, settings: Settings, cal: Calibration) -> bool:
    """Take at most one transition; True when something changed."""
    if cal.status != "running":
        return False
    req = CalibrationCreate(**cal.request)
    stage = cal.stage
    try:
        with session.begin_nested():  # a failed step writes nothing but the failure
            if req.method == "bayes":  # its own state machine (service.bayes_workflow)
                from service import bayes_workflow

                return bayes_workflow.step(session, settings, cal, req)
            return _step(session, settings, cal, req, stage)
    except (DoeError, ParameterError, InvalidInput, Conflict) as exc:
        _fail(cal, f"{stage}: {exc}")
        return True
    except OperationalError:  # a busy database: the coordinator tries again
        raise
    except Exception as exc:  # a bug must not leave the calibration "running" for ever
        log.exception("calibration %d: %s step failed", cal.id, stage)
        _fail(cal, f"{stage}: internal error: {type(exc).__name__}: {exc}")
        return True


def _step(session: Session, settings: Settings, cal: Calibration, req: CalibrationCreate,
          stage: str) -> bool:
    if stage == "optimum":
        bbd = active_study(session, cal, "box_behnken")
        assert bbd is not None
        terms = list(_need(session, cal, "box_behnken").value["terms"])
        value, evidence = _optimum_decision(session, req, bbd, terms)
        _decide(session, cal, "optimum", value, evidence)
        _move(cal, req, "optimum")
        return True
    if stage == "confirmation":
        return _confirmation_step(session, settings, cal, req)
    if stage == "done":
        return False
    study = active_study(session, cal, stage)
    if study is None:
        maker = {"screening": _screening_study, "steepest_ascent": _path_study,
                 "box_behnken": _bbd_study}[stage]
        maker(session, settings, cal, req)
        cal.updated_at = now()
        return True
    state = _runs_state(session, study)
    if state in ("queued", "running"):
        return False
    if state != "succeeded":
        _fail(cal, f"{stage}: some runs {state}; retry them (POST /v1/studies/{study.id}"
                   "/retry) and continue the calibration")
        return True
    if stage == "screening":
        value, evidence = _screening_decision(session, cal, req, study)
    elif stage == "steepest_ascent":
        plan, y, _ = ascent_of(session, study, req.target)
        value, evidence = _ascent_value(plan, y, req.target)
    else:
        value, evidence = _bbd_decision(session, req, study)
    _decide(session, cal, stage, value, evidence)
    _move(cal, req, stage)
    return True


def _confirmation_step(session: Session, settings: Settings, cal: Calibration,
                       req: CalibrationCreate) -> bool:
    from service.routers.studies import add_confirmation

    bbd = active_study(session, cal, "box_behnken")
    assert bbd is not None
    conf = active_confirmation(session, cal)
    terms = list(_need(session, cal, "box_behnken").value["terms"])
    choice = _model_choice(req, terms)
    if conf is None:
        point = _need(session, cal, "optimum").value["point"]
        body = ConfirmationCreate(**choice.model_dump(), point=point, target=req.target,
                                  replicates=req.confirmation.replicates,
                                  seed=_stage_seed(req, "confirmation"))
        add_confirmation(session, settings, bbd, body)
        cal.updated_at = now()
        return True
    rows = run_rows(session, bbd, confirmation_id=conf.id)
    state = aggregate_status(r.status for r in rows)
    if state in ("queued", "running"):
        return False
    if state != "succeeded":
        _fail(cal, f"confirmation: some runs {state}")
        return True
    _, model = fit_of(session, bbd, choice)
    angles = [float(r.angle_deg) for r in rows if r.angle_deg is not None]
    c = confirmation_of(model, conf.point, angles, req.target, alpha=req.confirmation.alpha)
    _decide(session, cal, "confirmation", {"confirmation_id": conf.id, **c.to_dict()},
            {"text": c.to_text(), "angles_deg": angles})
    cal.stage = "done"
    cal.status = "succeeded"
    cal.updated_at = now()
    cal.revision += 1
    return True


def advance(db: Database, settings: Settings, calibration_id: int, max_steps: int = 10) -> None:
    """Move one calibration forward as far as it can go now (each step its own transaction)."""
    for _ in range(max_steps):
        with db.write_session() as session:
            cal = session.get(Calibration, calibration_id)
            if cal is None or not step(session, settings, cal):
                return


def advance_all(db: Database, settings: Settings | None = None) -> None:
    """Advance every running calibration (the coordinator calls this once a second)."""
    from service.config import get_settings

    settings = settings or get_settings(db_path=db.path)
    with db.read_session() as session:
        ids = list(session.scalars(select(Calibration.id).where(Calibration.status == "running")))
    for cid in ids:
        try:
            advance(db, settings, cid)
        except Exception as exc:
            if is_storage_error(exc):  # the store, not this calibration: the caller backs off
                raise
            log.exception("calibration %d: advance failed", cid)


# -- user actions ----------------------------------------------------------------------------
def override(session: Session, settings: Settings, cal: Calibration, stage: str,
             value: dict[str, Any], note: str = "") -> CalibrationDecision:
    """Replace the decision of ``stage`` with the user's; later stages are redone."""
    if stage not in DECIDED:
        raise InvalidInput("stage", f"decisions can be overridden for {', '.join(DECIDED)}",
                           loc=("path", "stage"))
    if cal.status == "cancelled":
        raise Conflict(f"calibration {cal.id} was cancelled")
    previous = active_decision(session, cal, stage)
    if previous is None:
        raise Conflict(f"calibration {cal.id} has no {stage} decision yet")
    req = CalibrationCreate(**cal.request)
    new_value, evidence = _user_value(session, cal, req, stage, value)
    idx = stage_index(stage)
    later = [s for s in STAGES if stage_index(s) >= idx]
    session.execute(update(CalibrationDecision).where(
        CalibrationDecision.calibration_id == cal.id, CalibrationDecision.stage.in_(later))
        .values(superseded=True))
    for study in session.scalars(select(Study).where(
            Study.calibration_id == cal.id, Study.superseded.is_(False))):
        if study.stage is not None and stage_index(study.stage) > idx:
            study.superseded = True
            queue.cancel(session, study_job_ids(session, study.id))
    conf = active_confirmation(session, cal)
    if conf is not None:  # confirmation runs always follow the decisions
        conf.superseded = True
        from service.models import StudyRun

        ids = list(session.scalars(select(StudyRun.job_id).where(
            StudyRun.confirmation_id == conf.id)))
        queue.cancel(session, ids)
    evidence = {**previous.evidence, **evidence, "replaces_decision": previous.id,
                "previous_value": previous.value, "note": note}
    d = _decide(session, cal, stage, new_value, evidence, source="user")
    cal.stage = STAGES[idx + 1]
    cal.status = "running"
    cal.error = None
    cal.revision += 1
    cal.updated_at = now()
    return d


def _user_value(session: Session, cal: Calibration, req: CalibrationCreate, stage: str,
                value: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Validate a user's decision value (422 naming the field when it is not usable)."""
    if stage == "screening":
        names = value.get("factors")
        allowed = [f.name for f in req.screening.factors]
        if not isinstance(names, list) or not names:
            raise InvalidInput("value.factors", "give a non-empty list of factor names")
        bad = [n for n in names if n not in allowed]
        if bad:
            raise InvalidInput("value.factors", f"{bad[0]!r} is not a screening factor; "
                               f"choose from {', '.join(allowed)}")
        if not 3 <= len(names) <= 7:
            raise InvalidInput("value.factors", "a Box-Behnken design needs 3 to 7 factors")
        return {"factors": list(dict.fromkeys(names)), "notes": ["chosen by the user"]}, {}
    if stage == "steepest_ascent":
        path = active_study(session, cal, "steepest_ascent")
        assert path is not None
        plan, y, _ = ascent_of(session, path, req.target)
        if "step" in value:
            s = value["step"]
            if not isinstance(s, int) or not 1 <= s <= len(y):
                raise InvalidInput("value.step", f"a step between 1 and {len(y)}")
            return _ascent_value(plan, y, req.target, step=s)
        levels = value.get("levels")
        if not isinstance(levels, list):
            raise InvalidInput("value", "give {'step': n} or {'levels': [{name, low, high}]}")
        if not all(isinstance(f, dict) for f in levels):
            raise InvalidInput("value.levels", "give each level as {name, low, high}",
                               loc=("value", "levels"))
        try:
            factors = [Factor.from_dict(f) for f in levels]
        except ParameterError as exc:
            raise InvalidInput.from_parameter_error(exc, "value", "levels") from None
        except (DoeError, TypeError, ValueError) as exc:
            raise InvalidInput("value.levels", str(exc), loc=("value", "levels")) from None
        if sorted(f.name for f in factors) != sorted(plan.factor_names):
            raise InvalidInput("value.levels", "give levels for exactly the path factors: "
                               + ", ".join(plan.factor_names))
        return {"step": None, "levels": [f.to_dict() for f in factors],
                "centre": {f.name: f.center for f in factors}, "at_end": False}, {}
    if stage == "box_behnken":
        terms = value.get("terms")
        if not isinstance(terms, list) or not terms:
            raise InvalidInput("value.terms", "give a non-empty list of terms like A, B, A^2")
        bbd = active_study(session, cal, "box_behnken")
        assert bbd is not None
        _, model = fit_of(session, bbd, _model_choice(req, [str(t) for t in terms]))
        return {"terms": [t for t in model.term_names if t != "Intercept"],
                "equation_coded": model.equation_coded(),
                "equation_natural": model.equation_natural() if model.factors else None}, {
            "reduced": model.to_dict(), "reduced_text": model.to_text()}
    # optimum
    bbd = active_study(session, cal, "box_behnken")
    assert bbd is not None
    point = value.get("point")
    if not isinstance(point, dict):
        raise InvalidInput("value.point", "give the point as {factor name: value}")
    from service.studies import factor_names

    pt = validate_point(point, factor_names(bbd))
    terms = list(_need(session, cal, "box_behnken").value["terms"])
    _, model = fit_of(session, bbd, _model_choice(req, terms))
    predicted = float(model.predict_natural(pt)[0])
    return {"point": pt, "predicted": predicted,
            "reached": math.isclose(predicted, req.target, rel_tol=1e-3)}, {}


def resume(cal: Calibration) -> None:
    """Continue a paused (or failed, after its runs were retried) calibration."""
    if cal.status not in ("paused", "failed"):
        raise Conflict(f"calibration {cal.id} is {cal.status}, not paused or failed")
    cal.status = "running"
    cal.error = None
    cal.revision += 1
    cal.updated_at = now()


def cancel(session: Session, cal: Calibration) -> None:
    """Stop a calibration and cancel its unfinished runs."""
    for study in session.scalars(select(Study).where(Study.calibration_id == cal.id)):
        queue.cancel(session, study_job_ids(session, study.id))
    if cal.status not in ("succeeded",):
        cal.status = "cancelled"
    cal.updated_at = now()
    cal.revision += 1


__all__ = ["STAGES", "advance", "advance_all", "override", "resume", "cancel", "step",
           "path_runs"]

"""Calibrations: the study's workflow chained automatically, with recorded, overridable
decisions (screening -> steepest ascent -> Box-Behnken -> optimum -> confirmation)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response, status
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service import bayes_workflow, queue, workflow
from service.deps import DB, Auth, CurrentSettings, IdempotencyKey, Limit, ReadSession, Skip
from service.edge import Id
from service.models import Calibration, CalibrationDecision, Study
from service.parameters import resolve
from service.studies import run_rows
from service.study_schemas import (
    CalibrationCreate,
    CalibrationPublic,
    CalibrationReport,
    CalibrationsPublic,
    DecidedStage,
    DecisionOverride,
    DecisionPublic,
)
from service.views import earlier_request, fetch

router = APIRouter(tags=["calibrations"])
def _get(session: Session, calibration_id: int) -> Calibration:
    return fetch(session, Calibration, calibration_id, "calibration")


def calibration_public(session: Session, cal: Calibration) -> CalibrationPublic:
    studies: dict[str, int] = {}
    progress: dict[str, Any] = {}
    for stage in ("screening", "steepest_ascent", "box_behnken"):
        study = workflow.active_study(session, cal, stage)
        if study is not None:
            studies[stage] = study.id
            rows = run_rows(session, study)
            progress[stage] = _counts(r.status for r in rows)
    if cal.request.get("method") == "bayes":
        studies, progress = bayes_workflow.progress_of(session, cal)
    conf = workflow.active_confirmation(session, cal)
    if conf is not None:
        bbd = workflow.active_study(session, cal, "box_behnken")
        assert bbd is not None
        progress["confirmation"] = _counts(r.status for r in run_rows(session, bbd, conf.id))
        progress["confirmation"]["confirmation_id"] = conf.id
    decisions = session.scalars(select(CalibrationDecision).where(
        CalibrationDecision.calibration_id == cal.id).order_by(CalibrationDecision.id)).all()
    req = cal.request
    return CalibrationPublic(
        id=cal.id, name=req.get("name", ""), status=cal.status,  # type: ignore[arg-type]
        stage=cal.stage, target=float(req["target"]), preset=req["preset"], error=cal.error,
        studies=studies, decisions=[_decision(d, brief=True) for d in decisions],
        progress=progress, summary=_summary(session, cal), request=req,
        created_at=cal.created_at, updated_at=cal.updated_at,  # type: ignore[arg-type]
    )


def _counts(statuses: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"total": 0}
    for s in statuses:
        out[s] = out.get(s, 0) + 1
        out["total"] += 1
    return out


def _decision(d: CalibrationDecision, brief: bool = False) -> DecisionPublic:
    evidence = {"text": d.evidence.get("text", "")} if brief else d.evidence
    return DecisionPublic(id=d.id, stage=d.stage, source=d.source, value=d.value,
                          evidence=evidence, superseded=d.superseded,
                          created_at=d.created_at)  # type: ignore[arg-type]


def _summary(session: Session, cal: Calibration) -> dict[str, Any]:
    out: dict[str, Any] = {}
    d = workflow.active_decision(session, cal, "bayes")
    if d is not None:
        return bayes_workflow.summary_of(d.value)
    for stage in ("screening", "steepest_ascent", "box_behnken", "optimum", "confirmation"):
        d = workflow.active_decision(session, cal, stage)
        if d is None:
            continue
        v = d.value
        if stage == "screening":
            out["factors"] = v.get("factors")
            out["significant"] = v.get("significant")
        elif stage == "steepest_ascent":
            out["ascent_step"] = v.get("step")
            out["levels"] = v.get("levels")
        elif stage == "box_behnken":
            out["terms"] = v.get("terms")
            out["equation_coded"] = v.get("equation_coded")
        elif stage == "optimum":
            out["optimum"] = v.get("point")
            out["predicted_deg"] = v.get("predicted")
        else:
            out["confirmation"] = {k: v.get(k) for k in (
                "observed_mean", "observed_sd", "n", "pi_low", "pi_high", "predicted",
                "verdict", "relative_error_percent")}
    return out


@router.post("/calibrations", response_model=CalibrationPublic,
             status_code=status.HTTP_201_CREATED, dependencies=Auth,
             responses={200: {"model": CalibrationPublic,
                              "description": "replay of an earlier request (same key)"}})
def create_calibration(body: CalibrationCreate, db: DB, settings: CurrentSettings,
                       response: Response,
                       idempotency_key: IdempotencyKey = None) -> CalibrationPublic:
    """Start the workflow: the screening design is queued at once (or nothing is stored when
    the request is refused); the server moves it on as runs finish."""
    body_hash = queue.request_hash(body.model_dump(mode="json"))
    with db.write_session() as session:
        earlier = earlier_request(session, Calibration, idempotency_key, body_hash)
        if earlier is not None:  # a replay: the first answer again
            response.status_code = status.HTTP_200_OK
            return calibration_public(session, earlier)
        resolve(session, body.parameter_set, body.fixed, field="fixed")
        bayes = body.method == "bayes"
        cal = Calibration(request=body.model_dump(mode="json"), status="running",
                          stage="bayes" if bayes else "screening",
                          idempotency_key=idempotency_key, request_hash=body_hash)
        session.add(cal)
        session.flush()
        if bayes:
            bayes_workflow.start(session, settings, cal, body)  # 422 here writes nothing
        else:
            workflow._screening_study(session, settings, cal, body)  # 422 here writes nothing
        return calibration_public(session, cal)


@router.get("/calibrations", response_model=CalibrationsPublic)
def list_calibrations(session: ReadSession, skip: Skip = 0,
                      limit: Limit = 100) -> CalibrationsPublic:
    """Calibrations, newest first."""
    rows = session.scalars(select(Calibration).order_by(Calibration.id.desc())
                           .offset(skip).limit(limit)).all()
    total = session.scalar(select(func.count()).select_from(Calibration)) or 0
    return CalibrationsPublic(data=[calibration_public(session, c) for c in rows], count=total)


@router.get("/calibrations/{calibration_id}", response_model=CalibrationPublic)
def get_calibration(calibration_id: Id, session: ReadSession) -> CalibrationPublic:
    """Status, stage, the stage studies, every decision (superseded ones flagged), summary."""
    return calibration_public(session, _get(session, calibration_id))


@router.get("/calibrations/{calibration_id}/decisions", response_model=list[DecisionPublic])
def list_calibration_decisions(calibration_id: Id,
                               session: ReadSession) -> list[DecisionPublic]:
    """Every decision with the full evidence it was made on."""
    _get(session, calibration_id)
    rows = session.scalars(select(CalibrationDecision).where(
        CalibrationDecision.calibration_id == calibration_id).order_by(CalibrationDecision.id))
    return [_decision(d) for d in rows]


@router.post("/calibrations/{calibration_id}/decisions/{stage}", response_model=DecisionPublic,
             dependencies=Auth)
def override_calibration_decision(calibration_id: Id, stage: DecidedStage,
                                  body: DecisionOverride,
                                  db: DB, settings: CurrentSettings) -> DecisionPublic:
    """Replace a decision (screening, steepest_ascent, box_behnken, optimum) and continue from
    it; later stages are superseded and redone (identical runs are reused)."""
    with db.write_session() as session:
        cal = _get(session, calibration_id)
        d = workflow.override(session, settings, cal, stage, body.value, body.note)
        return _decision(d)


@router.post("/calibrations/{calibration_id}/continue", response_model=CalibrationPublic,
             dependencies=Auth)
def continue_calibration(calibration_id: Id, db: DB) -> CalibrationPublic:
    """Resume a calibration paused for review (or failed, after its runs were retried)."""
    with db.write_session() as session:
        cal = _get(session, calibration_id)
        workflow.resume(cal)
        return calibration_public(session, cal)


@router.post("/calibrations/{calibration_id}/cancel", response_model=CalibrationPublic,
             dependencies=Auth)
def cancel_calibration(calibration_id: Id, db: DB) -> CalibrationPublic:
    """Stop the calibration and cancel its unfinished runs."""
    with db.write_session() as session:
        cal = _get(session, calibration_id)
        workflow.cancel(session, cal)
        return calibration_public(session, cal)


@router.get("/calibrations/{calibration_id}/report", response_model=CalibrationReport)
def get_calibration_report(calibration_id: Id, session: ReadSession) -> CalibrationReport:
    """The study-form report: screening ANOVA, steepest-ascent table, Box-Behnken table and
    ANOVA (full and reduced), equations, optimum, confirmation; as data and as text."""
    cal = _get(session, calibration_id)
    sections: dict[str, dict[str, Any]] = {}
    texts: list[str] = []
    if cal.request.get("method") == "bayes":
        d = workflow.active_decision(session, cal, "bayes")
        sections["bayes"] = {"decision": None if d is None else _decision(d).model_dump(
            mode="json"), "studies": bayes_workflow.progress_of(session, cal)[0]}
        text = "Bayesian calibration\n====================\n" + (
            "running" if d is None else d.evidence.get("text", ""))
        return CalibrationReport(calibration=calibration_public(session, cal),
                                 sections=sections, text=text)
    titles = {"screening": "1. Plackett-Burman screening",
              "steepest_ascent": "2. Steepest ascent",
              "box_behnken": "3. Box-Behnken response surface",
              "optimum": "4. Optimum for the target", "confirmation": "5. Confirmation runs"}
    for stage, title in titles.items():
        d = workflow.active_decision(session, cal, stage)
        study = workflow.active_study(session, cal, stage) if stage in (
            "screening", "steepest_ascent", "box_behnken") else None
        section: dict[str, Any] = {"decision": None if d is None else _decision(d).model_dump(
            mode="json")}
        parts = [title, "=" * len(title)]
        if study is not None:
            rows = run_rows(session, study)
            section["study_id"] = study.id
            section["runs"] = [r.model_dump() for r in rows]
            if stage != "steepest_ascent" or d is None:  # the path table is in the evidence
                parts.append(_run_sheet(session, study))
        if d is not None:
            ev = d.evidence
            if stage == "box_behnken":
                parts += ["Full quadratic model:", ev.get("full_text", ""),
                          "Model used:", ev.get("reduced_text", "")]
            else:
                parts.append(ev.get("text", ""))
            parts.append(f"Decision ({d.source}): {decision_line(stage, d.value)}")
        sections[stage] = section
        texts.append("\n".join(p for p in parts if p))
    return CalibrationReport(calibration=calibration_public(session, cal), sections=sections,
                             text="\n\n".join(texts))


def _run_sheet(session: Session, study: Study) -> str:
    from service.routers.studies import list_study_runs

    try:
        return list_study_runs(study.id, session).text
    except Exception:  # an unfinished design has no sheet yet
        return ""


def decision_line(stage: str, v: dict[str, Any]) -> str:
    """One line saying what was decided at ``stage``."""
    if stage == "bayes":
        return bayes_workflow.decision_text(v)
    if stage == "screening":
        notes = "; ".join(v.get("notes") or [])
        return "carry on with " + ", ".join(v.get("factors", [])) + (f" ({notes})" if notes
                                                                      else "")
    if stage == "steepest_ascent":
        lv = ", ".join(f"{f['name']} {f['low']:.6g}/{f['high']:.6g}" for f in v.get("levels", []))
        return f"step {v.get('step')} -> next levels {lv}"
    if stage == "box_behnken":
        return "terms " + ", ".join(v.get("terms", [])) + f"; {v.get('equation_coded')}"
    if stage == "optimum":
        pt = ", ".join(f"{k} = {x:.4g}" for k, x in (v.get("point") or {}).items())
        return f"{pt} (predicted {v.get('predicted', float('nan')):.3f})"
    return str(v.get("verdict"))

"""A calibration as the API shows it: its record (stage studies, progress, decisions, summary)
and the study-form report, each stage's part read from the stage table."""

from __future__ import annotations

from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.domain import bayes_workflow
from service.domain.calibration_rows import active_decision, active_study
from service.domain.stages import STAGE_TABLE
from service.domain.study_runs import run_rows, run_sheet
from service.schemas.study import CalibrationPublic, CalibrationReport, DecisionPublic
from service.store.models import Calibration, CalibrationDecision, Study


def decision_public(d: CalibrationDecision, brief: bool = False) -> DecisionPublic:
    evidence = {"text": d.evidence.get("text", "")} if brief else d.evidence
    return DecisionPublic(id=d.id, stage=d.stage, source=d.source, value=d.value,
                          evidence=evidence, superseded=d.superseded,
                          created_at=d.created_at)  # type: ignore[arg-type]


def decision_line(stage: str, value: dict[str, Any]) -> str:
    """One line saying what was decided at ``stage``."""
    if stage == "bayes":
        return bayes_workflow.decision_text(value)
    return STAGE_TABLE[stage].line(value)


def _summary(session: Session, cal: Calibration) -> dict[str, Any]:
    d = active_decision(session, cal, "bayes")
    if d is not None:
        return bayes_workflow.summary_of(d.value)
    out: dict[str, Any] = {}
    for name, stage in STAGE_TABLE.items():
        d = active_decision(session, cal, name)
        if d is not None:
            out.update(stage.summarise(d.value))
    return out


def calibration_public(session: Session, cal: Calibration) -> CalibrationPublic:
    studies: dict[str, int] = {}
    progress: dict[str, Any] = {}
    if cal.request.get("method") == "bayes":
        studies, progress = bayes_workflow.progress_of(session, cal)
    else:
        for name, stage in STAGE_TABLE.items():
            study_id, counts = stage.progress(session, cal)
            if study_id is not None:
                studies[name] = study_id
            if counts is not None:
                progress[name] = counts
    decisions = session.scalars(select(CalibrationDecision).where(
        CalibrationDecision.calibration_id == cal.id).order_by(CalibrationDecision.id)).all()
    req = cal.request
    return CalibrationPublic(
        id=cal.id, name=req.get("name", ""), status=cal.status,  # type: ignore[arg-type]
        stage=cal.stage, target=float(req["target"]), preset=req["preset"], error=cal.error,
        studies=studies, decisions=[decision_public(d, brief=True) for d in decisions],
        progress=progress, summary=_summary(session, cal), request=req,
        created_at=cal.created_at, updated_at=cal.updated_at,  # type: ignore[arg-type]
    )


def _run_sheet_text(session: Session, study: Study) -> str:
    try:
        return run_sheet(session, study)[1]
    except Exception:  # an unfinished design has no sheet yet
        return ""


def _bayes_report(session: Session, cal: Calibration) -> CalibrationReport:
    d = active_decision(session, cal, "bayes")
    sections = {"bayes": {"decision": None if d is None else decision_public(d).model_dump(
        mode="json"), "studies": bayes_workflow.progress_of(session, cal)[0]}}
    text = "Bayesian calibration\n====================\n" + (
        "running" if d is None else d.evidence.get("text", ""))
    return CalibrationReport(calibration=calibration_public(session, cal),
                             sections=sections, text=text)


def calibration_report(session: Session, cal: Calibration) -> CalibrationReport:
    """The study-form report: screening ANOVA, steepest-ascent table, Box-Behnken table and
    ANOVA (full and reduced), equations, optimum, confirmation; as data and as text."""
    if cal.request.get("method") == "bayes":
        return _bayes_report(session, cal)
    sections: dict[str, dict[str, Any]] = {}
    texts: list[str] = []
    for name, stage in STAGE_TABLE.items():
        d = active_decision(session, cal, name)
        study = active_study(session, cal, name) if stage.has_study else None
        section: dict[str, Any] = {"decision": None if d is None else decision_public(d)
                                   .model_dump(mode="json")}
        parts = [stage.title, "=" * len(stage.title)]
        if study is not None:
            section["study_id"] = study.id
            section["runs"] = [r.model_dump() for r in run_rows(session, study)]
            if not stage.sheet_in_evidence or d is None:
                parts.append(_run_sheet_text(session, study))
        if d is not None:
            parts += stage.evidence_text(d.evidence)
            parts.append(f"Decision ({d.source}): {decision_line(name, d.value)}")
        sections[name] = section
        texts.append("\n".join(p for p in parts if p))
    return CalibrationReport(calibration=calibration_public(session, cal), sections=sections,
                             text="\n\n".join(texts))

"""A calibration's current rows: the active (not superseded) study, decision and confirmation
of each stage, read by the workflow, its stages and the reports."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.domain.study_runs import run_rows
from service.domain.views import aggregate_status
from service.store.models import Calibration, CalibrationDecision, Confirmation, Study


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


def need_decision(session: Session, cal: Calibration, stage: str) -> CalibrationDecision:
    d = active_decision(session, cal, stage)
    if d is None:
        raise RuntimeError(f"calibration {cal.id}: no {stage} decision")
    return d


def need_study(session: Session, cal: Calibration, stage: str) -> Study:
    study = active_study(session, cal, stage)
    assert study is not None, f"calibration {cal.id}: no {stage} study"
    return study


def runs_state(session: Session, study: Study, confirmation_id: int | None = None) -> str:
    return aggregate_status(r.status for r in run_rows(session, study, confirmation_id))


def status_counts(statuses: Iterable[str]) -> dict[str, Any]:
    """``{"total": n, status: count, ...}`` of a group of runs."""
    out: dict[str, Any] = {"total": 0}
    for s in statuses:
        out[s] = out.get(s, 0) + 1
        out["total"] += 1
    return out

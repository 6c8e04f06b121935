"""Calibrations: the study's workflow chained automatically, with recorded, overridable
decisions (screening -> steepest ascent -> Box-Behnken -> optimum -> confirmation)."""

from __future__ import annotations

from fastapi import APIRouter, Response, status
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.domain import workflow
from service.domain.reports import calibration_public, calibration_report, decision_public
from service.domain.views import earlier_request, fetch
from service.http.deps import DB, Auth, CurrentSettings, IdempotencyKey, Limit, ReadSession, Skip
from service.http.edge import Id
from service.schemas.study import (
    CalibrationCreate,
    CalibrationPublic,
    CalibrationReport,
    CalibrationsPublic,
    DecidedStage,
    DecisionOverride,
    DecisionPublic,
)
from service.store import queue
from service.store.models import Calibration, CalibrationDecision

router = APIRouter(tags=["calibrations"])


def _get(session: Session, calibration_id: int) -> Calibration:
    return fetch(session, Calibration, calibration_id, "calibration")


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
        cal = workflow.create(session, settings, body, idempotency_key, body_hash)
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
    return [decision_public(d) for d in rows]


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
        return decision_public(d)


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
    return calibration_report(session, _get(session, calibration_id))

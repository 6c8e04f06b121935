"""Calibrations: the study's workflow as a state machine over studies and recorded decisions.

The stages, what each queues and decides, are one table (``service.domain.stages``);
this module moves a calibration through them. :func:`advance` moves one calibration forward as
far as its finished runs allow. It is idempotent and runs inside one ``BEGIN IMMEDIATE``
transaction, so the server's coordinator can call it every second, from any process, across
restarts. Every decision is stored with the evidence it was made on (the ``engine.doe``
record) and may be overridden by a user: later stages are then superseded (their unfinished
jobs cancelled) and redone from the new decision; identical runs are reused from the store,
so nothing is simulated twice. ``method: bayes`` has its own state machine
(``service.domain.bayes_workflow``).
"""

from __future__ import annotations

import logging
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from engine.doe.errors import DoeError
from engine.params import ParameterError
from service.config import Settings
from service.domain import bayes_workflow
from service.domain.calibration_rows import active_confirmation, active_decision
from service.domain.errors import Conflict, InvalidInput
from service.domain.parameters import resolve
from service.domain.stages import DECIDED, STAGE_TABLE, STAGES, Ctx, stage_index
from service.domain.studies import path_runs
from service.domain.study_runs import study_job_ids
from service.schemas.study import CalibrationCreate
from service.store import queue
from service.store.db import Database, is_storage_error
from service.store.models import Calibration, CalibrationDecision, Study, StudyRun, now

log = logging.getLogger("demcal.workflow")


def create(session: Session, settings: Settings, req: CalibrationCreate,
           idempotency_key: str | None = None, request_hash: str = "") -> Calibration:
    """Store a new calibration and queue its first runs (the caller's transaction: a 422 here
    writes nothing)."""
    resolve(session, req.parameter_set, req.fixed, field="fixed")
    bayes = req.method == "bayes"
    cal = Calibration(request=req.model_dump(mode="json"), status="running",
                      stage="bayes" if bayes else STAGES[0],
                      idempotency_key=idempotency_key, request_hash=request_hash)
    session.add(cal)
    session.flush()
    if bayes:
        bayes_workflow.start(session, settings, cal, req)
    else:
        STAGE_TABLE[STAGES[0]].start(Ctx(session, settings, cal, req))
    return cal


def _decide(session: Session, cal: Calibration, stage: str, value: dict[str, Any],
            evidence: dict[str, Any], source: str = "auto") -> CalibrationDecision:
    d = CalibrationDecision(calibration_id=cal.id, stage=stage, source=source, value=value,
                            evidence=evidence)
    session.add(d)
    session.flush()
    return d


def _move(cal: Calibration, req: CalibrationCreate, decided: str) -> None:
    cal.stage = STAGES[stage_index(decided) + 1]
    cal.revision += 1
    cal.updated_at = now()
    if cal.stage == "done":
        cal.status = "succeeded"
    elif decided in req.pause_after:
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
            if req.method == "bayes":  # its own state machine
                return bayes_workflow.step(session, settings, cal, req)
            return _step(Ctx(session, settings, cal, req), stage)
    except (DoeError, ParameterError, InvalidInput, Conflict) as exc:
        _fail(cal, f"{stage}: {exc}")
        return True
    except OperationalError:  # a busy database: the coordinator tries again
        raise
    except Exception as exc:  # a bug must not leave the calibration "running" for ever
        log.exception("calibration %d: %s step failed", cal.id, stage)
        _fail(cal, f"{stage}: internal error: {type(exc).__name__}: {exc}")
        return True


def _step(ctx: Ctx, name: str) -> bool:
    """Queue the stage's runs, or wait for them, or decide and move on."""
    if name == "done":
        return False
    stage = STAGE_TABLE[name]
    if stage.start(ctx):
        ctx.cal.updated_at = now()
        return True
    runs = stage.runs(ctx)
    if runs is not None:
        state, failure = runs
        if state in ("queued", "running"):
            return False
        if state != "succeeded":
            _fail(ctx.cal, failure)
            return True
    value, evidence = stage.decide(ctx)
    _decide(ctx.session, ctx.cal, name, value, evidence)
    _move(ctx.cal, ctx.req, name)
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
    override = STAGE_TABLE[stage].override
    assert override is not None
    new_value, evidence = override(Ctx(session, settings, cal, req), value)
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


__all__ = ["STAGES", "advance", "advance_all", "cancel", "create", "override", "path_runs",
           "resume", "step"]

"""Studies: design requests expanded into runs; analysis, reduction, optimum, confirmation, plots.

Statistics are computed on request from the stored results by ``engine.doe`` (see
``service.domain.analysis``); they are deterministic, so nothing derived is stored.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response, status
from sqlalchemy import func, select

from service.domain.analysis import (
    analysis_record,
    ascent_record,
    fit_of,
    optimum_record,
    screening_of,
    study_plot,
)
from service.domain.confirmations import add_confirmation, confirmation_public
from service.domain.errors import NotFound
from service.domain.studies import cancel_study as cancel_runs
from service.domain.studies import create_study, retry_runs
from service.domain.study_runs import get_study, run_sheet, study_public
from service.domain.views import earlier_request
from service.http.deps import DB, Auth, CurrentSettings, IdempotencyKey, Limit, ReadSession, Skip
from service.http.edge import Id, QueryId
from service.schemas.study import (
    MAX_FACTORS,
    AnalysisPublic,
    ConfirmationCreate,
    ConfirmationPublic,
    ModelChoice,
    OptimumRequest,
    PlotKind,
    ResponseName,
    StudiesPublic,
    StudyCreate,
    StudyPublic,
    StudyRunsPublic,
)
from service.store import queue
from service.store.models import Confirmation, Study

router = APIRouter(tags=["studies"])


@router.post("/studies", response_model=StudyPublic, status_code=status.HTTP_201_CREATED,
             dependencies=Auth, name="create_study",
             responses={200: {"model": StudyPublic,
                              "description": "replay of an earlier request (same key)"}})
def create_study_endpoint(body: StudyCreate, db: DB, settings: CurrentSettings,
                          response: Response,
                          idempotency_key: IdempotencyKey = None) -> StudyPublic:
    """Expand a design request into runs and queue one job per run (all or nothing)."""
    body_hash = queue.request_hash(body.model_dump(mode="json"))
    with db.write_session() as session:
        earlier = earlier_request(session, Study, idempotency_key, body_hash)
        if earlier is not None:  # a replay: the first answer again
            response.status_code = status.HTTP_200_OK
            return study_public(session, earlier)
        study = create_study(session, settings, body, idempotency_key=idempotency_key,
                             request_hash=body_hash)
        return study_public(session, study)


@router.get("/studies", response_model=StudiesPublic)
def list_studies(session: ReadSession, calibration_id: QueryId | None = None, skip: Skip = 0,
                 limit: Limit = 100) -> StudiesPublic:
    """Studies, newest first (``calibration_id``: the stages of one calibration)."""
    q = select(Study)
    cq = select(func.count()).select_from(Study)
    if calibration_id is not None:
        q, cq = (q.where(Study.calibration_id == calibration_id),
                 cq.where(Study.calibration_id == calibration_id))
    rows = session.scalars(q.order_by(Study.id.desc()).offset(skip).limit(limit))
    return StudiesPublic(data=[study_public(session, s) for s in rows],
                         count=session.scalar(cq) or 0)


@router.get("/studies/{study_id}", response_model=StudyPublic, name="get_study")
def get_study_endpoint(study_id: Id, session: ReadSession) -> StudyPublic:
    """A study: design record, run counts by status, overall status."""
    return study_public(session, get_study(session, study_id))


@router.get("/studies/{study_id}/runs", response_model=StudyRunsPublic)
def list_study_runs(study_id: Id, session: ReadSession,
                    response: ResponseName = "angle_deg") -> StudyRunsPublic:
    """The run sheet in run order: coded and natural levels, seed, job status, response."""
    rows, text = run_sheet(session, get_study(session, study_id), response)
    return StudyRunsPublic(data=rows, count=len(rows), text=text)


@router.get("/studies/{study_id}/screening", response_model=AnalysisPublic)
def get_study_screening(study_id: Id, session: ReadSession,
                        alpha: Annotated[float, Query(gt=0, lt=1)] = 0.05,
                        method: Literal["auto", "anova", "lenth"] = "auto",
                        response: ResponseName = "angle_deg") -> AnalysisPublic:
    """Main effects, SS, F and p of a two-level design; the significant factors at ``alpha``."""
    res = screening_of(session, get_study(session, study_id), alpha, method, response)
    return AnalysisPublic(**analysis_record("screening", res))


@router.get("/studies/{study_id}/analysis", response_model=AnalysisPublic)
def get_study_analysis(study_id: Id, session: ReadSession,
                       choice: Annotated[ModelChoice, Query()]) -> AnalysisPublic:
    """Regression and ANOVA (lack of fit, fit statistics, coefficients, equations); with
    ``reduce=backward`` the reduced model, the full one alongside."""
    full, final = fit_of(session, get_study(session, study_id), choice)
    return AnalysisPublic(**analysis_record("model", final, full))


@router.get("/studies/{study_id}/ascent", response_model=AnalysisPublic)
def get_study_ascent(study_id: Id, session: ReadSession,
                     target: Annotated[float, Query(allow_inf_nan=False)] = 39.59,
                     response: ResponseName = "angle_deg") -> AnalysisPublic:
    """The steepest-ascent table and the step nearest ``target`` with the next design's levels."""
    return AnalysisPublic(**ascent_record(session, get_study(session, study_id), target,
                                          response))


@router.get("/studies/{study_id}/optimum", response_model=AnalysisPublic)
def get_study_optimum(study_id: Id, session: ReadSession,
                      req: Annotated[OptimumRequest, Query()]) -> AnalysisPublic:
    """Settings inside the design region predicted to hit ``target`` and the one chosen."""
    return AnalysisPublic(**optimum_record(session, get_study(session, study_id), req))


@router.post("/studies/{study_id}/confirmations", response_model=ConfirmationPublic,
             status_code=status.HTTP_201_CREATED, dependencies=Auth)
def create_confirmation(study_id: Id, body: ConfirmationCreate, db: DB,
                        settings: CurrentSettings) -> ConfirmationPublic:
    """Confirmation runs at a point of the fitted model; the verdict when they finish."""
    with db.write_session() as session:
        study = get_study(session, study_id)
        conf = add_confirmation(session, settings, study, body)
        return confirmation_public(session, study, conf)


@router.get("/studies/{study_id}/confirmations/{confirmation_id}",
            response_model=ConfirmationPublic)
def get_confirmation(study_id: Id, confirmation_id: Id,
                     session: ReadSession) -> ConfirmationPublic:
    """The runs, the prediction interval of their mean, observed mean and sd, verdict."""
    study = get_study(session, study_id)
    conf = session.get(Confirmation, confirmation_id)
    if conf is None or conf.study_id != study_id:
        raise NotFound("confirmation", confirmation_id)
    return confirmation_public(session, study, conf)


@router.get("/studies/{study_id}/plots/{kind}.png", responses={200: {"content":
            {"image/png": {}}}}, response_class=Response)
def get_study_plot(study_id: Id, kind: PlotKind, session: ReadSession,
                   choice: Annotated[ModelChoice, Query()],
                   target: Annotated[float | None, Query(allow_inf_nan=False)] = None,
                   x: Annotated[int, Query(ge=0, le=MAX_FACTORS - 1)] = 0,
                   y: Annotated[int, Query(ge=0, le=MAX_FACTORS - 1)] = 1) -> Response:
    """A plot: pareto, half-normal, predicted-vs-actual, residuals-normal,
    residuals-vs-predicted, residuals-vs-run, contour, surface (factors ``x``, ``y``), path."""
    png = study_plot(session, get_study(session, study_id), kind, choice, target, (x, y))
    return Response(png, media_type="image/png")


@router.post("/studies/{study_id}/cancel", response_model=StudyPublic, dependencies=Auth)
def cancel_study(study_id: Id, db: DB) -> StudyPublic:
    """Cancel the study's unfinished runs."""
    with db.write_session() as session:
        study = get_study(session, study_id)
        cancel_runs(session, study)
        return study_public(session, study)


@router.post("/studies/{study_id}/retry", response_model=StudyPublic, dependencies=Auth)
def retry_study_runs(study_id: Id, db: DB, settings: CurrentSettings) -> StudyPublic:
    """Queue a new job for every failed or cancelled run (same parameters and seed), and for
    a run that succeeded without a measured angle (stored before such runs counted as
    failed)."""
    with db.write_session() as session:
        study = get_study(session, study_id)
        retry_runs(session, settings, study)
        return study_public(session, study)

"""Studies: design requests expanded into runs; analysis, reduction, optimum, confirmation, plots.

Statistics are computed on request from the stored results by ``engine.doe`` (see
``service.analysis``); they are deterministic, so nothing derived is stored.
"""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response, status
from sqlalchemy import func, select

from service import queue
from service.analysis import (
    analysis_record,
    ascent_of,
    confirmation_of,
    fit_of,
    optimum_of,
    plot_png,
    reference_point,
    screening_of,
)
from service.deps import DB, Auth, CurrentSettings, IdempotencyKey, Limit, ReadSession, Skip
from service.edge import Id, QueryId
from service.errors import Conflict, InvalidInput, NotFound
from service.models import Confirmation, Job, Result, Study, StudyRun
from service.studies import (
    PlannedRun,
    add_runs,
    create_study,
    design_with_response,
    factor_names,
    get_study,
    path_plan,
    run_rows,
    study_job_ids,
    study_public,
    validate_point,
)
from service.study_schemas import (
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
from service.views import aggregate_status, earlier_request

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
    study = get_study(session, study_id)
    rows = run_rows(session, study, response=response)
    text = ""
    if all(r.status == "succeeded" for r in rows):
        if study.design_info.get("kind") == "path":
            text = path_plan(study).to_text([float(r.response or 0) for r in rows])
        else:
            text = design_with_response(session, study, response).to_text()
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
    plan, y, choice = ascent_of(session, get_study(session, study_id), target, response)
    return AnalysisPublic(kind="ascent", result={"plan": plan.to_dict(), "responses": y,
                                                 "choice": choice.to_dict()},
                          text=plan.to_text(y) + "\n\n" + choice.to_text())


@router.get("/studies/{study_id}/optimum", response_model=AnalysisPublic)
def get_study_optimum(study_id: Id, session: ReadSession,
                      req: Annotated[OptimumRequest, Query()]) -> AnalysisPublic:
    """Settings inside the design region predicted to hit ``target`` and the one chosen."""
    _, model = fit_of(session, get_study(session, study_id), req)
    ref = reference_point(session, req.reference)
    opt = optimum_of(model, req.target, ref, req.n_samples)
    return AnalysisPublic(kind="optimum", result=opt.to_dict(), text=opt.to_text())


def _confirmation_public(session: ReadSession, study: Study,
                         conf: Confirmation) -> ConfirmationPublic:
    rows = run_rows(session, study, confirmation_id=conf.id)
    angles = [r.angle_deg for r in rows if r.angle_deg is not None]
    state = aggregate_status(r.status for r in rows)
    result, text = None, ""
    if state == "succeeded" and angles:
        choice = ModelChoice(**conf.request["model_choice"])
        _, model = fit_of(session, study, choice)
        c = confirmation_of(model, conf.point, angles, conf.target,
                            alpha=conf.request.get("alpha", 0.05))
        result, text = c.to_dict(), c.to_text()
    return ConfirmationPublic(id=conf.id, study_id=study.id, point=conf.point,
                              target=conf.target, status=state,  # type: ignore[arg-type]
                              jobs=[r.job_id for r in rows], angles_deg=angles, result=result,
                              text=text)


def add_confirmation(session: ReadSession, settings: CurrentSettings, study: Study,
                     body: ConfirmationCreate) -> Confirmation:
    """Queue ``replicates`` runs at the point (default: the optimum for the target)."""
    names = factor_names(study)
    choice = ModelChoice(**body.model_dump(include=set(ModelChoice.model_fields)))
    _, model = fit_of(session, study, choice)  # also: 409 unless every design run succeeded
    if body.point is None:
        if body.target is None:
            raise InvalidInput("point", "give a point or a target to optimise for")
        opt = optimum_of(model, body.target, reference_point(session, body.reference))
        assert opt.natural is not None
        point = {n: float(opt.natural[n]) for n in names}
    else:
        point = validate_point(body.point, names)
    conf = Confirmation(study_id=study.id, point=point, target=body.target,
                        request={"model_choice": choice.model_dump(), "alpha": choice.alpha,
                                 "replicates": body.replicates})
    session.add(conf)
    session.flush()
    fixed = {k: v for k, v in study.base_parameters.items() if k not in names}
    params = {**fixed, **point}
    runs = [PlannedRun(i + 1, {}, dict(point), params) for i in range(body.replicates)]
    req = study.request
    add_runs(session, settings, study, runs, body.seed, force=bool(req.get("force")),
             model=req.get("model"), overrides=req.get("overrides"), confirmation_id=conf.id)
    return conf


@router.post("/studies/{study_id}/confirmations", response_model=ConfirmationPublic,
             status_code=status.HTTP_201_CREATED, dependencies=Auth)
def create_confirmation(study_id: Id, body: ConfirmationCreate, db: DB,
                        settings: CurrentSettings) -> ConfirmationPublic:
    """Confirmation runs at a point of the fitted model; the verdict when they finish."""
    with db.write_session() as session:
        study = get_study(session, study_id)
        conf = add_confirmation(session, settings, study, body)
        return _confirmation_public(session, study, conf)


@router.get("/studies/{study_id}/confirmations/{confirmation_id}",
            response_model=ConfirmationPublic)
def get_confirmation(study_id: Id, confirmation_id: Id,
                     session: ReadSession) -> ConfirmationPublic:
    """The runs, the prediction interval of their mean, observed mean and sd, verdict."""
    study = get_study(session, study_id)
    conf = session.get(Confirmation, confirmation_id)
    if conf is None or conf.study_id != study_id:
        raise NotFound("confirmation", confirmation_id)
    return _confirmation_public(session, study, conf)


@router.get("/studies/{study_id}/plots/{kind}.png", responses={200: {"content":
            {"image/png": {}}}}, response_class=Response)
def get_study_plot(study_id: Id, kind: PlotKind, session: ReadSession,
                   choice: Annotated[ModelChoice, Query()],
                   target: Annotated[float | None, Query(allow_inf_nan=False)] = None,
                   x: Annotated[int, Query(ge=0, le=MAX_FACTORS - 1)] = 0,
                   y: Annotated[int, Query(ge=0, le=MAX_FACTORS - 1)] = 1) -> Response:
    """A plot: pareto, half-normal, predicted-vs-actual, residuals-normal,
    residuals-vs-predicted, residuals-vs-run, contour, surface (factors ``x``, ``y``), path."""
    study = get_study(session, study_id)
    if kind == "path":
        plan, resp, pick = ascent_of(session, study, target or 0.0, choice.response)
        png = plot_png(kind, plan=plan, responses=resp, target=target,
                       chosen=pick.step if target is not None else None)
    elif kind in ("pareto", "half-normal"):
        png = plot_png(kind, screening=screening_of(session, study, choice.alpha,
                                                    response=choice.response))
    else:
        _, model = fit_of(session, study, choice)
        opt = None
        if target is not None and kind in ("contour", "surface"):
            opt = optimum_of(model, target).natural
        png = plot_png(kind, model=model, pair=(x, y), target=target, optimum=opt)
    return Response(png, media_type="image/png")


@router.post("/studies/{study_id}/cancel", response_model=StudyPublic, dependencies=Auth)
def cancel_study(study_id: Id, db: DB) -> StudyPublic:
    """Cancel the study's unfinished runs."""
    with db.write_session() as session:
        study = get_study(session, study_id)
        study.cancelled = True
        queue.cancel(session, study_job_ids(session, study_id))
        return study_public(session, study)


def _unmeasured(session: ReadSession, job: Job) -> bool:
    if job.status != "succeeded" or job.result_id is None:
        return False
    result = session.get(Result, job.result_id)
    return result is not None and result.kind == "stacking_angle" and result.angle_deg is None


@router.post("/studies/{study_id}/retry", response_model=StudyPublic, dependencies=Auth)
def retry_study_runs(study_id: Id, db: DB, settings: CurrentSettings) -> StudyPublic:
    """Queue a new job for every failed or cancelled run (same parameters and seed), and for
    a run that succeeded without a measured angle (stored before such runs counted as
    failed)."""
    from service.submit import submit_stacking

    with db.write_session() as session:
        study = get_study(session, study_id)
        if study.superseded:
            raise Conflict(f"study {study_id} was superseded by a later decision")
        runs = session.scalars(select(StudyRun).where(StudyRun.study_id == study_id))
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
        return study_public(session, study)

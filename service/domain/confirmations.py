"""Confirmation runs: replicates at a point of a study's fitted model and their verdict."""

from __future__ import annotations

from sqlalchemy.orm import Session

from service.config import Settings
from service.domain.analysis import confirmation_of, fit_of, optimum_of, reference_point
from service.domain.errors import InvalidInput
from service.domain.studies import PlannedRun, add_runs
from service.domain.study_runs import factor_names, run_rows, validate_point
from service.domain.views import aggregate_status
from service.schemas.study import ConfirmationCreate, ConfirmationPublic, ModelChoice
from service.store.models import Confirmation, Study


def confirmation_public(session: Session, study: Study,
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


def add_confirmation(session: Session, settings: Settings, study: Study,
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

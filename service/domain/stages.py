"""The calibration's stages, one table: what each stage queues, how its decision is made from
its runs, how a user's decision replaces it, and how it is summarised and reported.

    screening (Plackett-Burman) -> decision: the factors to carry on
    steepest_ascent (path)      -> decision: the step nearest the target, next levels
    box_behnken                 -> decision: the model terms (backward reduction)
    optimum                     -> decision: the point chosen on the target contour
    confirmation (replicates)   -> outcome: prediction interval, verdict, relative error

:data:`STAGE_TABLE` is the only place that knows a stage by name; the state machine
(``service.domain.workflow``) and the reports (``service.domain.reports``) go through it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session

from engine.doe.ascent import AscentPlan, nearest_step, steepest_ascent
from engine.doe.errors import DoeError
from engine.doe.factors import Factor
from engine.params import ParameterError
from service.config import Settings
from service.domain.analysis import (
    ascent_of,
    confirmation_of,
    fit_of,
    optimum_of,
    reference_point,
    screening_of,
)
from service.domain.calibration_rows import (
    active_confirmation,
    active_study,
    need_decision,
    need_study,
    runs_state,
    status_counts,
)
from service.domain.confirmations import add_confirmation
from service.domain.errors import InvalidInput
from service.domain.studies import create_study
from service.domain.study_runs import factor_names, path_plan, run_rows, validate_point
from service.schemas.study import (
    CalibrationCreate,
    ConfirmationCreate,
    FactorIn,
    ModelChoice,
    PathSpec,
    StudyCreate,
)
from service.store.models import Calibration, Study

Record = dict[str, Any]
Decision = tuple[Record, Record]  # (value, evidence)
SEED_STRIDE = 1000  # stage i's runs use seeds seed + i*1000 + run - 1


@dataclass
class Ctx:
    """One calibration being worked on, inside the caller's transaction."""

    session: Session
    settings: Settings | None
    cal: Calibration
    req: CalibrationCreate


@dataclass(frozen=True)
class Stage:
    """One stage of the workflow.

    start      queue the stage's runs unless they are queued; True when it queued them
    runs       (state of the stage's runs, the failure message) or None for a stage without runs
    decide     the automatic decision (value, evidence) once the runs succeeded
    override   a user's decision value checked and completed (None: not overridable)
    summarise  what the calibration's summary shows of a decision value
    line       one line saying what was decided
    progress   (the stage's study id, its run counts) as the calibration record shows them
    """

    title: str
    start: Callable[[Ctx], bool]
    runs: Callable[[Ctx], tuple[str, str] | None]
    decide: Callable[[Ctx], Decision]
    summarise: Callable[[Record], Record]
    line: Callable[[Record], str]
    progress: Callable[[Session, Calibration], tuple[int | None, Record | None]]
    override: Callable[[Ctx, Record], Decision] | None = None
    has_study: bool = False
    evidence_text: Callable[[Record], list[str]] = lambda ev: [ev.get("text", "")]
    sheet_in_evidence: bool = False  # the report shows the run sheet only before a decision


def stage_seed(req: CalibrationCreate, stage: str) -> int:
    return req.seed + stage_index(stage) * SEED_STRIDE


def _common(req: CalibrationCreate, stage: str) -> dict[str, Any]:
    return {"parameter_set": req.parameter_set, "preset": req.preset, "force": req.force,
            "model": req.model, "overrides": req.overrides, "seed": stage_seed(req, stage),
            "target_se_deg": req.target_se_deg, "max_replicates": req.max_replicates,
            "name": f"{req.name or 'calibration'}: {stage}"}


def _model_choice(req: CalibrationCreate, terms: list[str]) -> ModelChoice:
    return ModelChoice(model=",".join(terms) or "mean", reduce="none",
                       alpha=req.box_behnken.alpha)


def _model_terms(ctx: Ctx) -> list[str]:
    return list(need_decision(ctx.session, ctx.cal, "box_behnken").value["terms"])


# -- the stages with a study of their own ----------------------------------------------------
def _study_stage(name: str, make: Callable[[Ctx], StudyCreate]) -> dict[str, Any]:
    """start/runs/progress of a stage that runs one design as a study."""
    def start(ctx: Ctx) -> bool:
        if active_study(ctx.session, ctx.cal, name) is not None:
            return False
        assert ctx.settings is not None
        create_study(ctx.session, ctx.settings, make(ctx), calibration_id=ctx.cal.id,
                     stage=name)
        return True

    def runs(ctx: Ctx) -> tuple[str, str]:
        study = need_study(ctx.session, ctx.cal, name)
        state = runs_state(ctx.session, study)
        return state, (f"{name}: some runs {state}; retry them (POST /v1/studies/{study.id}"
                       "/retry) and continue the calibration")

    def progress(session: Session, cal: Calibration) -> tuple[int | None, Record | None]:
        study = active_study(session, cal, name)
        if study is None:
            return None, None
        return study.id, status_counts(r.status for r in run_rows(session, study))

    return {"start": start, "runs": runs, "progress": progress, "has_study": True}


def _screening_study(ctx: Ctx) -> StudyCreate:
    req = ctx.req
    return StudyCreate(design="plackett-burman", factors=req.screening.factors,
                       n_runs=req.screening.n_runs, replicates=req.screening.replicates,
                       fixed=req.fixed, **_common(req, "screening"))


def _path_study(ctx: Ctx) -> StudyCreate:
    session, cal, req = ctx.session, ctx.cal, ctx.req
    decision = need_decision(session, cal, "screening")
    screening = need_study(session, cal, "screening")
    names = list(decision.value["factors"])
    st = req.ascent
    spec = PathSpec(factors=names, from_study=screening.id, alpha=req.screening.alpha,
                    n_steps=st.n_steps, direction=st.direction, step_sizes=st.step_sizes,
                    start=st.start, base_step=2.0 / (st.n_steps - 1))
    if st.start is None:
        spec.start = _centred_start(session, screening, names, spec)
    fixed = {k: v for k, v in req.fixed.items() if k not in names}
    return StudyCreate(design="steepest-ascent", path=spec, fixed=fixed,
                       **_common(req, "steepest_ascent"))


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


def _bbd_study(ctx: Ctx) -> StudyCreate:
    session, cal, req = ctx.session, ctx.cal, ctx.req
    decision = need_decision(session, cal, "steepest_ascent")
    path = need_study(session, cal, "steepest_ascent")
    levels = [FactorIn(**f) for f in decision.value["levels"]]
    names = {f.name for f in levels}
    held = path_plan(path).fixed
    fixed = {**{k: v for k, v in held.items() if k not in names},
             **{k: v for k, v in req.fixed.items() if k not in names}}
    bb = req.box_behnken
    return StudyCreate(design="box-behnken", factors=levels, center=bb.center,
                       replicates=bb.replicates, fixed=fixed, **_common(req, "box_behnken"))


# -- screening -------------------------------------------------------------------------------
def _screening_decision(ctx: Ctx) -> Decision:
    req = ctx.req
    study = need_study(ctx.session, ctx.cal, "screening")
    res = screening_of(ctx.session, study, alpha=req.screening.alpha)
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


def _screening_override(ctx: Ctx, value: Record) -> Decision:
    names = value.get("factors")
    allowed = [f.name for f in ctx.req.screening.factors]
    if not isinstance(names, list) or not names:
        raise InvalidInput("value.factors", "give a non-empty list of factor names")
    bad = [n for n in names if n not in allowed]
    if bad:
        raise InvalidInput("value.factors", f"{bad[0]!r} is not a screening factor; "
                           f"choose from {', '.join(allowed)}")
    if not 3 <= len(names) <= 7:
        raise InvalidInput("value.factors", "a Box-Behnken design needs 3 to 7 factors")
    return {"factors": list(dict.fromkeys(names)), "notes": ["chosen by the user"]}, {}


def _screening_line(v: Record) -> str:
    notes = "; ".join(v.get("notes") or [])
    return "carry on with " + ", ".join(v.get("factors", [])) + (f" ({notes})" if notes else "")


# -- steepest ascent -------------------------------------------------------------------------
def _ascent_value(plan: AscentPlan, responses: list[float], target: float,
                  step: int | None = None) -> Decision:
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


def _ascent_decision(ctx: Ctx) -> Decision:
    study = need_study(ctx.session, ctx.cal, "steepest_ascent")
    plan, y, _ = ascent_of(ctx.session, study, ctx.req.target)
    return _ascent_value(plan, y, ctx.req.target)


def _ascent_override(ctx: Ctx, value: Record) -> Decision:
    path = need_study(ctx.session, ctx.cal, "steepest_ascent")
    plan, y, _ = ascent_of(ctx.session, path, ctx.req.target)
    if "step" in value:
        s = value["step"]
        if not isinstance(s, int) or not 1 <= s <= len(y):
            raise InvalidInput("value.step", f"a step between 1 and {len(y)}")
        return _ascent_value(plan, y, ctx.req.target, step=s)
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


def _ascent_line(v: Record) -> str:
    lv = ", ".join(f"{f['name']} {f['low']:.6g}/{f['high']:.6g}" for f in v.get("levels", []))
    return f"step {v.get('step')} -> next levels {lv}"


# -- Box-Behnken -----------------------------------------------------------------------------
def _bbd_decision(ctx: Ctx) -> Decision:
    bb = ctx.req.box_behnken
    study = need_study(ctx.session, ctx.cal, "box_behnken")
    choice = ModelChoice(model=bb.model, reduce=bb.reduce, alpha=bb.alpha,
                         hierarchy=bb.hierarchy)
    full, final = fit_of(ctx.session, study, choice)
    terms = [t for t in final.term_names if t != "Intercept"]
    value = {"terms": terms, "equation_coded": final.equation_coded(),
             "equation_natural": final.equation_natural() if final.factors else None}
    evidence = {"full": full.to_dict(), "full_text": full.to_text(), "reduced": final.to_dict(),
                "reduced_text": final.to_text()}
    return value, evidence


def _bbd_override(ctx: Ctx, value: Record) -> Decision:
    terms = value.get("terms")
    if not isinstance(terms, list) or not terms:
        raise InvalidInput("value.terms", "give a non-empty list of terms like A, B, A^2")
    bbd = need_study(ctx.session, ctx.cal, "box_behnken")
    _, model = fit_of(ctx.session, bbd, _model_choice(ctx.req, [str(t) for t in terms]))
    return {"terms": [t for t in model.term_names if t != "Intercept"],
            "equation_coded": model.equation_coded(),
            "equation_natural": model.equation_natural() if model.factors else None}, {
        "reduced": model.to_dict(), "reduced_text": model.to_text()}


def _bbd_line(v: Record) -> str:
    return "terms " + ", ".join(v.get("terms", [])) + f"; {v.get('equation_coded')}"


def _bbd_text(ev: Record) -> list[str]:
    return ["Full quadratic model:", ev.get("full_text", ""), "Model used:",
            ev.get("reduced_text", "")]


# -- optimum (no runs of its own) ------------------------------------------------------------
def _optimum_decision(ctx: Ctx) -> Decision:
    req = ctx.req
    bbd = need_study(ctx.session, ctx.cal, "box_behnken")
    _, model = fit_of(ctx.session, bbd, _model_choice(req, _model_terms(ctx)))
    opt = optimum_of(model, req.target, reference_point(ctx.session, req.optimum.reference),
                     req.optimum.n_samples)
    value = {"point": opt.natural, "coded": opt.coded.tolist(), "predicted": opt.prediction[0],
             "reached": opt.reached}
    record = opt.to_dict()
    record.pop("candidates", None)  # the sampled contour is recomputable; keep the record small
    return value, {"optimum": record, "n_candidates": len(opt.desirability),
                   "text": opt.to_text()}


def _optimum_override(ctx: Ctx, value: Record) -> Decision:
    bbd = need_study(ctx.session, ctx.cal, "box_behnken")
    point = value.get("point")
    if not isinstance(point, dict):
        raise InvalidInput("value.point", "give the point as {factor name: value}")
    pt = validate_point(point, factor_names(bbd))
    _, model = fit_of(ctx.session, bbd, _model_choice(ctx.req, _model_terms(ctx)))
    predicted = float(model.predict_natural(pt)[0])
    return {"point": pt, "predicted": predicted,
            "reached": math.isclose(predicted, ctx.req.target, rel_tol=1e-3)}, {}


def _optimum_line(v: Record) -> str:
    pt = ", ".join(f"{k} = {x:.4g}" for k, x in (v.get("point") or {}).items())
    return f"{pt} (predicted {v.get('predicted', float('nan')):.3f})"


def _no_progress(session: Session, cal: Calibration) -> tuple[int | None, Record | None]:
    return None, None


# -- confirmation ----------------------------------------------------------------------------
def _confirmation_start(ctx: Ctx) -> bool:
    if active_confirmation(ctx.session, ctx.cal) is not None:
        return False
    req = ctx.req
    assert ctx.settings is not None
    bbd = need_study(ctx.session, ctx.cal, "box_behnken")
    choice = _model_choice(req, _model_terms(ctx))
    point = need_decision(ctx.session, ctx.cal, "optimum").value["point"]
    body = ConfirmationCreate(**choice.model_dump(), point=point, target=req.target,
                              replicates=req.confirmation.replicates,
                              seed=stage_seed(req, "confirmation"))
    add_confirmation(ctx.session, ctx.settings, bbd, body)
    return True


def _confirmation_runs(ctx: Ctx) -> tuple[str, str]:
    conf = active_confirmation(ctx.session, ctx.cal)
    assert conf is not None
    bbd = need_study(ctx.session, ctx.cal, "box_behnken")
    state = runs_state(ctx.session, bbd, confirmation_id=conf.id)
    return state, f"confirmation: some runs {state}"


def _confirmation_decision(ctx: Ctx) -> Decision:
    req = ctx.req
    conf = active_confirmation(ctx.session, ctx.cal)
    assert conf is not None
    bbd = need_study(ctx.session, ctx.cal, "box_behnken")
    rows = run_rows(ctx.session, bbd, confirmation_id=conf.id)
    _, model = fit_of(ctx.session, bbd, _model_choice(req, _model_terms(ctx)))
    angles = [float(r.angle_deg) for r in rows if r.angle_deg is not None]
    c = confirmation_of(model, conf.point, angles, req.target, alpha=req.confirmation.alpha)
    return {"confirmation_id": conf.id, **c.to_dict()}, {"text": c.to_text(),
                                                          "angles_deg": angles}


def _confirmation_progress(session: Session,
                           cal: Calibration) -> tuple[int | None, Record | None]:
    conf = active_confirmation(session, cal)
    if conf is None:
        return None, None
    bbd = active_study(session, cal, "box_behnken")
    assert bbd is not None
    counts = status_counts(r.status for r in run_rows(session, bbd, conf.id))
    counts["confirmation_id"] = conf.id
    return None, counts


_CONFIRMATION_KEYS = ("observed_mean", "observed_sd", "n", "pi_low", "pi_high", "predicted",
                      "verdict", "reading", "relative_error_percent")


# -- the table -------------------------------------------------------------------------------
STAGE_TABLE: dict[str, Stage] = {
    "screening": Stage(
        title="1. Plackett-Burman screening", **_study_stage("screening", _screening_study),
        decide=_screening_decision, override=_screening_override, line=_screening_line,
        summarise=lambda v: {"factors": v.get("factors"), "significant": v.get("significant")}),
    "steepest_ascent": Stage(
        title="2. Steepest ascent", **_study_stage("steepest_ascent", _path_study),
        decide=_ascent_decision, override=_ascent_override, line=_ascent_line,
        summarise=lambda v: {"ascent_step": v.get("step"), "levels": v.get("levels")},
        sheet_in_evidence=True),  # the path table is in the decision's evidence
    "box_behnken": Stage(
        title="3. Box-Behnken response surface", **_study_stage("box_behnken", _bbd_study),
        decide=_bbd_decision, override=_bbd_override, line=_bbd_line, evidence_text=_bbd_text,
        summarise=lambda v: {"terms": v.get("terms"),
                             "equation_coded": v.get("equation_coded")}),
    "optimum": Stage(
        title="4. Optimum for the target", start=lambda ctx: False, runs=lambda ctx: None,
        progress=_no_progress, decide=_optimum_decision, override=_optimum_override,
        line=_optimum_line,
        summarise=lambda v: {"optimum": v.get("point"), "predicted_deg": v.get("predicted")}),
    "confirmation": Stage(
        title="5. Confirmation runs", start=_confirmation_start, runs=_confirmation_runs,
        progress=_confirmation_progress, decide=_confirmation_decision,
        line=lambda v: str(v.get("reading") or v.get("verdict")),
        summarise=lambda v: {"confirmation": {k: v.get(k) for k in _CONFIRMATION_KEYS}}),
}

STAGES = (*STAGE_TABLE, "done")
"""The stages in order; a calibration that finished is at ``done``."""
DECIDED = tuple(name for name, stage in STAGE_TABLE.items() if stage.override is not None)
"""The stages whose decision a user may replace."""


def stage_index(stage: str) -> int:
    return STAGES.index(stage)

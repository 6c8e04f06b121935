"""The statistics of stored studies: thin calls into ``engine.doe`` on the stored results.

Nothing statistical is computed here; this module only gathers the responses, calls the
statistics package and returns its records (``to_dict()``) with its text reports (``to_text()``).
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any

from sqlalchemy.orm import Session

from engine.doe.ascent import AscentChoice, AscentPlan, nearest_step
from engine.doe.confirm import Confirmation, confirm
from engine.doe.errors import DoeError
from engine.doe.factors import Factor, as_factors, coded_matrix
from engine.doe.model import FittedModel, fit_model
from engine.doe.optimise import TargetOptimum, optimise_to_target
from engine.doe.reduce import reduce_backward
from engine.doe.screening import ScreeningResult, screening_analysis
from engine.doe.terms import MODEL_ORDERS, model_terms, term_degree
from service.domain.errors import InvalidInput
from service.domain.parameters import get_set
from service.domain.study_runs import design_with_response, path_plan, responses_or_409, run_rows
from service.schemas.study import ModelChoice, OptimumRequest, TableAnalysisRequest
from service.store.models import Study

MAX_MODEL_TERMS = 100
"""Most terms of a fitted model (the cost of a fit and of a backward reduction grows with it)."""
MAX_REDUCTION_COST = 2.5e7
"""Most rows x terms^3 of a backward reduction (it refits the model about terms^2 times): the
study's largest Box-Behnken model, 7 factors quadratic (36 terms), over 500 runs, or 21 terms
over the 2000 rows a table may have; a few seconds of CPU."""
MAX_TERM_DEGREE = 3
"""Highest order of a model term (cubic)."""
MAX_CODED_LEVEL = 1e6
"""A table's factor value may lie at most this many half-ranges from its range's centre."""
MAX_RESPONSE = 1e150
"""Largest response magnitude analysed (its squares and sums stay finite)."""


def screening_of(session: Session, study: Study, alpha: float = 0.05, method: str = "auto",
                 response: str = "angle_deg") -> ScreeningResult:
    """Main-effects screening of a two-level study."""
    return screening_analysis(design_with_response(session, study, response), "angle",
                              alpha=alpha, method=method)


def fit_of(session: Session, study: Study,
           choice: ModelChoice) -> tuple[FittedModel, FittedModel]:
    """(full model, model after the requested reduction) of a study's design."""
    design = design_with_response(session, study, choice.response)
    spec = checked_model(choice.model, len(design.factors), ("query", "model"),
                         rows=design.n_runs, reduce=choice.reduce)
    full = fit_model(design, "angle", spec, alpha=choice.alpha, ss_type=choice.ss_type)
    final = full
    if choice.reduce == "backward":
        final = reduce_backward(full, alpha=choice.alpha, hierarchy=choice.hierarchy)
    return full, final


def checked_model(model: str, k: int, loc: tuple[str, ...] = ("model",), *, rows: int = 0,
                  reduce: str = "none") -> str | list[str]:
    """The model spec of ``model`` for ``k`` factors, refused (422) when it cannot be built or
    would cost too much: more than ``MAX_MODEL_TERMS`` terms, a term above cubic, or a backward
    reduction over ``rows`` runs above ``MAX_REDUCTION_COST``."""
    spec = _model_spec(model)
    field = loc[-1]
    try:
        terms = model_terms(spec, k)
    except DoeError as exc:
        raise InvalidInput(field, exc.message, loc=loc) from None
    if len(terms) > MAX_MODEL_TERMS:
        raise InvalidInput(field, f"the model has {len(terms)} terms with {k} factors, more "
                           f"than the {MAX_MODEL_TERMS} allowed; choose a lower order or fewer "
                           "factors", loc=loc, allowed={"max_terms": MAX_MODEL_TERMS})
    degree = max(term_degree(t) for t in terms)
    if degree > MAX_TERM_DEGREE:
        raise InvalidInput(field, f"a term of order {degree}; at most {MAX_TERM_DEGREE} "
                           "(cubic)", loc=loc, allowed={"max_degree": MAX_TERM_DEGREE})
    cost = rows * len(terms) ** 3
    if reduce == "backward" and cost > MAX_REDUCTION_COST:
        raise InvalidInput("reduce", f"a backward reduction of {len(terms)} terms over {rows} "
                           f"rows costs too much (rows x terms^3 = {cost:.3g}, at most "
                           f"{MAX_REDUCTION_COST:g}); use fewer rows or factors, or a lower "
                           "order", loc=(*loc[:-1], "reduce"),
                           allowed={"max_rows_x_terms_cubed": MAX_REDUCTION_COST})
    return spec


def _model_spec(model: str) -> str | list[str]:
    named = set(MODEL_ORDERS)
    if model.strip().lower() in named:
        return model.strip().lower()
    terms = [t.strip() for t in model.split(",") if t.strip()]
    return terms or "mean"  # every term removed: the mean model


def ascent_of(session: Session, study: Study, target: float,
              response: str = "angle_deg") -> tuple[AscentPlan, list[float], AscentChoice]:
    """The path, its measured responses and the step nearest ``target``."""
    plan = path_plan(study)
    y = responses_or_409(run_rows(session, study, response=response))
    return plan, y, nearest_step(plan, y, target)


def ascent_record(session: Session, study: Study, target: float,
                  response: str = "angle_deg") -> dict[str, Any]:
    """The steepest-ascent table and the step nearest ``target``, as data and as text."""
    plan, y, choice = ascent_of(session, study, target, response)
    return {"kind": "ascent", "result": {"plan": plan.to_dict(), "responses": y,
                                         "choice": choice.to_dict()},
            "text": plan.to_text(y) + "\n\n" + choice.to_text()}


def optimum_record(session: Session, study: Study, req: OptimumRequest) -> dict[str, Any]:
    """The settings of the study's model predicted to hit ``req.target``, the one chosen."""
    _, model = fit_of(session, study, req)
    opt = optimum_of(model, req.target, reference_point(session, req.reference), req.n_samples)
    return {"kind": "optimum", "result": opt.to_dict(), "text": opt.to_text()}


def reference_point(session: Session, ref: str | Mapping[str, float] | None
                    ) -> dict[str, float] | None:
    """A tie-break point: a parameter-set reference or natural values (None: design centre)."""
    if ref is None:
        return None
    if isinstance(ref, str):
        return dict(get_set(session, ref).values)
    return {k: float(v) for k, v in ref.items()}


def optimum_of(model: FittedModel, target: float, reference: Mapping[str, float] | None = None,
               n_samples: int = 400) -> TargetOptimum:
    """The settings inside the design region predicted to hit ``target`` (chosen by rule)."""
    if reference is not None and model.factors is not None:
        reference = {f.name: reference[f.name] for f in model.factors if f.name in reference}
        if len(reference) != model.k:
            reference = None
    return optimise_to_target(model, target, reference=reference, n_samples=n_samples)


def confirmation_of(model: FittedModel, point: Mapping[str, float],
                    observations: list[float], target: float | None,
                    alpha: float = 0.05) -> Confirmation:
    """Prediction interval of the mean of the replicate runs and the verdict."""
    return confirm(model, dict(point), observations, target=target, alpha=alpha)


def analysis_record(kind: str, obj: Any, full: FittedModel | None = None) -> dict[str, Any]:
    """``{"kind", "result", "text", "full", "full_text"}`` for an ``engine.doe`` object."""
    out: dict[str, Any] = {"kind": kind, "result": obj.to_dict(), "text": obj.to_text()}
    if full is not None and full is not obj:
        out["full"], out["full_text"] = full.to_dict(), full.to_text()
    return out


def analyse_table(req: TableAnalysisRequest) -> dict[str, Any]:
    """Stateless analysis of a user's table (factor columns + response), e.g. runs from EDEM."""
    factors = as_factors([Factor(f.name, f.low, f.high) for f in req.factors])
    names = [f.name for f in factors]
    for i, row in enumerate(req.rows):
        for n in [*names, req.response]:
            if n not in row:
                raise InvalidInput(f"rows[{i}]", f"row {i + 1} lacks column {n!r}",
                                   loc=("rows", str(i)))
    values = [[float(r[n]) for n in names] for r in req.rows]
    coded = values if req.coded else coded_matrix(factors, values)
    for i, row_coded in enumerate(coded):
        for n, c in zip(names, row_coded, strict=True):
            if not abs(c) <= MAX_CODED_LEVEL:
                raise InvalidInput(f"rows[{i}].{n}", "lies more than "
                                   f"{MAX_CODED_LEVEL:g} half-ranges from the centre of the "
                                   "factor's range", loc=("rows", str(i), n))
    y = [float(r[req.response]) for r in req.rows]
    for i, v in enumerate(y):
        if not abs(v) <= MAX_RESPONSE:
            raise InvalidInput(f"rows[{i}].{req.response}", f"magnitude above {MAX_RESPONSE:g}",
                               loc=("rows", str(i), req.response))
    out: dict[str, Any] = {}
    try:
        if req.analysis == "screening":
            res = screening_analysis(coded, y, alpha=req.alpha, factor_names=names)
            res.factors = factors
            out["analysis"] = analysis_record("screening", res)
            return out
        spec = checked_model(req.model, len(names), rows=len(y), reduce=req.reduce)
        full = fit_model(coded, y, spec, factors=factors, response=req.response,
                         alpha=req.alpha, ss_type=req.ss_type)
    except DoeError as exc:  # the statistics name their arrays; the request has rows
        if exc.field in ("y", "coded_X", "X", "responses"):
            raise InvalidInput("rows", exc.message, loc=("rows",)) from None
        raise
    final = reduce_backward(full, alpha=req.alpha, hierarchy=req.hierarchy) \
        if req.reduce == "backward" else full
    out["analysis"] = analysis_record("model", final, full)
    if req.target is not None:
        opt = optimum_of(final, req.target, req.reference)
        out["optimum"], out["optimum_text"] = opt.to_dict(), opt.to_text()
    return out


# -- plots -------------------------------------------------------------------------------
def plot_png(kind: str, **kw: Any) -> bytes:
    """A PNG from ``engine.doe.plots`` (headless matplotlib; kinds in ``PLOT_KINDS``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from engine.doe import plots

    fig = plots.plot_figure(kind, **kw)
    try:
        buf = io.BytesIO()
        fig.tight_layout()
        fig.savefig(buf, format="png")
        return buf.getvalue()
    finally:
        plt.close(fig)


def study_plot(session: Session, study: Study, kind: str, choice: ModelChoice,
               target: float | None = None, pair: tuple[int, int] = (0, 1)) -> bytes:
    """A study's plot: the path's, the screening's or the fitted model's (see ``PlotKind``)."""
    if kind == "path":
        plan, resp, pick = ascent_of(session, study, target or 0.0, choice.response)
        return plot_png(kind, plan=plan, responses=resp, target=target,
                        chosen=pick.step if target is not None else None)
    if kind in ("pareto", "half-normal"):
        return plot_png(kind, screening=screening_of(session, study, choice.alpha,
                                                     response=choice.response))
    _, model = fit_of(session, study, choice)
    opt = None
    if target is not None and kind in ("contour", "surface"):
        opt = optimum_of(model, target).natural
    return plot_png(kind, model=model, pair=pair, target=target, optimum=opt)


def plot_kinds() -> tuple[str, ...]:
    from engine.doe.plots import PLOT_KINDS

    return tuple(PLOT_KINDS)

"""Calibration statistics: designs, screening, steepest ascent, response surfaces with a
Design-Expert-grade ANOVA, model reduction, optimisation to a target and confirmation.

Pure functions and JSON-serialisable records; no service, database or numba. Factors are the
engine's public parameter names (``engine.params``) in SI units; models work in coded units
(-1 = low, +1 = high).

Typical workflow (the reference study, ``docs/study.md`` section 4)::

    from engine.doe import *
    pb = plackett_burman(STUDY_SCREENING_FACTORS, n_runs=12, seed=1)   # pb.parameter_sets()
    scr = screening_analysis(pb.with_response("angle", angles), "angle")
    plan = steepest_ascent(scr.significant_factors, start=..., step_sizes=...)
    choice = nearest_step(plan, path_angles, target=39.59)
    bbd = box_behnken(choice.next_factors, center=5, fixed=plan.fixed, seed=2)
    model = reduce_backward(fit_model(bbd_with_angles, "angle", "quadratic"), alpha=0.05)
    opt = optimise_to_target(model, 39.59)
    check = confirm(model, opt.natural, five_angles, target=39.59)
"""

from engine.doe.ascent import AscentChoice, AscentPlan, nearest_step, steepest_ascent
from engine.doe.confirm import Confirmation, confirm
from engine.doe.csvio import read_design_csv, write_design_csv
from engine.doe.designs import (
    DESIGN_KINDS,
    Design,
    box_behnken,
    central_composite,
    fractional_factorial,
    full_factorial,
    latin_hypercube,
    plackett_burman,
)
from engine.doe.errors import DoeError
from engine.doe.factors import Factor
from engine.doe.model import AnovaRow, Coefficient, FitStatistics, FittedModel, fit_model
from engine.doe.optimise import TargetOptimum, desirability_target, optimise_to_target
from engine.doe.reduce import reduce_backward, refit, select_terms
from engine.doe.screening import ScreeningResult, lenth_pse, screening_analysis
from engine.doe.study_data import (
    STUDY_BBD_FACTORS,
    STUDY_SCREENING_FACTORS,
    STUDY_TARGET_ANGLE,
    study_box_behnken,
)

__all__ = [
    "DESIGN_KINDS",
    "STUDY_BBD_FACTORS",
    "STUDY_SCREENING_FACTORS",
    "STUDY_TARGET_ANGLE",
    "AnovaRow",
    "AscentChoice",
    "AscentPlan",
    "Coefficient",
    "Confirmation",
    "Design",
    "DoeError",
    "Factor",
    "FitStatistics",
    "FittedModel",
    "ScreeningResult",
    "TargetOptimum",
    "box_behnken",
    "central_composite",
    "confirm",
    "desirability_target",
    "fit_model",
    "fractional_factorial",
    "full_factorial",
    "latin_hypercube",
    "lenth_pse",
    "nearest_step",
    "optimise_to_target",
    "plackett_burman",
    "read_design_csv",
    "reduce_backward",
    "refit",
    "screening_analysis",
    "select_terms",
    "steepest_ascent",
    "study_box_behnken",
    "write_design_csv",
]

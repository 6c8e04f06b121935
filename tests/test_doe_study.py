"""The reference study's statistics (docs/study.md section 4) reproduced.

Tolerance "to the printed precision": a figure printed with d decimals must lie within half a
unit of its last digit (plus 1e-9 for binary noise), i.e. it rounds to what Design-Expert printed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.doe import (
    Factor,
    box_behnken,
    confirm,
    fit_model,
    nearest_step,
    optimise_to_target,
    reduce_backward,
    steepest_ascent,
    study_box_behnken,
)
from engine.doe.study_data import (
    STUDY_ASCENT_HOLD,
    STUDY_ASCENT_START,
    STUDY_ASCENT_STEP,
    STUDY_BBD_FACTORS,
    STUDY_OPTIMUM,
    STUDY_TARGET_ANGLE,
    STUDY_VERIFICATION_MEAN,
    STUDY_VERIFICATION_SD,
)
from engine.params import STUDY_MEASURED


def printed(value: float, text: str) -> bool:
    """Whether ``value`` agrees with the printed figure ``text`` to its printed precision."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return abs(value - float(text)) <= 0.5 * 10.0**-decimals + 1e-9


@pytest.fixture(scope="module")
def full():
    return fit_model(study_box_behnken(), "angle", "quadratic")


@pytest.fixture(scope="module")
def reduced(full):
    return reduce_backward(full, alpha=0.05, hierarchy=False)


def test_design_matches_the_study_design():
    d = box_behnken(STUDY_BBD_FACTORS, center=5)
    assert d.n_runs == 17
    study = study_box_behnken()
    rows = lambda c: sorted(map(tuple, c.tolist()))  # noqa: E731
    assert rows(d.coded) == rows(study.coded)


def test_full_quadratic_equation(full):
    expected = {
        "Intercept": "40.45",
        "A": "2.28",
        "B": "0.57",
        "C": "0.44",
        "AB": "0.36",
        "AC": "-0.19",
        "BC": "-0.032",
        "A^2": "0.64",
        "B^2": "-0.71",
        "C^2": "-0.46",
    }
    # 2.285 and -0.0325 sit exactly on a rounding boundary; Design-Expert printed the lower.
    for term, text in expected.items():
        assert printed(full.coefficient(term), text), (term, full.coefficient(term))
    # printed with ties to even on the de-noised value, the equation is the study's verbatim
    assert full.equation_coded() == (
        "40.45 + 2.28 A + 0.57 B + 0.44 C + 0.36 AB - 0.19 AC"
        " - 0.032 BC + 0.64 A^2 - 0.71 B^2 - 0.46 C^2"
    )
    # ... whatever the run order (the float noise of 2.285 differs between orders)
    perm = np.random.default_rng(1).permutation(17)
    d = study_box_behnken()
    shuffled = fit_model(d.coded[perm], d.responses["angle"][perm], "quadratic")
    assert shuffled.equation_coded() == full.equation_coded()


def test_full_quadratic_anova(full):
    assert printed(full.model_row.ss, "51.15") and full.model_row.df == 9
    assert printed(full.residual_row.ss, "1.86") and full.residual_row.df == 7
    lof, pe = full.lack_of_fit, full.pure_error
    assert lof is not None and pe is not None
    assert printed(lof.ss, "1.10") and lof.df == 3
    assert printed(lof.f, "1.92") and printed(lof.p, "0.2676")
    assert printed(pe.ss, "0.76") and pe.df == 4
    assert printed(full.total_row.ss, "53.01") and full.total_row.df == 16
    assert printed(full.statistics.r2, "0.9648")
    assert printed(full.statistics.adj_r2, "0.9196")
    table = {
        "A": ("41.77", "156.81", None),
        "B": ("2.58", "9.67", "0.0171"),
        "C": ("1.55", "5.81", "0.0467"),
        "AB": ("0.53", "1.97", "0.2029"),
        "AC": ("0.14", "0.53", "0.4911"),
        "BC": ("0.0042", "0.016", "0.9033"),
        "A^2": ("1.73", "6.49", "0.0382"),
        "B^2": ("2.12", "7.95", "0.0258"),
        "C^2": ("0.91", "3.41", "0.1074"),
    }
    for term, (ss, f, p) in table.items():
        row = full.term_row(term)
        assert row.df == 1
        assert printed(row.ss, ss), (term, row.ss)
        assert printed(row.f, f), (term, row.f)
        if p is None:
            assert row.p < 1e-4  # printed "< 0.0001"
        else:
            assert printed(row.p, p), (term, row.p)
    # the table is internally consistent: SS add up, MS = SS/df
    assert math.isclose(full.model_row.ss + full.residual_row.ss, full.total_row.ss)
    assert math.isclose(lof.ss + pe.ss, full.residual_row.ss)


def test_text_report_prints_the_study_figures(full):
    text = full.to_text()
    for figure in (
        "51.15",
        "41.77",
        "156.81",
        "< 0.0001",
        "0.2676",
        "0.9648",
        "0.9196",
        "0.9033",
        "not significant",
    ):
        assert figure in text


def test_backward_elimination_reproduces_the_reduced_model(full, reduced):
    assert reduced.term_names == ["Intercept", "A", "B", "C", "A^2", "B^2"]
    assert [h["term"] for h in reduced.history] == ["BC", "AC", "AB", "C^2"]
    expected = {
        "Intercept": "40.25",
        "A": "2.28",
        "B": "0.57",
        "C": "0.44",
        "A^2": "0.62",
        "B^2": "-0.73",
    }
    for term, text in expected.items():
        assert printed(reduced.coefficient(term), text), term
    assert reduced.equation_coded() == "40.25 + 2.28 A + 0.57 B + 0.44 C + 0.62 A^2 - 0.73 B^2"
    # every kept term is significant at 0.05 and the last removed one (C^2) was not
    assert all(r.p < 0.05 for r in reduced.term_rows)
    assert 0.05 < reduced.history[-1]["p"] < 0.10


def test_reduction_rule_hierarchy_and_alpha(full, reduced):
    # with hierarchy the same model results (no interaction survives to protect a parent)
    hier = reduce_backward(full, alpha=0.05, hierarchy=True)
    assert hier.term_names == reduced.term_names
    # at alpha 0.10 C^2 (p = 0.088 after the interactions go) would stay: 0.05 is the rule
    loose = reduce_backward(full, alpha=0.10)
    assert "C^2" in loose.term_names


def test_natural_equation_predicts_like_the_coded_one(reduced):
    rng = np.random.default_rng(3)
    coded = rng.uniform(-1, 1, size=(20, 3))
    natural = [reduced.to_natural(c[None])[0] for c in coded]
    coefs = reduced.natural_coefficients()
    for c, nat in zip(coded, natural, strict=True):
        x = [nat[f.name] for f in STUDY_BBD_FACTORS]
        by_hand = sum(v * np.prod([x[j] ** e for j, e in enumerate(t)]) for t, v in coefs.items())
        assert by_hand == pytest.approx(reduced.predict(c[None])[0], abs=1e-9)


def test_optimum_for_the_target(reduced, full):
    for model in (reduced, full):
        opt = optimise_to_target(model, STUDY_TARGET_ANGLE)
        assert opt.reached
        assert abs(opt.prediction[0] - STUDY_TARGET_ANGLE) <= 0.01
        assert np.all(np.abs(opt.coded) <= 1.0 + 1e-12)
        # every sampled candidate is on the contour and inside the region
        assert np.all(np.abs(opt.predicted[:, 0] - STUDY_TARGET_ANGLE) <= 0.01)
        assert np.all(np.abs(opt.candidates_coded) <= 1.0 + 1e-12)
        assert len(opt.candidates_coded) > 50
        # the chosen one is the candidate nearest the centre, and no point of the region on
        # the target contour is nearer: an independent search on a 0.025-coded grid (the
        # contour passes within half a grid diagonal, 0.022, of some grid point)
        assert opt.distance[opt.chosen] == pytest.approx(opt.distance.min())
        axis = np.linspace(-1, 1, 81)
        grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
        pred = model.predict(grid)
        on = np.abs(pred - STUDY_TARGET_ANGLE) < 0.05
        nearest_grid = float(np.linalg.norm(grid[on], axis=1).min())
        assert opt.distance[opt.chosen] <= nearest_grid + 0.025
    # the study's own optimum lies (near) the contour: the reduced model predicts 39.61 there
    assert reduced.predict_natural(STUDY_OPTIMUM)[0] == pytest.approx(39.61, abs=0.01)


def test_optimum_tie_break_towards_the_measured_values(reduced):
    opt = optimise_to_target(reduced, STUDY_TARGET_ANGLE, reference=STUDY_MEASURED)
    assert abs(opt.prediction[0] - STUDY_TARGET_ANGLE) <= 0.01
    # measured mu_r 0.53 and e 0.32 lie outside the box: the nearest contour point hits its faces
    assert opt.natural["nut-nut.rolling_friction"] == pytest.approx(0.5, abs=1e-6)
    assert opt.natural["nut-steel.restitution"] == pytest.approx(0.40, abs=1e-6)
    centre = optimise_to_target(reduced, STUDY_TARGET_ANGLE)
    ref = reduced.to_coded(STUDY_MEASURED)[0]
    assert np.linalg.norm(opt.coded - ref) < np.linalg.norm(centre.coded - ref)


def test_confirmation_of_the_study_verification(reduced):
    # five angles with the study's verification mean 41.12 and sd 1.79
    z = np.array([-1.2, -0.5, 0.0, 0.5, 1.2])
    obs = STUDY_VERIFICATION_MEAN + STUDY_VERIFICATION_SD * z / z.std(ddof=1)
    check = confirm(reduced, STUDY_OPTIMUM, obs, target=STUDY_TARGET_ANGLE)
    assert check.observed_mean == pytest.approx(41.12)
    assert check.observed_sd == pytest.approx(1.79)
    assert round(check.relative_error_percent, 2) == 3.86  # the study's 3.86 %
    # the verification mean lies above the 95 % PI of the mean of 5 runs: failure to confirm
    assert not check.passed and check.verdict == "failure to confirm"
    assert check.pi_low < check.predicted < check.pi_high < 41.12
    # the interval is t * s * sqrt(1/5 + h0) by hand
    h0 = reduced.leverage_at(STUDY_OPTIMUM)[0]
    from scipy import stats

    half = stats.t.ppf(0.975, 11) * math.sqrt(reduced.mse) * math.sqrt(1 / 5 + h0)
    assert check.pi_high - check.predicted == pytest.approx(half, rel=1e-12)
    # the reading names both checks: the model's interval and the distance to the target, with
    # the runs' own interval 41.12 +- 2.776 * 1.79 / sqrt(5) = [38.90, 43.34], which covers 39.59
    text = check.reading
    assert text.startswith("failure to confirm: the mean of 5 run(s), 41.12, lies outside")
    assert "+1.53 from the target 39.59 (3.86 %)" in text
    assert "[38.90, 43.34] covers it" in text
    assert check.to_dict()["reading"] == text


def test_steepest_ascent_path_and_next_design():
    names = list(STUDY_ASCENT_START)
    plan = steepest_ascent(
        names, start=STUDY_ASCENT_START, step_sizes=STUDY_ASCENT_STEP, fixed=STUDY_ASCENT_HOLD
    )
    col = lambda n: [p[n] for p in plan.points]  # noqa: E731
    assert col("nut-nut.static_friction") == [0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
    assert col("nut-nut.rolling_friction") == [0.3, 0.4, 0.5, 0.6, 0.7, 0.8]
    assert col("nut-steel.restitution") == [0.40, 0.46, 0.52, 0.58, 0.64, 0.70]
    sets = plan.parameter_sets()
    assert len(sets) == 6 and all(s["nut.shear_modulus"] == 7.5e6 for s in sets)
    assert sets[1]["nut-nut.static_friction"] == 0.5
    assert sets[1]["nut-steel.rolling_friction"] == 0.5
    # hypothetical path angles whose step 2 is nearest the target 39.59
    choice = nearest_step(plan, [37.1, 39.9, 41.6, 42.8, 43.9, 44.5], STUDY_TARGET_ANGLE)
    assert choice.step == 2 and not choice.at_end
    assert choice.relative_errors_percent[1] == pytest.approx(abs(39.9 - 39.59) / 39.59 * 100)
    levels = [(f.name, f.low, choice.centre[f.name], f.high) for f in choice.next_factors]
    assert levels == [
        ("nut-nut.static_friction", 0.4, 0.5, 0.6),
        ("nut-nut.rolling_friction", 0.3, 0.4, 0.5),
        ("nut-steel.restitution", 0.40, 0.46, 0.52),
    ]
    # the proposed factors build the study's Box-Behnken design
    bbd = box_behnken(choice.next_factors, center=5, fixed=choice.fixed, seed=7)
    assert bbd.n_runs == 17
    assert [f.to_dict() for f in bbd.factors] == [f.to_dict() for f in STUDY_BBD_FACTORS]
    assert all(s["nut-nut.restitution"] == 0.35 for s in bbd.parameter_sets())


def test_path_from_a_screening_holds_the_rest_at_mid_values():
    from engine.doe import plackett_burman, screening_analysis
    from engine.doe.study_data import STUDY_SCREENING_FACTORS

    d = plackett_burman(STUDY_SCREENING_FACTORS, 12, seed=3)
    c = d.coded
    # residual carried by the dummy columns (orthogonal to every factor: exact coefficients)
    y = 40 + 2.5 * c[:, 3] + 1.5 * c[:, 4] + 0.9 * c[:, 5] + 0.05 * (d.dummy @ [1.0, -1.0, 0.5])
    res = screening_analysis(d, y)
    assert res.significant == list(STUDY_ASCENT_START)
    plan = steepest_ascent(model=res, start=STUDY_ASCENT_START, step_sizes=STUDY_ASCENT_STEP)
    assert plan.factor_names == list(STUDY_ASCENT_START)
    # the non-significant screening factors sit at their mid values: the study's hold values
    for name, value in STUDY_ASCENT_HOLD.items():
        assert plan.fixed[name] == pytest.approx(value, rel=1e-12)
    # from the screening model itself: X4 has the largest effect and moves one coded unit
    auto = steepest_ascent(model=res, n_steps=3)
    assert auto.base_factor == "nut-nut.static_friction"
    assert auto.step["nut-nut.static_friction"] == pytest.approx(0.25)  # half-range 0.25
    assert auto.step["nut-nut.rolling_friction"] == pytest.approx(0.25 * 1.5 / 2.5)


def test_path_from_the_largest_effect():
    # Montgomery example 11.1 style: b1 = 0.775, b2 = 0.325; base step 1 coded unit of x1
    factors = [
        Factor("nut-nut.static_friction", 0.4, 0.6),
        Factor("nut-nut.rolling_friction", 0.3, 0.5),
    ]
    coefs = {"nut-nut.static_friction": 0.775, "nut-nut.rolling_friction": 0.325}
    plan = steepest_ascent(factors, coefs, n_steps=4)
    assert plan.base_factor == "nut-nut.static_friction"
    assert plan.coded_step["nut-nut.rolling_friction"] == pytest.approx(0.325 / 0.775)
    assert plan.step["nut-nut.static_friction"] == pytest.approx(0.1)
    assert plan.step["nut-nut.rolling_friction"] == pytest.approx(0.1 * 0.325 / 0.775)
    assert plan.points[0] == {"nut-nut.static_friction": 0.5, "nut-nut.rolling_friction": 0.4}
    down = steepest_ascent(factors, coefs, n_steps=3, direction="descent")
    assert down.points[1]["nut-nut.static_friction"] == pytest.approx(0.4)


def test_next_design_at_the_end_of_a_path_with_a_falling_factor():
    # a path factor that decreases along the path, with the last step nearest the target: the
    # missing neighbour lies one step further the same way, so low < centre < high
    plan = steepest_ascent(
        ["nut-nut.rolling_friction", "nut-nut.restitution"],
        start={"nut-nut.rolling_friction": 0.3, "nut-nut.restitution": 0.38},
        step_sizes={"nut-nut.rolling_friction": 0.1, "nut-nut.restitution": -0.02},
    )
    choice = nearest_step(plan, [50.0, 48.0, 46.0, 44.0, 42.0, 40.0], 39.59)
    assert choice.step == 6 and choice.at_end
    levels = {f.name: (f.low, choice.centre[f.name], f.high) for f in choice.next_factors}
    assert levels["nut-nut.rolling_friction"] == pytest.approx((0.7, 0.8, 0.9))
    assert levels["nut-nut.restitution"] == pytest.approx((0.26, 0.28, 0.30))

"""Regression, ANOVA, screening, reduction, optimisation and confirmation against independent
computations: statsmodels (OLS), explicit leave-one-out refits and hand-written sums."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

sm = pytest.importorskip("statsmodels.api")
from statsmodels.stats.outliers_influence import (  # noqa: E402
    OLSInfluence,
    variance_inflation_factor,
)

from engine.doe import (  # noqa: E402
    DoeError,
    Factor,
    confirm,
    desirability_target,
    fit_model,
    lenth_pse,
    optimise_to_target,
    plackett_burman,
    reduce_backward,
    screening_analysis,
    select_terms,
)
from engine.doe.terms import model_matrix, model_terms, parse_term, term_name  # noqa: E402

REL = 1e-9  # both sides are double-precision least squares on well-conditioned data


@pytest.fixture(scope="module")
def random_case():
    """A 3-factor quadratic on a random (non-orthogonal) design with noise."""
    rng = np.random.default_rng(42)
    coded = rng.uniform(-1, 1, size=(30, 3))
    x = model_matrix(coded, model_terms("quadratic", 3))
    beta = rng.normal(0, 2, x.shape[1])
    y = x @ beta + rng.normal(0, 0.5, 30)
    model = fit_model(coded, y, "quadratic")
    ols = sm.OLS(y, x).fit()
    return coded, y, x, model, ols


def test_coefficients_and_standard_errors_match_statsmodels(random_case):
    _, _, _, model, ols = random_case
    assert np.allclose(model.beta, ols.params, rtol=REL, atol=1e-12)
    se = np.array([c.se for c in model.coefficients])
    assert np.allclose(se, ols.bse, rtol=1e-8)
    ci = ols.conf_int(0.05)
    assert np.allclose([c.ci_low for c in model.coefficients], ci[:, 0], rtol=1e-8)
    assert np.allclose([c.ci_high for c in model.coefficients], ci[:, 1], rtol=1e-8)
    assert np.allclose([c.p for c in model.coefficients], ols.pvalues, rtol=1e-6, atol=1e-14)


def test_sums_of_squares_and_fit_statistics_match_statsmodels(random_case):
    coded, y, x, model, ols = random_case
    assert model.sse == pytest.approx(ols.ssr, rel=REL)
    assert model.model_row.ss == pytest.approx(ols.ess, rel=REL)
    assert model.model_row.f == pytest.approx(ols.fvalue, rel=1e-8)
    assert model.model_row.p == pytest.approx(ols.f_pvalue, rel=1e-6)
    assert model.statistics.r2 == pytest.approx(ols.rsquared, rel=REL)
    assert model.statistics.adj_r2 == pytest.approx(ols.rsquared_adj, rel=REL)
    assert model.mse == pytest.approx(ols.mse_resid, rel=REL)
    # partial (Type III) SS = extra SS of dropping the term, from two statsmodels fits
    for j in range(1, x.shape[1]):
        reduced = sm.OLS(y, np.delete(x, j, axis=1)).fit()
        assert model.term_rows[j - 1].ss == pytest.approx(reduced.ssr - ols.ssr, rel=1e-8)
        assert model.term_rows[j - 1].f == pytest.approx(ols.tvalues[j] ** 2, rel=1e-8)


def test_sequential_sums_of_squares_add_up_to_the_model(random_case):
    coded, y, x, _, _ = random_case
    seq = fit_model(coded, y, "quadratic", ss_type="sequential")
    prev = sm.OLS(y, x[:, :1]).fit().ssr
    for j in range(1, x.shape[1]):
        cur = sm.OLS(y, x[:, : j + 1]).fit().ssr
        assert seq.term_rows[j - 1].ss == pytest.approx(prev - cur, rel=1e-8)
        prev = cur
    assert sum(r.ss for r in seq.term_rows) == pytest.approx(seq.model_row.ss, rel=1e-10)


def test_prediction_interval_n1_and_mean_interval_match_statsmodels(random_case):
    _, _, _, model, ols = random_case
    x0c = np.array([[0.2, -0.4, 0.7], [-1.0, 1.0, 0.0]])
    x0 = model_matrix(x0c, model.terms)
    frame = ols.get_prediction(x0).summary_frame(alpha=0.05)
    y0, lo, hi = model.interval(x0c, n_runs=1)
    assert np.allclose(y0, frame["mean"], rtol=REL)
    assert np.allclose(lo, frame["obs_ci_lower"], rtol=1e-9)
    assert np.allclose(hi, frame["obs_ci_upper"], rtol=1e-9)
    _, mlo, mhi = model.interval(x0c, n_runs=None)
    assert np.allclose(mlo, frame["mean_ci_lower"], rtol=1e-9)
    assert np.allclose(mhi, frame["mean_ci_upper"], rtol=1e-9)
    one = confirm(model, x0c[0], [float(y0[0]) + 0.1])
    assert (one.pi_low, one.pi_high) == pytest.approx((lo[0], hi[0]), rel=1e-12)


def test_vif_press_and_residuals_match_independent_computations(random_case):
    coded, y, x, model, ols = random_case
    vif = [variance_inflation_factor(x, j) for j in range(1, x.shape[1])]
    assert np.allclose([c.vif for c in model.coefficients[1:]], vif, rtol=1e-8)
    # PRESS from explicit leave-one-out refits
    press = 0.0
    for i in range(len(y)):
        keep = np.arange(len(y)) != i
        b = np.linalg.lstsq(x[keep], y[keep], rcond=None)[0]
        press += (y[i] - x[i] @ b) ** 2
    assert model.statistics.press == pytest.approx(press, rel=1e-9)
    assert model.statistics.pred_r2 == pytest.approx(1 - press / model.ss_total, rel=1e-9)
    infl = OLSInfluence(ols)
    assert np.allclose(
        model.externally_studentized_residuals, infl.resid_studentized_external, rtol=1e-8
    )
    assert np.allclose(model.studentized_residuals, infl.resid_studentized_internal, rtol=1e-8)
    # adequate precision: range of predictions over sqrt(p * MSE / n) (Design-Expert)
    p, n = x.shape[1], len(y)
    adeq = (ols.fittedvalues.max() - ols.fittedvalues.min()) / math.sqrt(p * ols.mse_resid / n)
    assert model.statistics.adeq_precision == pytest.approx(adeq, rel=1e-9)
    assert model.statistics.cv_percent == pytest.approx(
        100 * math.sqrt(ols.mse_resid) / y.mean(), rel=1e-9
    )


def test_lack_of_fit_by_hand():
    # a 3^2 factorial, the corner points run twice and the centre four times; linear model
    levels = [-1.0, 0.0, 1.0]
    rows, ys = [], []
    rng = np.random.default_rng(7)
    for a in levels:
        for b in levels:
            reps = 4 if a == b == 0 else (2 if a and b else 1)
            for _ in range(reps):
                rows.append((a, b))
                ys.append(10 + 2 * a - b + 1.5 * a * a + rng.normal(0, 0.3))
    coded, y = np.array(rows), np.array(ys)
    model = fit_model(coded, y, "linear")
    # by hand: pure error from the replicate groups, lack of fit the rest of the residual
    groups: dict[tuple, list[float]] = {}
    for r, v in zip(rows, ys, strict=True):
        groups.setdefault(r, []).append(v)
    ss_pe = sum(sum((v - sum(g) / len(g)) ** 2 for v in g) for g in groups.values())
    df_pe = sum(len(g) - 1 for g in groups.values())
    x = np.column_stack([np.ones(len(y)), coded])
    b = np.linalg.solve(x.T @ x, x.T @ y)
    sse = float(((y - x @ b) ** 2).sum())
    df_e = len(y) - 3
    df_lof = df_e - df_pe
    # 4 corners run twice (4 df) + centre four times (3 df); 9 distinct points - 3 parameters
    assert (df_pe, df_lof) == (7, 6)
    f = ((sse - ss_pe) / df_lof) / (ss_pe / df_pe)
    assert model.pure_error.df == df_pe and model.lack_of_fit.df == df_lof
    assert model.pure_error.ss == pytest.approx(ss_pe, rel=1e-12)
    assert model.lack_of_fit.ss == pytest.approx(sse - ss_pe, rel=1e-10)
    assert model.lack_of_fit.f == pytest.approx(f, rel=1e-10)
    assert model.lack_of_fit.p == pytest.approx(stats.f.sf(f, df_lof, df_pe), rel=1e-10)
    # the curvature the linear model misses is detected
    assert model.lack_of_fit.p < 0.01


def test_terms_parse_and_print():
    assert parse_term("A^2B", 3) == (2, 1, 0)
    assert parse_term("a*b", 3) == (1, 1, 0)
    assert parse_term("C2", 3) == (0, 0, 2)
    assert term_name((1, 0, 2)) == "AC^2"
    assert [term_name(t) for t in model_terms("2fi", 3)] == [
        "Intercept",
        "A",
        "B",
        "C",
        "AB",
        "AC",
        "BC",
    ]
    with pytest.raises(DoeError, match="not a factor letter"):
        parse_term("AD", 3)
    with pytest.raises(DoeError, match="unknown model"):
        model_terms("quadratik", 3)


def test_aliased_or_bad_models_fail_clearly():
    from engine.doe import box_behnken

    d = box_behnken(
        [
            Factor("nut.poisson_ratio", 0.2, 0.4),
            Factor("nut-nut.restitution", 0.3, 0.5),
            Factor("nut-steel.restitution", 0.3, 0.5),
        ],
        center=3,
    )
    y = np.arange(d.n_runs, dtype=float)
    with pytest.raises(DoeError, match="aliased"):
        fit_model(d, y, ["A", "B", "C", "A^3"])  # A^3 = A on three levels
    with pytest.raises(DoeError, match="cannot be estimated"):
        fit_model(d, y, "cubic")  # 20 terms, 15 runs
    with pytest.raises(DoeError, match="responses"):
        fit_model(d.coded, y[:-1])
    with pytest.raises(DoeError, match="finite"):
        fit_model(d.coded, np.where(y > 3, np.nan, y))


def test_screening_effects_and_significance():
    from engine.doe.study_data import STUDY_SCREENING_FACTORS

    d = plackett_burman(STUDY_SCREENING_FACTORS, n_runs=12, seed=1)
    rng = np.random.default_rng(11)
    c = d.coded
    # the study's pattern: X4, X5 strong, X6 moderate, the rest nothing
    y = 40 + 3.0 * c[:, 3] + 1.5 * c[:, 4] + 0.8 * c[:, 5] + rng.normal(0, 0.2, 12)
    res = screening_analysis(d, y, alpha=0.05)
    assert res.df_resid == 3  # 12 runs - 1 - 8 factors: the three dummy columns
    # the effect is the difference of the means at +1 and -1
    for j in range(8):
        diff = y[c[:, j] > 0].mean() - y[c[:, j] < 0].mean()
        assert res.effects[j] == pytest.approx(diff, rel=1e-10)
        assert res.ss[j] == pytest.approx(12 * diff**2 / 4, rel=1e-10)
    assert res.significant[:3] == [
        "nut-nut.static_friction",
        "nut-nut.rolling_friction",
        "nut-steel.restitution",
    ]
    # residual SS = SS of the dummy columns (orthogonal design)
    dummy_ss = sum(
        12 * (y[d.dummy[:, j] > 0].mean() - y[d.dummy[:, j] < 0].mean()) ** 2 / 4 for j in range(3)
    )
    assert res.ss_resid == pytest.approx(dummy_ss, rel=1e-9)
    rec = res.to_dict()
    assert rec["significant"][0] == "nut-nut.static_friction"
    assert "significant" in res.to_text()
    # saturated: 11 factors on 12 runs -> Lenth's method
    lenth = screening_analysis(np.column_stack([c, d.dummy]), y)
    assert lenth.method == "lenth" and lenth.df_resid == 0
    assert lenth.lenth_pse == pytest.approx(lenth_pse(lenth.effects))
    # Lenth's PSE by hand: median |c| = 0.7, s0 = 1.05, trim |c| >= 2.625 (8 and 10),
    # median of the remaining nine = 0.6, PSE = 1.5 * 0.6 = 0.9
    hand = [10, -8, 1.0, -0.5, 0.8, 0.3, -1.2, 0.6, 0.4, -0.7, 0.2]
    assert lenth_pse(hand) == pytest.approx(0.9)
    assert lenth.p[3] < 0.05


def test_backward_elimination_hierarchy_matters():
    # y depends on AB only: without hierarchy A and B go, with it they stay under AB
    rng = np.random.default_rng(5)
    levels = np.array([[a, b] for a in (-1, 0, 1) for b in (-1, 0, 1)] * 2, dtype=float)
    y = 5 + 2.0 * levels[:, 0] * levels[:, 1] + rng.normal(0, 0.1, len(levels))
    full = fit_model(levels, y, "2fi")
    free = reduce_backward(full, alpha=0.05, hierarchy=False)
    kept = reduce_backward(full, alpha=0.05, hierarchy=True)
    assert free.term_names == ["Intercept", "AB"]
    assert kept.term_names == ["Intercept", "A", "B", "AB"]
    manual = select_terms(full, ["AB"], hierarchy=True)
    assert manual.term_names == ["Intercept", "A", "B", "AB"]
    assert select_terms(full, ["AB"]).term_names == ["Intercept", "AB"]


def test_desirability_and_two_responses():
    assert desirability_target([38, 39, 40, 41, 42], 38, 40, 42).tolist() == [0, 0.5, 1, 0.5, 0]
    rng = np.random.default_rng(2)
    coded = np.array([[a, b] for a in (-1, 0, 1) for b in (-1, 0, 1)], dtype=float)
    y1 = 10 + 2 * coded[:, 0] + coded[:, 1] + rng.normal(0, 0.01, 9)
    y2 = 5 - coded[:, 0] + 2 * coded[:, 1] + rng.normal(0, 0.01, 9)
    f = [Factor("nut-nut.static_friction", 0.4, 0.6), Factor("nut-nut.rolling_friction", 0.3, 0.5)]
    m1 = fit_model(coded, y1, "linear", factors=f, response="angle")
    m2 = fit_model(coded, y2, "linear", factors=f, response="other")
    opt = optimise_to_target([m1, m2], [10.5, 5.5])
    assert opt.reached
    assert opt.prediction == pytest.approx([10.5, 5.5], abs=1e-6)
    assert opt.desirability[opt.chosen] == pytest.approx(1.0, abs=1e-6)
    # an unreachable target: the best-desirability boundary point, flagged
    far = optimise_to_target(m1, 100.0)
    assert not far.reached
    assert np.allclose(far.coded, [1.0, 1.0], atol=1e-6)

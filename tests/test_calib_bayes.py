"""Bayesian calibration (engine.calib): the equivalent set against a known truth, the study's
Box-Behnken data through the surrogate, noise from replicates, the ask/tell contract."""

from __future__ import annotations

import numpy as np
import pytest

from engine.calib import BayesCalibration, BayesSettings, Target, run_calibration, t_interval
from engine.calib.surrogate import GPSurrogate
from engine.doe.factors import Factor
from engine.doe.study_data import (
    STUDY_BBD_FACTORS,
    STUDY_BBD_RUNS,
    STUDY_OPTIMUM,
    STUDY_TARGET_ANGLE,
    STUDY_TARGET_SD,
)

FACTORS = [Factor("a", 0.0, 1.0), Factor("b", 0.0, 1.0), Factor("c", 0.0, 1.0)]
TARGET = Target("y", 40.5, 0.5)
NOISE_SD = 0.3  # the synthetic simulator's run-to-run sd


def truth(coded: np.ndarray) -> np.ndarray:
    """A smooth response in coded units: strong in a, curved in b, no effect of c."""
    return 40.0 + 3.0 * coded[:, 0] + 1.0 * coded[:, 1] - 0.8 * coded[:, 1] ** 2


def simulator(point, seed):
    c = np.array([[2.0 * point[n] - 1.0 for n in "abc"]])
    return {"y": float(truth(c)[0] + np.random.default_rng(seed).normal(0.0, NOISE_SD))}


def true_solutions() -> np.ndarray:
    """Settings whose true mean lies within the tolerance (uniform over that region)."""
    u = 2.0 * np.random.default_rng(123).random((20000, 3)) - 1.0
    return u[np.abs(truth(u) - TARGET.value) < TARGET.tolerance]


def test_equivalent_set_covers_the_true_solutions_at_its_stated_probability():
    # The 90 % credible set is a pointwise statement: a true solution is in it with probability
    # 0.9, averaged over data sets. Eight procedure seeds (each a full calibration, new noise)
    # give the average. Measured on 16 seeds: mean 0.97, seed-to-seed sd 0.06, worst 0.80. The
    # threshold is the stated 0.9 less 2.5 standard errors of an 8-seed mean (0.06 / sqrt 8):
    # 0.85. A set drawn from the posterior mean alone (no sd) covers only ~0.65.
    sols = true_solutions()
    coverage, fractions = [], []
    for seed in range(8):
        cal = BayesCalibration(FACTORS, [TARGET], BayesSettings(seed=seed))
        res = run_calibration(cal, simulator, seed=100 * seed + 7)
        assert res.status == "confirmed"
        assert res.n_simulations <= 24
        coverage.append(cal.in_credible_set(sols).mean())
        fractions.append(res.equivalent_set["box_fraction"])
    assert np.mean(coverage) >= 0.85
    # the set is informative: the true solutions fill ~17 % of the box; the set far less than all
    assert np.mean(fractions) < 0.7


def test_a_factor_without_effect_is_reported_and_the_others_are_not():
    # 40 runs over the box: enough for the posterior to bound c's effect below the tolerance
    rng = np.random.default_rng(5)
    cal = BayesCalibration(FACTORS, [TARGET], BayesSettings(seed=1))
    coded = 2.0 * rng.random((40, 3)) - 1.0
    for c, y in zip(coded, truth(coded) + rng.normal(0.0, NOISE_SD, 40), strict=True):
        cal.tell({"coded": tuple(c), "purpose": "search", "batch": 1}, {"y": y})
    effects = {e["name"]: e["no_effect"] for e in cal.result().factor_effects}
    assert effects == {"a": False, "b": False, "c": True}


def study_calibration() -> BayesCalibration:
    target = Target("angle", STUDY_TARGET_ANGLE, STUDY_TARGET_SD)
    cal = BayesCalibration(STUDY_BBD_FACTORS, [target], BayesSettings(seed=0))
    for row in STUDY_BBD_RUNS:
        cal.tell({"coded": tuple(row[:3]), "purpose": "search", "batch": 1}, {"angle": row[3]})
    return cal


def test_study_box_behnken_through_the_surrogate_contains_the_study_optimum():
    cal = study_calibration()
    res = cal.result()
    spread = res.equivalent_set["spread"]
    for name, value in STUDY_OPTIMUM.items():  # within the reported spread of each factor
        assert spread[name]["q05"] <= value <= spread[name]["q95"], name
    point = np.array([cal.coded(STUDY_OPTIMUM)])
    assert cal.in_credible_set(point)[0]
    assert cal.probability(point)[0] > 0.5
    # the replicated centre (5 runs) gives the pure error: the study's 0.76 on 4 df
    noise = res.noise["angle"]
    assert noise["pure_error_df"] == 4
    assert noise["pure_error_sd"] == pytest.approx(np.sqrt(0.76 / 4), abs=0.01)
    # mu_s carries the response (the study's A: 2.28 per coded unit), it is no inert factor
    assert not res.factor_effects[0]["no_effect"]


def test_ask_is_a_function_of_the_runs_told():
    # search on (this response is easy); no replicate pairs, so the batch's penalty shows
    settings = BayesSettings(seed=3, p_stop=0.999, min_noise_df=0)
    a = BayesCalibration(FACTORS, [TARGET], settings)
    b = BayesCalibration(FACTORS, [TARGET], settings)
    start = a.ask()
    assert [p.purpose for p in start] == ["start"] * 6 and start[0].coded == start[1].coded
    for i, p in enumerate(start):
        out = simulator(p.point, i)
        a.tell(p, out)
        b.tell(p.to_dict(), out)
    pa, pb = a.ask(), b.ask()
    assert [p.purpose for p in pa] == ["search"] * 2
    assert [p.coded for p in pa] == [p.coded for p in pb]
    assert pa[0].coded != pa[1].coded  # one batch does not run the same setting twice


def test_heteroscedastic_noise_is_detected_from_replicates():
    rng = np.random.default_rng(0)
    x = np.repeat(np.array([[-0.5, 0.0], [0.5, 0.0], [0.0, 0.8]]), 8, axis=0)
    sd = np.where(x[:, 0] > 0, 2.0, 0.2)  # ten times the scatter on one side
    y = 10 + x[:, 0] + rng.normal(0.0, 1.0, len(x)) * sd
    gp = GPSurrogate(2).fit(x, y)
    assert gp.noise is not None and gp.noise.mode == "heteroscedastic"
    same = GPSurrogate(2).fit(x, 10 + x[:, 0] + rng.normal(0.0, 0.5, len(x)))
    assert same.noise is not None and same.noise.mode == "homoscedastic"


def test_two_observables_calibrate_jointly():
    # y1 alone leaves a line of solutions in (a, b); y2 = a - b pins the crossing point
    fs = FACTORS[:2]
    t1, t2 = Target("y1", 1.0, 0.15), Target("y2", 0.0, 0.15)

    def sim(p, seed):
        r = np.random.default_rng(seed).normal(0.0, 0.05, 2)
        a, b = 2 * p["a"] - 1, 2 * p["b"] - 1
        return {"y1": a + b + 0.5 + r[0], "y2": a - b + r[1]}

    res = run_calibration(BayesCalibration(fs, [t1, t2], BayesSettings(seed=2)), sim, seed=11)
    assert res.status == "confirmed"
    rec = res.recommended["point"]
    # the truth: a + b = 0.5 and a = b (coded), i.e. a = b = 0.25 coded = 0.625 natural
    assert rec["a"] == pytest.approx(0.625, abs=0.1) and rec["b"] == pytest.approx(0.625, abs=0.1)
    conf = res.confirmations[-1]
    assert set(conf.per_target) == {"y1", "y2"} and conf.confirmed


def test_t_interval():
    mean, sd, lo, hi = t_interval([1.0, 2.0, 3.0])
    assert (mean, sd) == (2.0, 1.0)
    assert hi - mean == pytest.approx(4.302653 / np.sqrt(3), rel=1e-6)


def test_a_confirmation_too_wide_to_show_a_match_is_flagged():
    # a simulator whose scatter (sd 4) dwarfs the tolerance (0.5): the search stops on what a
    # confirmation can resolve, and the result says that the tolerance is not resolved, and
    # that the interval "covers" the target only by being wide
    def noisy(point, seed):
        return {"y": 40.0 + 2.0 * (2 * point["a"] - 1) + np.random.default_rng(seed).normal(0, 4)}

    cal = BayesCalibration(FACTORS[:1], [TARGET], BayesSettings(seed=0, max_simulations=12))
    res = run_calibration(cal, noisy, seed=3)
    assert res.n_simulations <= 12 and res.warnings
    noise = res.resolution["y"]["noise_sd"]
    assert any("unresolved" in w and f"sd {noise:.3g}" in w for w in res.warnings)
    conf = res.confirmations[-1].per_target["y"]
    if conf["covered"]:
        assert any("twice the tolerance" in w for w in res.warnings)
    assert "Warning:" in res.to_text()


def test_the_budget_stop_is_flagged():
    # a stopping rule that cannot hold (p_stop 0.999 on a noisy response): the budget ends it
    def noisy(point, seed):
        return {"y": 40.0 + 2.0 * (2 * point["a"] - 1) + np.random.default_rng(seed).normal(0, 1)}

    cal = BayesCalibration(FACTORS[:1], [TARGET], BayesSettings(seed=0, max_simulations=12,
                                                                p_stop=0.999))
    res = run_calibration(cal, noisy, seed=3)
    assert res.n_simulations == 12
    assert any("budget ran out" in w for w in res.warnings)

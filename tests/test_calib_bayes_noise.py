"""Bayesian calibration under seed noise (engine.calib): the noise-aware stopping rule, the
adaptive confirmation, the replicate pairs and what the result says when the noise leaves the
tolerance unresolved. A synthetic response, noise sd as quick's (2.2 deg) or as the study's."""

from __future__ import annotations

import statistics

import numpy as np
import pytest

from engine.calib import BayesCalibration, BayesSettings, Target, run_calibration
from engine.calib.bayes import confirmation_half_width, runs_to_resolve
from engine.doe.factors import Factor

FACTORS = [Factor("a", 0.0, 1.0), Factor("b", 0.0, 1.0), Factor("c", 0.0, 1.0)]
TARGET = Target("y", 40.5, 0.5)
QUICK_NOISE_SD = 2.2  # pooled sd of the confirmation replicates on the quick preset
STUDY_NOISE_SD = 0.45  # the study's five EDEM centre points


def truth(coded: np.ndarray) -> np.ndarray:
    """A smooth response in coded units: strong in a, curved in b, no effect of c."""
    return 40.0 + 3.0 * coded[:, 0] + 1.0 * coded[:, 1] - 0.8 * coded[:, 1] ** 2


def simulator_with(noise_sd: float):
    def simulator(point, seed):
        c = np.array([[2.0 * point[n] - 1.0 for n in "abc"]])
        return {"y": float(truth(c)[0] + np.random.default_rng(seed).normal(0.0, noise_sd))}

    return simulator


def calibrate(noise_sd: float, seeds: range) -> list[tuple[BayesCalibration, object]]:
    sim = simulator_with(noise_sd)
    out = []
    for seed in seeds:
        cal = BayesCalibration(FACTORS, [TARGET], BayesSettings(seed=seed))
        out.append((cal, run_calibration(cal, sim, seed=1000 * seed + 17)))
    return out


def test_quick_like_noise_stops_early_and_its_confirmation_covers_the_truth():
    # noise sd 2.2 against a tolerance of 0.5: a match to the tolerance would need ~75
    # confirmation runs. The search stops on what a 5-run confirmation resolves (+-2.7).
    # Measured on seeds 0..39: median 13 simulations, the interval covers the true mean at
    # the confirmed point in 39/40. Over 10 seeds a 95 % interval covers 8 or more times with
    # probability 0.99.
    runs = calibrate(QUICK_NOISE_SD, range(10))
    sims = [res.n_simulations for _, res in runs]
    assert statistics.median(sims) <= 15
    covered = 0
    for cal, res in runs:
        conf = res.confirmations[-1]
        r = conf.per_target["y"]
        covered += r["low"] <= truth(np.array([cal.coded(conf.point)]))[0] <= r["high"]
        assert res.recommended["point"] == conf.point or not conf.confirmed
        # honest about the noise: the tolerance is not resolved, and the result says by how much
        rs = res.resolution["y"]
        assert not rs["resolvable"] and rs["runs_needed"] > rs["confirmation_runs"]
        assert any("unresolved" in w and f"{rs['runs_needed']} confirmation runs" in w
                   for w in res.warnings)
    assert covered >= 8


def test_low_noise_behaves_as_before():
    # the study's noise: the band is about the tolerance and the rule is the plain one
    runs = calibrate(STUDY_NOISE_SD, range(10))
    assert statistics.median(res.n_simulations for _, res in runs) <= 15
    assert sum(res.status == "confirmed" for _, res in runs) >= 9


def test_resolution_arithmetic():
    # 3 runs: t(0.975, 2) = 4.303; the runs a half-width of 0.5 needs at sd 2.2
    assert confirmation_half_width(2.2, 3) == pytest.approx(4.302653 * 2.2 / np.sqrt(3))
    n = runs_to_resolve(2.2, 0.535)
    assert confirmation_half_width(2.2, n) <= 0.535 < confirmation_half_width(2.2, n - 1)
    assert runs_to_resolve(0.1, 0.5) == 3  # the smallest n whose t interval reaches it


def test_few_replicate_df_make_the_batch_a_replicate_pair_and_a_rebuilt_object_agrees():
    sim = simulator_with(QUICK_NOISE_SD)
    cal = BayesCalibration(FACTORS, [TARGET], BayesSettings(seed=4))
    for i, p in enumerate(cal.ask()):
        cal.tell(p, sim(p.point, i))
    assert cal.noise_df() == 1  # the start's centre pair
    batch = cal.ask()
    assert [p.purpose for p in batch] == ["search"] * 2 and batch[0].coded == batch[1].coded
    # on to the first confirmation; tell one of its runs, rebuild from the runs told
    while (batch := cal.ask()) and batch[0].purpose != "confirmation":
        for p in batch:
            cal.tell(p, sim(p.point, cal.n_simulations))
    assert 3 <= len(batch) <= 5
    cal.tell(batch[0], sim(batch[0].point, 999))
    again = BayesCalibration(FACTORS, [TARGET], BayesSettings(seed=4))
    for o in cal.observations:
        again.tell({"coded": o.coded, "purpose": o.purpose, "batch": o.batch}, o.values)
    rest = again.ask()
    assert len(rest) == len(batch) - 1 and {p.purpose for p in rest} == {"confirmation"}


def test_the_plots_show_the_band_the_stopping_rule_works_to(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from engine.calib.plots import convergence_figure, save_all

    cal, result = calibrate(QUICK_NOISE_SD, range(1))[0]
    labels = [line.get_label() for ax in convergence_figure(result).axes for line in ax.lines]
    assert "stop: sd <= band / 2 (y)" in labels and "within the band" in labels
    files = save_all(cal, result, tmp_path)
    assert len(files) == 3 and all(f.stat().st_size > 10_000 for f in files)


def test_the_planning_noise_is_the_posterior_mean_of_the_variance():
    # replicate pairs at 4 points (4 df of pure error) around a plane: the noise to plan with
    # is sqrt(E[sigma^2 | s^2, df]) under p(sigma^2) ~ 1/sigma^2, a scaled inverse chi-square
    # (inverse gamma with shape df/2 and scale df s^2/2); on 1 df (one pair) it is the fit's
    from scipy import stats

    from engine.calib.surrogate import GPSurrogate

    rng = np.random.default_rng(4)
    x = np.repeat(np.array([[-0.6, -0.6], [0.6, -0.6], [-0.6, 0.6], [0.6, 0.6]]), 2, axis=0)
    x = np.vstack([x, [[0.0, 0.0], [0.9, 0.1], [-0.2, 0.8]]])
    y = 40.0 + 2.0 * x[:, 0] + rng.normal(0.0, 1.0, len(x))
    gp = GPSurrogate(2).fit(x, y)
    ne = gp.noise
    assert ne is not None and ne.source == "pure error" and ne.pure_error_df == 4
    s2 = ne.pure_error_sd**2
    posterior = stats.invgamma(ne.pure_error_df / 2, scale=ne.pure_error_df * s2 / 2)
    assert gp.planning_noise_sd() == pytest.approx(np.sqrt(posterior.mean()), rel=1e-12)
    assert gp.planning_noise_sd() == pytest.approx(np.sqrt(2.0) * ne.pure_error_sd)
    one_pair = GPSurrogate(2).fit(x[6:], y[6:])
    assert one_pair.noise is not None and one_pair.noise.pure_error_df == 1
    assert one_pair.planning_noise_sd() == one_pair.noise.sd

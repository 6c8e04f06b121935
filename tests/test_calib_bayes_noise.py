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

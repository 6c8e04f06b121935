"""Blind check of the gap diagnosis on synthetic lab data whose effect is withheld.

Per case, drawn from the seed: one effect of the library (or none) with a magnitude, and "true"
contact parameters scattered about the nominal ones. The true model (nominal model + true
parameters + effect) is simulated under every observation's conditions with seeds the
diagnosis never uses, and the lab's noise is added: each mean gets N(0, sd / sqrt(n)) with the
study's sd of that test and n = 20. The record states the noise its mean really carries, the
lab's and the simulated truth's seed error together (``stated_sd``). ``diagnose`` then
receives only those observation records and the nominal model: the case object (effect,
magnitude, true parameters) stays in this module and is used for scoring alone.

Scores: top-1 (the named effect, or "none" when the diagnosis detects nothing), the magnitude
recovered, and the shrinkage of the held-out gap (RMS of standardised held-out residuals after
/ before).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from engine.gap.diagnose import (
    PARAMETER_OF,
    DiagnosisSettings,
    Observation,
    diagnose,
    evaluate,
)
from engine.gap.effects import EFFECTS
from engine.params import STUDY_MEASURED
from engine.scenes.bench import BenchModel, seeded

__all__ = ["SUITES", "run_benchmark", "synthesise", "stated_sd", "Case", "table_markdown"]

# not in the study: the steel slide with weights of 5, 20 and 50 times the group's (40, 160
# and 400 g) on it, which Coulomb friction ignores and cohesion does not: the tilt against the
# load, as a tribologist tells adhesion from friction (docs/gap.md, "Cohesion"). 20 x alone
# until session 22; each load is a test of its own with the slide's sd
_LOADED_SLIDES = tuple(("slide.tan_tilt", {"plate": "steel", "load": w}, 0.028)
                       for w in (5.0, 20.0, 50.0))
# not in the study: a nut stood on its end, which tips at tan = mu_r under the centre-of-mass
# lever and at about a third of it when the lever is the tip sphere's radius (docs/gap.md,
# "A nut stood on its end"); it takes the roll test's sd
_STANDING_ROLL = ("roll.tan_tilt", {"plate": "steel", "laid": "length"}, 0.045)
# observation suites: (observable, conditions, lab sd). sds are the study's for each test
# (section 2); extra conditions of a test take that test's sd.
SUITES: dict[str, tuple[tuple[str, dict, float], ...]] = {
    # steel-plate tests only: seconds per model evaluation
    "steel": (
        ("drop.restitution", {"plate": "steel"}, 0.022),
        ("slide.tan_tilt", {"plate": "steel"}, 0.028),
        ("roll.tan_tilt", {"plate": "steel", "laid": "thickness"}, 0.045),
        ("roll.tan_tilt", {"plate": "steel", "laid": "width"}, 0.045),
        ("drop.restitution", {"plate": "steel", "height_m": 0.05}, 0.022),
        *_LOADED_SLIDES,
        _STANDING_ROLL,
    ),
    # the smallest useful suite (tests): the nut rolled on steel laid flat and on its edge,
    # and the drop on steel
    "tiny": (
        ("drop.restitution", {"plate": "steel"}, 0.022),
        ("roll.tan_tilt", {"plate": "steel", "laid": "thickness"}, 0.045),
        ("roll.tan_tilt", {"plate": "steel", "laid": "width"}, 0.045),
    ),
    # the study's six bench tests and the extra conditions
    "bench": (
        ("drop.restitution", {"plate": "steel"}, 0.022),
        ("drop.restitution", {"plate": "nut"}, 0.034),
        ("slide.tan_tilt", {"plate": "steel"}, 0.028),
        ("slide.tan_tilt", {"plate": "nut"}, 0.048),
        ("roll.tan_tilt", {"plate": "steel", "laid": "thickness"}, 0.045),
        ("roll.tan_tilt", {"plate": "nut", "laid": "thickness"}, 0.061),
        ("roll.tan_tilt", {"plate": "steel", "laid": "width"}, 0.045),
        ("drop.restitution", {"plate": "steel", "height_m": 0.05}, 0.022),
        *_LOADED_SLIDES,
        _STANDING_ROLL,
    ),
    # the bench suite plus the stacking angle (quick preset): minutes per evaluation
    "bench+stacking": (),
    # the steel suite plus the stacking angle: the effects that act on the bed alone
    "steel+stacking": (),
}
# the stacking angle with the study's sd, and (since session 20) the pile's width at the plate
# from the same side photograph: the study did not measure it, so its sd is the simulated
# per-run sd on `quick` at the study's measured parameters (2 x 7.2 mm over 8 seeds; the flush
# fill 2 x 5.4; docs/gap.md, "The pile's height and width")
_STACKING = (("stacking.angle", {"preset": "quick"}, 0.535),
             ("stacking.base_diameter", {"preset": "quick"}, 14.4))
SUITES["bench+stacking"] = SUITES["bench"] + _STACKING
SUITES["steel+stacking"] = SUITES["steel"] + _STACKING
# in "steel" the steel-plate tests calibrate the steel-pair parameters; the rest are held out
CALIBRATE = {
    "tiny": ("drop.restitution[plate=steel]", "roll.tan_tilt[laid=thickness,plate=steel]"),
    "steel": ("drop.restitution[plate=steel]", "slide.tan_tilt[plate=steel]",
              "roll.tan_tilt[laid=thickness,plate=steel]"),
}
CALIBRATE["steel+stacking"] = CALIBRATE["steel"]
LAB_N = 20


def suite_settings(suite: str, jobs: int = 1) -> DiagnosisSettings:
    """The diagnosis settings a benchmark suite runs with by default (its calibration split)."""
    return DiagnosisSettings(calibrate=CALIBRATE.get(suite), jobs=jobs)


@dataclass
class Case:
    """What a benchmark case really is (never handed to the diagnosis)."""

    index: int
    effect: str | None
    magnitude: float
    parameters: dict[str, float]
    seed: int
    extra: dict = field(default_factory=dict)


def _draw_case(i: int, seed: int, effect: str | None, rng: np.random.Generator,
               scatter: float, calibrated: Sequence[str]) -> Case:
    mag = 0.0
    if effect is not None:
        eff = EFFECTS[effect]
        mag = 1.0 if eff.categorical else float(eff.reference * rng.uniform(0.6, 1.2))
    params = dict(STUDY_MEASURED)
    for p in calibrated:
        params[p] = float(params[p] * (1.0 + scatter * rng.uniform(-1.0, 1.0)))
    return Case(i, effect, mag, params, seeded(seed, "case", i))


def synthesise(case: Case, suite: str, settings: DiagnosisSettings,
               replicates_scale: int = 2) -> list[Observation]:
    """Synthetic lab data of a case: the true model simulated (own seeds, more replicates)
    and the lab's noise added to each mean."""
    true_model = BenchModel(parameters=case.parameters)
    if case.effect is not None:
        true_model = EFFECTS[case.effect].apply(true_model, case.magnitude)
    spec = SUITES[suite]
    obs = [Observation(o, c, 0.0, sd, LAB_N) for o, c, sd in spec]
    reps = {k: v * replicates_scale for k, v in settings.replicates.items()}
    truth_settings = DiagnosisSettings(replicates=reps,
                                       nut_plate_replicates=settings.nut_plate_replicates * 2,
                                       standing_replicates=settings.standing_replicates * 2,
                                       jobs=settings.jobs)
    # the truth's own seed error, unfloored: a deterministic test (the glued group slides at
    # the same tilt at every heading) carries none, and its record states the lab's sd alone
    sim = evaluate(true_model, obs, truth_settings, seed=case.seed + 7919, se_floor=False)
    rng = np.random.default_rng(seeded(case.seed, "lab noise"))
    out = []
    for o in obs:
        truth, truth_se = sim[o.key]
        mean = truth + rng.standard_normal() * o.sd / math.sqrt(LAB_N)
        out.append(Observation(o.observable, dict(o.conditions), float(mean),
                               stated_sd(o.sd, truth_se), LAB_N))
    return out


def stated_sd(lab_sd: float, truth_se: float, n: int = LAB_N) -> float:
    """The sd a synthetic observation states, so that sd / sqrt(n) is the noise its mean
    carries: the lab's own (sd / sqrt(n)) and the seed error of the simulated truth it was
    drawn about (a real lab's mean scatters about its expectation alone; the synthetic one's
    expectation is itself a mean of seeds). Until session 21 the record stated the lab's sd
    alone, and the stacking angle's mean (8 seeds of sd about 3.7 deg: se 1.3) claimed the
    lab's 0.12 deg. ``truth_se`` is the replicates' own standard error, not the diagnosis'
    floor under it: until session 23 the floor (0.003 on the slides and rolls) entered here
    too, and a slide's record stated 0.031 where its mean carried the lab's 0.028."""
    return math.sqrt(lab_sd ** 2 + n * truth_se ** 2)


def run_benchmark(n_cases: int = 8, seed: int = 0, suite: str = "steel",
                  effects: Sequence[str] | None = None, scatter: float = 0.08,
                  settings: DiagnosisSettings | None = None,
                  progress: Callable[[str, float], None] | None = None,
                  jobs: int = 1,
                  checkpoint: Callable[[dict], None] | None = None,
                  only_cases: Sequence[int] | None = None) -> dict:
    """Run ``n_cases`` blind cases; the effects (plus "none") are dealt in a seeded random
    order so that the first len(effects) + 1 cases cover each once.

    ``only_cases`` runs those case numbers alone (each below ``n_cases``), drawn as in the
    whole run: the other cases are drawn and skipped, so a case reads the same either way.

    ``progress(what, fraction)`` follows every step of every case's diagnosis;
    ``checkpoint(result)`` gets the result of the cases done so far after each case (a case
    takes minutes, so a stopped run keeps what it finished)."""
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; known: {', '.join(SUITES)}")
    if only_cases is not None and not all(0 <= k < n_cases for k in only_cases):
        raise ValueError(f"only_cases must lie in [0, {n_cases - 1}]")
    rng = np.random.default_rng(seeded(seed, "benchmark"))
    pool: list[str | None] = [None, *(effects if effects is not None else list(EFFECTS))]
    order = [pool[k] for k in rng.permutation(len(pool))]
    settings = settings or suite_settings(suite, jobs)
    # the parameters the suite's calibration observables map to scatter about the nominal ones
    # (drawn nut-steel first, then nut-nut; restitution, static, rolling within each)
    kinds = ("restitution", "static_friction", "rolling_friction")
    calibrated = sorted((PARAMETER_OF[k] for k in CALIBRATE.get(suite, PARAMETER_OF)),
                        key=lambda p: (p.startswith("nut-nut"), kinds.index(p.split(".")[1])))
    rows = []
    t0 = time.perf_counter()
    to_run = list(range(n_cases)) if only_cases is None else sorted(set(only_cases))
    for i in range(n_cases):
        case = _draw_case(i, seed, order[i % len(order)], rng, scatter, calibrated)
        if i not in to_run:
            continue
        w0 = time.perf_counter()
        observations = synthesise(case, suite, settings)
        # the diagnosis gets the observations and the nominal model, nothing of the case
        case_settings = DiagnosisSettings(**{**settings.__dict__, "seed": seeded(seed, "d", i)})
        step = None if progress is None else (
            lambda what, f, i=i: progress(f"case {i}: {what}",
                                          (to_run.index(i) + f) / len(to_run)))
        report = diagnose(observations, BenchModel(parameters=dict(STUDY_MEASURED)),
                          case_settings, progress=step)
        named = report["which"]["best"]
        truth = case.effect
        correct = named == truth
        mag = report["which"]["magnitude"]
        before = report["how_far"]["held_out_rms_before"]
        after = report["how_far"]["held_out_rms_after"]
        rows.append({
            "case": i, "effect": truth or "none", "magnitude": case.magnitude,
            "named": named or "none", "correct": bool(correct),
            "not_told_apart": list(report["which"]["not_told_apart"]),
            "magnitude_recovered": mag,
            "magnitude_at_bound": bool(report["which"].get("magnitude_at_bound", False)),
            "held_out_rms_before": before, "held_out_rms_after": after,
            "shrinkage": (after / before) if before and before > 0 else math.nan,
            "verdict": report["which"]["verdict"], "wall_s": time.perf_counter() - w0,
            # where the gap lay: the re-calibrated baseline's standardised residual on each
            # held-out observable, and the p of its chi-square
            "baseline_z": {o["key"]: o["z_recalibrated"] for o in report["where"]["observables"]
                           if o["role"] == "held_out"},
            "baseline_p": report["which"]["baseline_p"],
            "baseline_held_out_chi2": report["which"].get("baseline_held_out_chi2_correlated"),
            # the gate's other arm: the best held-out chi-square drop a candidate's fit
            # predicts, and whether the case went on to simulate candidates
            "best_predicted_gain": report["which"].get("best_predicted_gain"),
            "gated": report["which"].get("gated"),
            # where the case's time went: the diagnosis's stages, and each verified
            # candidate's refinement (rounds tried, steps accepted, seconds)
            "stage_s": dict(report.get("stage_s", {})),
            "refinement": {c["effect"]: c["refinement"] for c in report["which"]["candidates"]
                           if "refinement" in c},
            "identifiable": [c["effect"] for c in report["which"]["candidates"]
                             if c["identifiable"]],
            # what each effect could show here: its fitted magnitude, the leave-one-out
            # held-out error, its evidence, the smallest magnitude each held-out observable
            # detects, and (when it was simulated) its verified held-out error
            "candidates": [{**{k: c.get(k) for k in ("effect", "identifiable", "magnitude",
                                                     "loo_rms", "evidence_bic",
                                                     "predicted_gain",
                                                     "smallest_detectable")},
                            "verified_held_out_rms": (c["verified"]["held_out_rms"]
                                                      if "verified" in c else None),
                            "verified_held_out_chi2": (c["verified"].get("held_out_chi2")
                                                       if "verified" in c else None)}
                           for c in report["which"]["candidates"]],
        })
        if progress is not None:
            progress(f"case {i}: {truth or 'none'} -> {named or 'none'}",
                     (to_run.index(i) + 1) / len(to_run))
        if checkpoint is not None:
            checkpoint(_result(suite, seed, n_cases, rows, t0, settings.name_p))
    return _result(suite, seed, n_cases, rows, t0, settings.name_p)


def _result(suite: str, seed: int, n_cases: int, rows: list[dict], t0: float,
            name_p: float) -> dict:
    # beside top-1: the cases whose synthetic data held a gap beyond noise (the diagnosis's
    # gate: the re-calibrated baseline's held-out p below the naming bar, or since session 23
    # a candidate's predicted chi-square drop above the naming bar; rows from before read
    # the p alone). Where the data do not, "none detected" is all any diagnosis of them can
    # say, whatever effect made them
    def seen_in(r: dict) -> bool:
        if r.get("gated") is not None:
            return bool(r["gated"])
        return r["baseline_p"] is not None and r["baseline_p"] < name_p

    seen = [r for r in rows if seen_in(r)]
    return {"kind": "gap_benchmark", "suite": suite, "seed": seed, "n_cases": n_cases,
            "cases_done": len(rows), "top1_correct": sum(r["correct"] for r in rows),
            "gap_seen": len(seen), "gap_seen_correct": sum(r["correct"] for r in seen),
            "gap_not_seen": [r["effect"] for r in rows if r not in seen],
            "name_p": name_p, "cases": list(rows), "wall_s": time.perf_counter() - t0}


def table_markdown(result: dict) -> str:
    """The cases as a markdown table (benchmarks/README.md)."""
    lines = ["| case | effect (magnitude) | named | correct | magnitude found | held-out RMS "
             "before -> after | wall s |", "|---|---|---|---|---|---|---|"]
    for r in result["cases"]:
        mag = "" if r["magnitude_recovered"] is None else f"{r['magnitude_recovered']:.3g}"
        if mag and r.get("magnitude_at_bound"):
            mag = ">= " + mag  # fitted at the top of the effect's range
        lines.append(f"| {r['case']} | {r['effect']} ({r['magnitude']:.3g}) | {r['named']} | "
                     f"{'yes' if r['correct'] else 'no'} | {mag} | "
                     f"{r['held_out_rms_before']:.2f} -> {r['held_out_rms_after']:.2f} | "
                     f"{r['wall_s']:.0f} |")
    lines.append(f"\ntop-1 correct: {result['top1_correct']} of {result['cases_done']} "
                 f"(suite `{result['suite']}`, seed {result['seed']})")
    if "gap_seen" in result:
        lines.append(f"\nof the {result['gap_seen']} cases whose data hold a gap beyond noise "
                     f"(baseline held-out p < {result['name_p']:g}, or a "
                     f"candidate predicting a held-out chi2 drop above the naming bar), "
                     f"{result['gap_seen_correct']} named correctly; the data of the others "
                     f"are consistent with the baseline ({', '.join(result['gap_not_seen'])})")
    return "\n".join(lines)

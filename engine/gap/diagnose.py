"""Diagnosis of a sim-to-real gap: where it lies, which unmodelled effect explains it, how far
it shrinks once that effect is modelled (docs/gap.md).

    obs = [Observation("slide.tan_tilt", {"plate": "steel"}, 0.58, 0.028, 20), ...]
    report = diagnose(obs, BenchModel(parameters=STUDY_CALIBRATED))
    print(report["which"]["verdict"])

Method (every number from the simulator; a linear surrogate only chooses where to simulate):

1. *where*: the model as given is simulated under each observation's conditions; every
   residual is split into lab noise (sd / sqrt(n)), simulation seed noise (replicate sd /
   sqrt(replicates), with a floor; a stacking row's per-run sd pooled over the diagnosis'
   evaluations), surrogate error (known after step 3) and the remainder,
   and standardised by the combined noise. The contact parameters are re-calibrated on the
   calibration observables (finite-difference Jacobian with common random numbers, one
   Gauss-Newton step, weak ridge toward the given values for directions the data do not fix)
   and the result simulated: the bench-mapped parameters. Their difference from the given
   ones is the parameter-space gap.
2. *which* (cheap pass): each effect's signature = the change of every observable when the
   effect is switched on at its reference magnitude at the calibrated point. With the effect
   at magnitude a, the contact parameters are re-calibrated on the calibration observables
   only (linearised), and the held-out error H(a) (RMS of standardised held-out residuals) is
   minimised over a (closed form). Candidates are ranked by the leave-one-out held-out error
   (each held-out observable predicted with a fitted without it), with an uncertainty from
   seed noise (Monte Carlo over the simulations' standard errors) and a BIC-like evidence
   score. An effect whose signature is below the noise on every held-out observable is
   reported as not identifiable from these observations.
3. *full re-calibration* of the leading candidates: the model with the effect at its fitted
   magnitude and the re-calibrated parameters is simulated; the verified held-out error
   (before / after) decides, and the surrogate error is the verified minus the predicted.
   "No unmodelled effect detected" when the baseline's held-out residuals are consistent with
   noise (chi-square p > 0.01 with their covariance taken whole, and no candidate's fit
   predicting a chi-square drop above the naming bar of 9; then no candidate is simulated,
   as none could be named) or no verified candidate beats the baseline by more than its
   noise (a drop above 9, or above a bar widened for the stacking rows, which each model
   simulates afresh; the baseline's piles are simulated twice). Every held-out chi-square
   (the gate's, a candidate's fit, a verified candidate's) takes the residuals' covariance
   whole: lab and seed noise per row, and the error of the re-calibrated parameters that
   the rows share.

Why this module is longer than 500 lines: the diagnosis is one procedure (where, which, how
far) over shared arrays (observations, Jacobian, weights); its steps are functions here,
read in order.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from engine.gap.effects import EFFECTS, Effect
from engine.params import PARAMETER_SPECS, ParameterError
from engine.scenes.bench import (
    STACKING_MEASURES,
    BenchModel,
    BenchResult,
    mean_profile,
    observation_key,
    run_observable,
    seeded,
    stacking_measures,
)

__all__ = ["Observation", "DiagnosisSettings", "diagnose", "STUDY_OBSERVATIONS",
           "default_split", "evaluate"]


@dataclass(frozen=True)
class Observation:
    """One lab observable: mean, sd over n repeats, under stated conditions."""

    observable: str
    conditions: Mapping[str, object]
    mean: float
    sd: float
    n: int
    role: str = ""  # "calibration" / "held_out" / "" (the default split decides)

    @property
    def key(self) -> str:
        return observation_key(self.observable, self.conditions)

    @property
    def se(self) -> float:
        return self.sd / math.sqrt(max(self.n, 1))

    def to_dict(self) -> dict:
        return {"observable": self.observable, "conditions": dict(self.conditions),
                "mean": self.mean, "sd": self.sd, "n": self.n, "role": self.role}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Observation:
        try:
            return cls(str(d["observable"]), dict(d.get("conditions") or {}),
                       float(d["mean"]), float(d["sd"]), int(d["n"]),
                       str(d.get("role", "") or ""))
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError("observations", f"each needs observable, conditions, mean, "
                                 f"sd, n: {exc}") from None


# The study's bench measurements (docs/study.md section 2, 20 repeats each); the stacking angle is
# added by ``study_observations(with_stacking=True)``.
STUDY_OBSERVATIONS: tuple[Observation, ...] = (
    Observation("drop.restitution", {"plate": "steel"}, 0.32, 0.022, 20),
    Observation("drop.restitution", {"plate": "nut"}, 0.38, 0.034, 20),
    Observation("slide.tan_tilt", {"plate": "steel"}, 0.58, 0.028, 20),
    Observation("slide.tan_tilt", {"plate": "nut"}, 0.73, 0.048, 20),
    Observation("roll.tan_tilt", {"plate": "steel", "laid": "thickness"}, 0.46, 0.045, 20),
    Observation("roll.tan_tilt", {"plate": "nut", "laid": "thickness"}, 0.53, 0.061, 20),
)
STUDY_STACKING = Observation("stacking.angle", {"preset": "paper"}, 39.59, 0.535, 20)

# which contact parameter each bench observable maps to most directly
PARAMETER_OF: dict[str, str] = {
    "drop.restitution[plate=steel]": "nut-steel.restitution",
    "drop.restitution[plate=nut]": "nut-nut.restitution",
    "slide.tan_tilt[plate=steel]": "nut-steel.static_friction",
    "slide.tan_tilt[plate=nut]": "nut-nut.static_friction",
    "roll.tan_tilt[laid=thickness,plate=steel]": "nut-steel.rolling_friction",
    "roll.tan_tilt[laid=thickness,plate=nut]": "nut-nut.rolling_friction",
}
FD_STEP = {"restitution": 0.04, "static_friction": 0.05, "rolling_friction": 0.05}
# identifiable candidates verified by their evidence besides the leading ones by leave-one-out
N_EVIDENCE = 2


def default_split(observations: Sequence[Observation]) -> tuple[list[str], list[str]]:
    """Calibration = the observables that map one-to-one to a contact parameter (the lab's
    own reading of each bench test); held out = every other observable and condition."""
    cal: list[str] = []
    held: list[str] = []
    for o in observations:
        role = o.role or ("calibration" if o.key in PARAMETER_OF else "held_out")
        (cal if role == "calibration" else held).append(o.key)
    return cal, held


@dataclass
class DiagnosisSettings:
    """Budget and choices of a diagnosis."""

    # stacking seeds: an even count, because each seed is one task and two processes run the
    # fourth while the third would run alone (on 2 CPUs an evaluation took 39.5-44.2 s with 3
    # seeds and 39.7-42.8 s with 4; docs/gap.md section 4)
    # slide: 8 headings, since under the element lever or type C a group whose row lies
    # across the slope rocks at tan ~ mu_r where other headings slide at mu_s (a mixture one
    # heading cannot show; 0.12 s a heading)
    # drop: 96, so that the seed error of a simulated restitution (per-drop sd about 0.05 on
    # steel at the study's measured parameters) is about the lab's 0.022 / sqrt(20); with 24
    # (before session 21) it was twice the lab's, and the drop is the kernel's signature
    replicates: Mapping[str, int] = field(default_factory=lambda: {
        "drop.restitution": 96, "slide.tan_tilt": 8, "roll.tan_tilt": 1, "bulk.density": 1,
        "stacking.angle": 4})
    nut_plate_replicates: int = 4  # bumpy plates scatter: more replicates there
    # a nut stood on its end has no preferred heading, and a flattened nut's tip pair tips
    # at a tilt that depends on it (sd 0.022 in tan): more replicates there as well
    standing_replicates: int = 4
    # floor of the simulation's standard error per observable (deterministic tests return
    # identical replicates; the floor stands for what the replicates cannot show)
    sim_se_floor: Mapping[str, float] = field(default_factory=lambda: {
        "drop.restitution": 0.003, "slide.tan_tilt": 0.003, "roll.tan_tilt": 0.003,
        "bulk.density": 4.0, "stacking.angle": 1.0, "stacking.height": 1.0,
        "stacking.base_diameter": 1.0})
    effects: Sequence[str] | None = None  # default: every registered effect
    calibrate: Sequence[str] | None = None  # observation keys; default: default_split
    parameters: Sequence[str] | None = None  # contact parameters re-calibrated
    ridge: float = 0.05  # weight of the pull toward the given values (per FD step squared)
    n_verify: int = 2  # leading candidates that get the full re-calibration
    # Gauss-Newton refinements of each verified candidate around its own point (effects are
    # not linear in their magnitude); each costs 2 + len(parameters) simulations of the
    # observations and is kept while the held-out error falls
    n_refine: int = 2
    detect_chi2: float = 9.0  # held-out chi-square drop an effect must bring (3 sigma, 1 dof)
    # an effect is named only where the baseline's held-out chi-square has p below this;
    # above it no candidate is simulated (none could be named, whatever it read)
    name_p: float = 0.01
    seed: int = 0
    mc_draws: int = 300
    # processes the simulations of one evaluation run in (bench tests, stacking seeds); the
    # result does not depend on it. The service's workers diagnose with 1 (they are the pool).
    jobs: int = 1


Progress = Callable[[str, float], None]


def _replicates(settings: DiagnosisSettings, o: Observation) -> int:
    # the pile's height and width come from the angle's runs: as many as the angle's unless set
    name = o.observable
    if name.startswith("stacking.") and name not in settings.replicates:
        name = "stacking.angle"
    n = int(settings.replicates.get(name, 2))
    if o.conditions.get("plate") == "nut" and o.observable != "drop.restitution":
        n = max(n, settings.nut_plate_replicates)
    if o.observable == "roll.tan_tilt" and o.conditions.get("laid") == "length":
        n = max(n, settings.standing_replicates)
    return n


# conditions that load the same specimen differently rather than make another one: a slide
# under load is the same glued group put down at the same headings, weighted, as a lab would
# do it. The two share their seeds (common random numbers), so what differs between them is
# the load alone; a group that rocks at one heading rocks under both.
SAME_SPECIMEN_CONDITIONS = frozenset({"load"})


def _seed_key(o: Observation) -> str:
    """The name an observation's seeds are drawn from: its key less the conditions that only
    load the same specimen differently."""
    return observation_key(o.observable, {k: v for k, v in o.conditions.items()
                                          if k not in SAME_SPECIMEN_CONDITIONS})


def _run_task(task: tuple) -> Any:
    """One unit of an evaluation, run here or in a pool process: a bench test over its
    replicates, or one seed of the stacking scene (its minutes are the ones worth sharing)."""
    kind, model, observable, conditions, n, seed = task
    if kind == "stacking":
        return stacking_measures(model, seed, **conditions)
    return run_observable(model, observable, conditions, n, seed)


_POOLS: dict[int, ProcessPoolExecutor] = {}


def _pool(jobs: int) -> ProcessPoolExecutor:
    """A pool of ``jobs`` processes, started once per process and kept (each loads the
    compiled engine once, not once per evaluation). The platform's default start method:
    fork on Linux, so a script without a ``__main__`` guard can use it."""
    if jobs not in _POOLS:
        _POOLS[jobs] = ProcessPoolExecutor(max_workers=jobs)
    return _POOLS[jobs]


def evaluate(model: BenchModel, observations: Sequence[Observation],
             settings: DiagnosisSettings, seed: int,
             only: set[str] | None = None,
             profiles: dict[str, dict] | None = None,
             se_floor: bool = True,
             noise: _PileNoise | None = None) -> dict[str, tuple[float, float]]:
    """Simulate each observation's test: key -> (mean, standard error), same seeds for every
    model (common random numbers, so differences between models are not seed noise).

    ``profiles``, when given, receives the mean pile profile of each stacking condition set
    (``mean_profile``), under the angle's key. ``se_floor`` False gives the replicates' own
    standard error (0 for a deterministic test) instead of the floored one. ``noise``, when
    given, receives each stacking observation's runs (``_PileNoise``).

    With ``settings.jobs`` > 1 the bench tests and the stacking scene's seeds run in that many
    processes; every unit has its own seed, so the result is the same as with one."""
    tasks, owners = [], []
    # the stacking observables under one set of conditions come from the same runs (one side
    # view gives the angle and the pile's height), one task per seed: seed + k as in one call,
    # from the angle's key, so an angle reads the same with the height observed or not
    stacking: dict[str, list[Observation]] = {}
    for o in observations:
        if only is not None and o.observable not in only:
            continue
        if o.observable in STACKING_MEASURES:
            stacking.setdefault(observation_key("stacking.angle", o.conditions), []).append(o)
            continue
        tasks.append(("bench", model, o.observable, dict(o.conditions), _replicates(settings, o),
                      seeded(seed, _seed_key(o))))
        owners.append((o.key, [o]))
    for key, group in stacking.items():
        n = max(_replicates(settings, o) for o in group)
        tasks += [("stacking", model, None, dict(group[0].conditions), 1, seeded(seed, key) + k)
                  for k in range(n)]
        owners += [(key, group)] * n
    # the long units first, so that the last to finish is a short one
    order = sorted(range(len(tasks)), key=lambda t: tasks[t][0] != "stacking")
    if settings.jobs > 1 and len(tasks) > 1:
        futures = {t: _pool(settings.jobs).submit(_run_task, tasks[t]) for t in order}
        results = {t: f.result() for t, f in futures.items()}
    else:
        results = {t: _run_task(tasks[t]) for t in order}
    # a stacking observation's seeds gathered into one result, as one call over them returns
    per_obs: dict[str, BenchResult] = {}
    runs: dict[str, list[dict]] = {}
    for (key, group), r in zip(owners, (results[t] for t in range(len(tasks))), strict=True):
        if isinstance(r, dict):
            runs.setdefault(key, []).append(r["profile"])
            for o in group:
                per_obs.setdefault(o.key, BenchResult(o.observable, dict(o.conditions), [])) \
                    .values.append(r[o.observable])
        else:
            per_obs[key] = r
    if profiles is not None:
        profiles.update({key: mean_profile(p) for key, p in runs.items()})
    if noise is not None:
        for key, r in per_obs.items():
            if r.observable in STACKING_MEASURES:
                noise.add(key, r.values)
    out = {}
    for key, r in per_obs.items():
        floor = float(settings.sim_se_floor.get(r.observable, 0.003)) if se_floor else 0.0
        se = r.sd / math.sqrt(r.n) if r.n > 1 and math.isfinite(r.sd) else 0.0
        out[key] = (r.mean, max(se, floor))
    return out


def _arr(d: Mapping[str, tuple[float, float]], keys: Sequence[str], i: int) -> np.ndarray:
    return np.array([d[k][i] for k in keys], dtype=float)


def _solve_recal(J: np.ndarray, r: np.ndarray, w: np.ndarray, ridge: np.ndarray) -> np.ndarray:
    """delta minimising sum w (r - J delta)^2 + sum ridge delta^2 (weighted least squares)."""
    A = J.T @ (w[:, None] * J) + np.diag(ridge)
    return np.linalg.solve(A, J.T @ (w * r))


def _blind(cand: dict, eff: Effect) -> bool:
    """Whether no held-out observable detects the candidate's effect anywhere in its range."""
    top = 1.0 if eff.categorical else eff.bounds[1]
    found = [v for v in cand.get("smallest_detectable", {}).values() if v is not None]
    return not any(v <= top for v in found)


def diagnose(observations: Sequence[Observation], model: BenchModel,
             settings: DiagnosisSettings | None = None,
             progress: Progress | None = None) -> dict:
    """Diagnose the gap between ``observations`` and ``model``; a JSON-serialisable report.

    The diagnosis sees only the observations and the model as given (nothing else about how
    the observations were made).
    """
    settings = settings or DiagnosisSettings()
    t_start = time.perf_counter()
    obs = list(observations)
    if not obs:
        raise ParameterError("observations", "at least one observation is needed")
    keys = [o.key for o in obs]
    if len(set(keys)) != len(keys):
        raise ParameterError("observations", "each observable and condition set once")
    by_key = {o.key: o for o in obs}
    if settings.calibrate is not None:
        cal = [k for k in keys if k in set(settings.calibrate)]
        held = [k for k in keys if k not in set(settings.calibrate)]
    else:
        cal, held = default_split(obs)
    if not cal:
        raise ParameterError("calibrate", "no calibration observables")
    params = list(settings.parameters) if settings.parameters is not None else \
        [PARAMETER_OF[k] for k in cal if k in PARAMETER_OF]
    for p in params:
        if p not in PARAMETER_SPECS:
            raise ParameterError("parameters", f"unknown parameter {p!r}")
    effect_names = list(settings.effects) if settings.effects is not None else list(EFFECTS)
    for e in effect_names:
        if e not in EFFECTS:
            raise ParameterError("effects", f"unknown effect {e!r}; known: "
                                 + ", ".join(EFFECTS))
    # steps: the model as given, one per parameter, the re-calibrated baseline, one per
    # effect, the report; then, once the pool of candidates to verify is known, one per
    # candidate and two per refinement step allowed it (budgeted here at the pool's largest
    # size, made exact when the pool is drawn and when a refinement stops early)
    chaotic = np.array([by_key[k].observable in STACKING_MEASURES for k in keys], dtype=bool)
    n_steps = [3 + int(chaotic.any()) + len(params) + len(effect_names)
               + (settings.n_verify + 1 + N_EVIDENCE) * (1 + 2 * settings.n_refine)]
    done = [0]

    def tick(what: str) -> None:
        done[0] += 1
        if progress is not None:
            progress(what, min(done[0] / n_steps[0], 1.0))

    seed = settings.seed
    y = np.array([by_key[k].mean for k in keys])
    lab_se = np.array([by_key[k].se for k in keys])
    idx = {k: i for i, k in enumerate(keys)}
    ic, ih = np.array([idx[k] for k in cal]), np.array([idx[k] for k in held], dtype=int)
    given = model.resolved_parameters()

    # the stacking rows' seed error is read from their per-run sd pooled over the evaluations
    # made until the gate (the model as given, each parameter step, the re-calibrated
    # baseline, each effect's signature: about 15 evaluations, 45 dof at 4 seeds) rather than
    # from each evaluation's own runs (3 dof; ``_PileNoise``), and used from there on
    piles = _PileNoise()
    floor = {k: float(settings.sim_se_floor.get(by_key[k].observable, 0.003)) for k in keys}

    def pooled(key: str, se: float, runs: float = 1.0) -> float:
        """One row's seed error in an evaluation of ``runs`` times the usual runs: a stacking
        row's from the pooled per-run sd (floored as ``evaluate`` floors), another's as
        evaluated."""
        sd = piles.sd(key) if chaotic[idx[key]] else None
        if sd is None:
            return se / math.sqrt(runs)
        return max(sd / math.sqrt(runs * piles.runs[key]), floor[key])

    def se_of(d: Mapping[str, tuple[float, float]], runs: float = 1.0) -> np.ndarray:
        return np.array([pooled(k, d[k][1], runs) for k in keys])

    def both_realisations(v: Mapping[str, tuple[float, float]],
                          more: Mapping[str, tuple[float, float]]
                          ) -> tuple[np.ndarray, np.ndarray]:
        """An evaluation's rows and seed errors, the rows of ``more`` (its stacking rows
        simulated again from fresh seeds) the mean of both, with twice the runs."""
        sv, sev = _arr(v, keys, 0), se_of(v)
        for k, (mean, se) in more.items():
            sv[idx[k]] = 0.5 * (sv[idx[k]] + mean)
            sev[idx[k]] = pooled(k, math.hypot(v[k][1], se) / math.sqrt(2.0), 2.0)
        return sv, sev

    # ---- 1. where: the model as given
    # the pile profiles of the stacking runs (given, re-calibrated, each verified candidate):
    # the report's overlay
    profiles_given: dict[str, dict] = {}
    base = evaluate(model, obs, settings, seed, profiles=profiles_given, noise=piles)
    s_given = _arr(base, keys, 0)
    tick("model as given")

    # Jacobian at the given point (common random numbers)
    J = np.zeros((len(keys), len(params)))
    J_se = np.zeros_like(J)
    steps, stepped = [], []
    for j, p in enumerate(params):
        h = FD_STEP[p.split(".")[1]]
        lo, hi = PARAMETER_SPECS[p].low, PARAMETER_SPECS[p].high
        if given[p] + h > hi:
            h = -h
        h = h if lo <= given[p] + h <= hi else -h
        steps.append(h)
        d = evaluate(model.updated(parameters={p: given[p] + h}), obs, settings, seed,
                     noise=piles)
        J[:, j] = (_arr(d, keys, 0) - s_given) / h
        stepped.append(d)
        tick(f"sensitivity to {p}")
    steps_a = np.abs(np.array(steps))
    # the calibration weights are set here, before the baseline they choose is simulated: a
    # stacking row among the calibration observables reads the runs pooled so far
    w = 1.0 / (lab_se**2 + se_of(base) ** 2)
    ridge = settings.ridge / steps_a**2 if params else np.zeros(0)

    def recal(shift: np.ndarray) -> np.ndarray:
        """Parameter change re-calibrating on the calibration observables, given an
        observable shift ``shift`` added to the given model's simulation."""
        if not params:
            return np.zeros(0)
        r = (y - s_given - shift)[ic]
        return _solve_recal(J[ic], r, w[ic], ridge)

    def clip_params(delta: np.ndarray) -> dict[str, float]:
        out = {}
        for p, dv in zip(params, delta, strict=True):
            spec = PARAMETER_SPECS[p]
            out[p] = float(min(max(given[p] + dv, spec.low), spec.high))
        return out

    def offset(theta: Mapping[str, float]) -> np.ndarray:
        """Parameters as their change from the given point (clip_params' inverse)."""
        return np.array([theta[p] - given[p] for p in params])

    delta0 = recal(np.zeros(len(keys)))
    theta0 = clip_params(delta0)
    model0 = model.updated(parameters=theta0)
    profiles0: dict[str, dict] = {}
    verified0 = evaluate(model0, obs, settings, seed, profiles=profiles0, noise=piles)
    tick("re-calibrated baseline")
    # the baseline's piles simulated again with fresh seeds, its stacking rows the mean of
    # both: every candidate is judged against the baseline's realisation (the gate, each
    # verified drop), and a pile is chaotic, so that realisation is not shared with the
    # candidates as a bench test's is (common random numbers). In seed 700's case 2 (no
    # effect) the baseline's 4 piles read 57.1 deg and 210.6 mm, 16 fresh ones 53.5 and
    # 233.0 (per-run sd 4.0 and 18.0), and two candidates were verified at a drop above 9 on
    # that difference (docs/gap.md section 4)
    stacking_names = {by_key[k].observable for k in keys if chaotic[idx[k]]}
    again = evaluate(model0, obs, settings, seeded(seed, "baseline again"),
                     only=stacking_names, noise=piles) if stacking_names else {}
    if again:
        tick("re-calibrated baseline, fresh piles")

    # ---- 2. which, its simulations: signatures at the point as given (the calibrated
    # point), each effect at its probe magnitude on the observables it reaches; the last
    # runs the stacking rows' seed errors are pooled over
    signature_runs: dict[str, dict[str, tuple[float, float]]] = {}
    t_signatures = time.perf_counter()
    for name in effect_names if ih.size else []:
        eff: Effect = EFFECTS[name]
        reach = {o.observable for o in obs} & set(eff.reaches)
        signature_runs[name] = evaluate(eff.apply(model, eff.probe_magnitude), obs, settings,
                                        seed, only=reach, noise=piles) if reach else {}
        tick(f"signature of {name}")
    t_signatures = time.perf_counter() - t_signatures  # the stage "signatures" counts them
    # the pool is read from here on and fed no more (the gate and every verified candidate
    # read the same seed errors)
    se_given = se_of(base)
    for j, d in enumerate(stepped):
        J_se[:, j] = np.sqrt(se_of(d) ** 2 + se_given**2) / steps_a[j]
    s0, se0 = both_realisations(verified0, again)
    pred0 = s_given + J @ delta0
    surrogate0 = s0 - pred0
    cov = np.linalg.inv(J[ic].T @ (w[ic, None] * J[ic]) + np.diag(ridge)) if params else \
        np.zeros((0, 0))
    # a held-out prediction made at re-calibrated parameters carries their error too: the lab
    # noise of the calibration observations, mapped through the fit (J_h Cov J_h', its
    # diagonal); without it a model with no unmodelled effect reads a held-out chi-square
    # above its degrees of freedom. The calibration rows are fitted, not predicted: none.
    # held-out rows that read the same parameter share its error: the covariance taken
    # whole (C_par) wherever a chi-square is formed, its diagonal (par_var) in each row's z
    C_par = _parameter_cov(J[ih], J_se[ih], cov, chaotic[ih]) if params and ih.size else \
        np.zeros((ih.size, ih.size))
    par_var = np.zeros(len(keys))
    par_var[ih] = np.diag(C_par)
    held_noise = np.sqrt(lab_se**2 + par_var)  # what a held-out reading is known to, less seeds

    def z_of(s: np.ndarray, se: np.ndarray) -> np.ndarray:
        """Standardised residuals of a simulated model at re-calibrated parameters."""
        return (y - s) / np.sqrt(lab_se**2 + se**2 + par_var)

    def chi2_held(s: np.ndarray, se: np.ndarray) -> float:
        """Held-out chi-square of a simulated model at re-calibrated parameters, with the
        residuals' covariance taken whole: lab and seed noise per row, and the parameters'
        error they share (J_h Cov J_h')."""
        if not ih.size:
            return 0.0
        r_h = (y - s)[ih]
        return float(r_h @ np.linalg.solve(np.diag(lab_se[ih]**2 + se[ih]**2) + C_par, r_h))

    z_given = (y - s_given) / np.sqrt(lab_se**2 + se_given**2)
    z0 = z_of(s0, se0)

    def rms(z: np.ndarray) -> float:
        return float(np.sqrt(np.mean(z**2))) if z.size else math.nan

    where = {
        "observables": [
            {"key": k, "role": "calibration" if k in cal else "held_out",
             "observed": float(y[i]), "lab_se": float(lab_se[i]),
             "simulated_given": float(s_given[i]), "sim_se_given": float(se_given[i]),
             "z_given": float(z_given[i]),
             "simulated_recalibrated": float(s0[i]), "sim_se": float(se0[i]),
             "parameter_se": float(np.sqrt(par_var[i])),
             "surrogate_error": float(surrogate0[i]), "z_recalibrated": float(z0[i]),
             # d(observable)/d(parameter) at the given point, and the seed error of that
             # finite difference taken as if the two runs were independent (an upper bound:
             # common random numbers correlate them, chaotic piles little)
             "sensitivity": {p: float(J[i, j]) for j, p in enumerate(params)},
             "sensitivity_se": {p: float(J_se[i, j]) for j, p in enumerate(params)}}
            for k, i in idx.items()],
        # mean pile profile of each stacking condition set, as given and re-calibrated
        "pile_profiles": {"given": profiles_given, "recalibrated": profiles0},
        "gap_split_given": _split(y - s_given, lab_se, se_given, np.zeros(len(keys))),
        "gap_split_held_out": _split((y - s0)[ih], lab_se[ih], se0[ih], surrogate0[ih],
                                     par_var[ih]),
        "parameter_gap": [
            {"parameter": p, "given": given[p], "bench_mapped": theta0[p],
             "se": float(math.sqrt(max(cov[j, j], 0.0))), "gap": theta0[p] - given[p]}
            for j, p in enumerate(params)],
        "held_out_rms_given": rms(z_given[ih]),
        "held_out_rms_recalibrated": rms(z0[ih]),
    }

    # the held-out rows each model simulates afresh (piles): a verified drop's null spread
    unpaired = ih[chaotic[ih]]

    def verified_record(sv: np.ndarray, sev: np.ndarray, predicted: np.ndarray,
                        theta: dict[str, float], profiles: dict | None = None,
                        baseline_runs: bool = False) -> dict:
        """A simulated candidate: its standardised residuals, held-out chi-square, simulated
        values, the error of the surrogate that chose it, its parameters and pile profiles,
        and the drop from the baseline that would name it (``_naming_bar``: its piles and
        the baseline's are separate realisations, unless ``baseline_runs``, they are the
        baseline's own)."""
        zv = z_of(sv, sev)
        shared = lab_se[unpaired] ** 2 + par_var[unpaired]
        rho = shared / np.sqrt((shared + se0[unpaired] ** 2) * (shared + sev[unpaired] ** 2))
        return {"held_out_rms": rms(zv[ih]), "calibration_rms": rms(zv[ic]),
                "held_out_chi2": chi2_held(sv, sev),
                "naming_bar": _naming_bar(settings.detect_chi2,
                                          np.ones(0) if baseline_runs else rho),
                "pile_profiles": dict(profiles or {}),
                "z": {k: float(zv[i]) for k, i in idx.items()},
                "simulated": {k: float(sv[i]) for k, i in idx.items()},
                "surrogate_error": {k: float(sv[i] - predicted[i]) for k, i in idx.items()},
                "parameters": theta}

    def fresh_piles(m: BenchModel, v: Mapping[str, tuple[float, float]], label: str,
                    keep: bool = True, profiles: dict | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """A verified model's simulated rows and their seed errors (pooled), its stacking
        rows simulated again from fresh seeds (``label``). With ``keep`` they are the mean of
        both realisations (twice the runs, as the baseline's); without, the fresh ones alone:
        a refinement step is kept because its evaluation read a lower held-out error, and on
        the chaotic rows that choice favours a realisation that fell near the lab by chance,
        a drop the step did not earn (the same regression to the mean as the baseline's)."""
        if not stacking_names:
            return _arr(v, keys, 0), se_of(v)
        if profiles is not None and not keep:
            profiles.clear()
        again_v = evaluate(m, obs, settings, seeded(seed, label), only=stacking_names,
                           profiles=None if keep else profiles)
        if keep:
            return both_realisations(v, again_v)
        fresh = {**v, **again_v}  # the fresh rows in place of the evaluation's
        return _arr(fresh, keys, 0), se_of(fresh)

    # wall seconds of each stage (the benchmark splits a case's time by them)
    stage_s = {"where": time.perf_counter() - t_start - t_signatures}
    t_stage = time.perf_counter()

    # ---- 2. which: the signatures' fits
    candidates = []
    rng = np.random.default_rng(seeded(seed, "mc"))
    # the candidates' linear model is anchored at the simulated re-calibrated baseline, the
    # one the gate reads: s(a, delta) = s0 + a S + J (delta - delta0), written in the given
    # point's coordinates. Anchored at the given point (s_given + J delta, until session 24)
    # its magnitude 0 missed the simulated baseline by the surrogate's error, on the stacking
    # rows mostly (J from chaotic piles), and that error was counted as a candidate's
    # predicted drop: seed 10's cohesion case read 16.1 there against the gate's 12.3, a
    # predicted drop of 11.4, and verified at a drop of 2.9
    s_anchor = s0 - (J @ offset(theta0) if params else 0.0)
    # the rows whose finite differences are seed noise in good part (chaotic piles, `chaotic`):
    # there the linear model's own error joins the candidates' fits (``_Eiv``)
    chi2_base = float(np.sum(z0[ih] ** 2))
    n_h = int(ih.size)
    # the gate's chi-square takes the held-out residuals' covariance whole: the re-calibrated
    # parameters' error is shared by every held-out row that depends on them (J_h Cov J_h'),
    # so the three loaded slides, which all read mu_s nut-steel as the light slide fitted it,
    # move together with the light slide's lab noise. Counted as independent, that common
    # part entered three times, and one no-effect draw of the `steel` suite (seed 100, case
    # 5) read p 0.017 on the diagonal sum
    chi2_gate = chi2_held(s0, se0)
    p_base = _chi2_sf(chi2_gate, n_h) if n_h else 1.0
    # without held-out observables nothing can be attributed: the signatures are not taken
    for name in effect_names if ih.size else []:
        eff = EFFECTS[name]
        S = np.zeros(len(keys))
        S_se = np.zeros(len(keys))
        for k, (m, se) in signature_runs[name].items():
            S[idx[k]] = (m - base[k][0]) / eff.probe_magnitude
            S_se[idx[k]] = math.hypot(pooled(k, se), se_given[idx[k]]) / eff.probe_magnitude
        cand = _fit_candidate(eff, S, S_se, y, s_anchor, se0, lab_se, C_par, J, w,
                              ridge, ic, ih, params, settings, rng,
                              _Eiv(J_se, S_se, chaotic, offset(theta0)))
        cand["parameters"] = {p: given[p] + cand["parameter_change"][p] for p in params}
        pred_vector = cand.pop("predicted_vector")
        cand["predicted"] = {k: float(pred_vector[i]) for k, i in idx.items()}
        cand["signature"] = {k: float(S[i]) for k, i in idx.items()}
        # what re-calibration cannot absorb: the signature minus the parameter change that
        # re-calibrating on the calibration observables would make for it
        g = S - (J @ recal_fn_generic(J, S, w, ridge, ic, params) if params else 0.0)
        shift, shift_se = np.abs(g) * eff.reference, S_se * eff.reference
        cand["unabsorbed_signature"] = {k: float(g[i] * eff.reference) for k, i in idx.items()}
        # smallest magnitude each held-out observable detects at this budget: a shift of
        # twice its noise (lab, the re-calibrated parameters' and the signature's seed
        # noise), after re-calibration
        noise = np.hypot(held_noise, shift_se)
        cand["smallest_detectable"] = {
            keys[i]: (float(2.0 * noise[i] / abs(g[i])) if abs(g[i]) > 0 else None)
            for i in ih}
        cand["reaches_held_out"] = bool(ih.size and np.any(np.abs(g[ih]) > 0))
        cand["identifiable"] = bool(ih.size and np.any(
            (shift[ih] > 2.0 * held_noise[ih])
            & (shift[ih] > 3.0 * shift_se[ih])))
        candidates.append(cand)
    # identifiable candidates first, then any other that moves a held-out observable at all
    # (a signature under the noise at the reference magnitude may still fit a larger gap;
    # not a switch's, whose reference is all of it: one under the noise on is never
    # verified, since a noisy simulation of it can land near the lab by chance and be
    # named, as the flush fill once was in a lever case, seed 7)
    candidates.sort(key=lambda c: (not c["identifiable"], not c["reaches_held_out"],
                                   c["loo_rms"]))

    stage_s["signatures"] = time.perf_counter() - t_stage + t_signatures
    t_stage = time.perf_counter()

    # ---- 3. full re-calibration of the leading candidates
    verified = []
    pool = [c for c in candidates if c["identifiable"]][: settings.n_verify]
    pool += sorted([c for c in candidates if c["reaches_held_out"] and c not in pool
                    and not EFFECTS[c["effect"]].categorical],
                   key=lambda c: c["loo_rms"])[: max(0, settings.n_verify + 1 - len(pool))]
    # leave-one-out cannot see an effect whose signature lies in one held-out observable
    # alone (with it left out, nothing fits the magnitude), so the N_EVIDENCE identifiable
    # candidates with the best evidence (the magnitude fitted on all the held-out
    # observations, penalised for it) are verified too, where leave-one-out left them out
    by_evidence = sorted([c for c in candidates if c["identifiable"]],
                         key=lambda c: -c["evidence_bic"])
    pool += [c for c in by_evidence[:N_EVIDENCE] if c not in pool]
    # the gate: a candidate is simulated where the baseline's held-out residuals lie beyond
    # noise as a whole (p below name_p), or where one candidate's fit predicts a held-out
    # chi-square drop beyond the naming bar. An effect whose signature lies along one
    # direction is diluted in the n_h-dof omnibus test: seed 9's cohesion case (three loaded
    # slides at z -1.5, -2.1, -2.8) read p 0.022 there. With no effect the predicted drop of
    # one candidate is at most chi2 with 1 dof, above 9 with probability 0.0027 / 2 (the
    # magnitude cannot go negative). A baseline that passes neither leaves nothing to
    # attribute: no candidate is simulated (in a blind case with no effect, seed 4's case 0,
    # they took about two thirds of its 33-36 min)
    best_predicted_gain = max((c["predicted_gain"] for c in pool), default=0.0)
    gated = bool(n_h) and (p_base <= settings.name_p
                           or best_predicted_gain > settings.detect_chi2)
    if not gated:
        pool = []

    def refine_budget(c: dict) -> int:
        return 0 if not params or EFFECTS[c["effect"]].categorical else settings.n_refine

    n_steps[0] = done[0] + 1 + sum(1 + 2 * refine_budget(c) for c in pool)
    for cand in pool:
        eff = EFFECTS[cand["effect"]]
        a = cand["magnitude"]
        theta = clip_params(offset(cand["parameters"]))
        # a switch is verified on, whatever fraction of its signature the fit took (one below
        # one half used to be rounded off here, so its "verification" was the baseline)
        m_eff = eff.apply(model.updated(parameters=theta), 1.0 if eff.categorical else a)
        if m_eff == model0:
            # the fit turned the effect off and re-calibrated as the baseline did: the model is
            # the re-calibrated baseline, already simulated with these seeds (in seed 6's
            # flattened case two such verifications read the baseline's RMS to the last digit)
            sv, sev, prof = s0, se0, profiles0
        else:
            # its piles twice over (8 runs at the default 4), as the baseline's: the drop
            # compares two realisations, and each of them read from 4 runs let a baseline 2
            # se off open the gate and a candidate's own realisation decide the verdict
            # (docs/gap.md section 3)
            prof = {}
            v = evaluate(m_eff, obs, settings, seed, profiles=prof)
            sv, sev = fresh_piles(m_eff, v, f"{eff.name} again")
        cand["verified"] = verified_record(
            sv, sev, np.array([cand["predicted"][k] for k in keys]), theta, prof,
            baseline_runs=sv is s0)
        verified.append(cand)
        tick(f"full re-calibration with {eff.name}")

    # each verified candidate refined by Gauss-Newton steps around its own point: the
    # sensitivities to the magnitude and to every re-calibrated parameter re-taken there by
    # simulation (effects are not linear in their magnitude, and an effect changes how the
    # observables answer the parameters: a rattling kernel caps a drop's rebound however
    # elastic the shell), then the same fit (parameters on the calibration observables,
    # magnitude on the held-out ones) solved in that local model and simulated; a step is
    # kept while the held-out error falls, and taken only while no verified model's held-out
    # residuals are yet consistent with noise: a model that fits them to within noise
    # (chi-square p > 0.05) would only be fitted to noise, and once one does, refining its
    # rivals could only fit them to noise too (in seed 6's cohesion case, cohesion verified
    # at p 0.085 and four refinement rounds of two rivals took 500 s of its 1427 s)
    def chi2_verified(c: dict) -> float:
        return c["verified"]["held_out_chi2"]

    def fits_within_noise(c: dict) -> bool:
        return _chi2_sf(chi2_verified(c), n_h) > 0.05

    stage_s["verification"] = time.perf_counter() - t_stage
    t_stage = time.perf_counter()
    # the best verified first, so that a rival is not refined once the best fits
    verified.sort(key=chi2_verified)
    # the rows whose parameter sensitivities a refinement re-takes: all but the stacking ones
    local = np.flatnonzero(~chaotic)
    local_keys = [keys[i] for i in local]
    local_names = {by_key[k].observable for k in local_keys}
    for cand in verified if params else []:
        eff = EFFECTS[cand["effect"]]
        ticks_before = done[0]
        t_cand = time.perf_counter()
        rounds = 0
        for _ in range(refine_budget(cand)):
            a = cand["magnitude"]
            if a <= 0 or any(fits_within_noise(c) for c in verified):
                break
            rounds += 1
            theta = cand["verified"]["parameters"]
            th = np.array([theta[p] for p in params])
            th_off = offset(theta)
            m_here = model.updated(parameters=theta)
            v0 = np.array([cand["verified"]["simulated"][k] for k in keys])
            lo, hi = eff.bounds
            h_a = 0.25 * a if a + 0.25 * a <= hi else -0.25 * a
            va = evaluate(eff.apply(m_here, a + h_a), obs, settings, seed)
            S_loc, S_loc_se = (_arr(va, keys, 0) - v0) / h_a, \
                np.sqrt(se_of(va) ** 2 + se_given**2) / abs(h_a)
            # the stacking rows keep the global sensitivities: a parameter step's paired
            # stacking runs diverge (chaotic piles), so that finite difference is mostly
            # seed noise wherever it is taken (`sensitivity_se` in the report), and
            # re-taking it cost three stacking evaluations a round, 14-sphere ones for
            # the flattened clump (seed 6's flattened case: 1378 s)
            J_loc = J.copy()
            for j, p in enumerate(params if local_names else ()):
                h = steps[j]
                lo_p, hi_p = PARAMETER_SPECS[p].low, PARAMETER_SPECS[p].high
                h = h if lo_p <= th[j] + h <= hi_p else -h
                vp = evaluate(eff.apply(model.updated(parameters={**theta, p: th[j] + h}), a),
                              obs, settings, seed, only=local_names)
                J_loc[local, j] = (_arr(vp, local_keys, 0) - v0[local]) / h
            tick(f"sensitivities with {eff.name}")
            # the local model in the fit's terms: s(a', th') = s0' + a' S + J (th' - given)
            s0_loc = v0 - a * S_loc - J_loc @ th_off
            refit = _fit_candidate(eff, S_loc, S_loc_se, y, s0_loc, se_given, lab_se,
                                   C_par, J_loc, w, ridge, ic, ih, params, settings, rng,
                                   _Eiv(J_se, S_loc_se, chaotic, th_off, a))
            # the step, halved up to twice while it does not lower the held-out error (the
            # local model holds only near the point)
            d_a = refit["magnitude"] - a
            d_th = np.array([refit["parameter_change"][p] for p in params]) - th_off
            accepted = False
            for frac in (1.0, 0.5, 0.25):
                a2 = a + frac * d_a
                theta2 = clip_params(th_off + frac * d_th)
                if a2 <= 0:
                    continue
                prof = {}
                m_step = eff.apply(model.updated(parameters=theta2), a2)
                v = evaluate(m_step, obs, settings, seed, profiles=prof)
                sv2, sev2 = _arr(v, keys, 0), se_of(v)
                zv2 = z_of(sv2, sev2)
                # better on the held-out observations and still re-calibrated: the
                # calibration observations fitted to within noise (or no worse than before)
                cal_ok = rms(zv2[ic]) <= max(2.0, cand["verified"]["calibration_rms"])
                if cal_ok and chi2_held(sv2, sev2) < chi2_verified(cand):
                    accepted = True
                    break
            tick(f"refinement step with {eff.name}")
            if not accepted:
                break
            # the kept step's piles read afresh: its evaluation was chosen for its lower
            # held-out error, which on the chaotic rows is partly its realisation's luck
            sv2, sev2 = fresh_piles(m_step, v, f"{eff.name} refined {rounds}", keep=False,
                                    profiles=prof)
            cand.setdefault("refined_from", []).append(a)
            cand["magnitude"] = a2
            cand["magnitude_sd"] = refit["magnitude_sd"]
            cand["parameters"] = theta2
            cand["verified"] = verified_record(sv2, sev2, np.array(refit["predicted_vector"]),
                                               theta2, prof)
        # the refinement steps this candidate did not take leave the count
        n_steps[0] -= 2 * refine_budget(cand) - (done[0] - ticks_before)
        cand["refinement"] = {"rounds": rounds, "accepted": len(cand.get("refined_from", [])),
                              "wall_s": time.perf_counter() - t_cand}
    stage_s["refinement"] = time.perf_counter() - t_stage

    base_rms = rms(z0[ih])
    verdict, best, rivals, at_bound = "no unmodelled effect detected", None, [], False
    ranked = sorted(verified, key=chi2_verified)
    if n_h == 0:
        verdict = "no held-out observables: nothing to attribute"
    elif not gated:
        verdict = ("no unmodelled effect detected: the held-out residuals of the re-calibrated "
                   f"model are consistent with noise (chi2 {chi2_gate:.1f}, {n_h} dof, "
                   f"p {p_base:.2g}; no candidate predicts a chi2 drop above "
                   f"{settings.detect_chi2:g})")
    elif ranked:
        top = ranked[0]
        gain = chi2_gate - chi2_verified(top)

        def bar(c: dict) -> float:
            return c["verified"]["naming_bar"]

        # the verified drop must clear the naming bar: detect_chi2 where the candidate and
        # the baseline share their realisations, more where their piles are each a fresh
        # one (``_naming_bar``)
        if gain > bar(top) and top["verified"]["held_out_rms"] < base_rms - \
                2.0 * top["loo_rms_sd"]:
            best = top
            unit = EFFECTS[top["effect"]].unit
            # a magnitude fitted at the top of the effect's range says only that it is at
            # least that large (seed 6's flattening at 1.04 was fitted at the bound, 1.5)
            hi = EFFECTS[top["effect"]].bounds[1]
            at_bound = not EFFECTS[top["effect"]].categorical and top["magnitude"] >= hi * 0.999
            bound = " (the top of its range: at least this much)" if at_bound else ""
            verdict = (f"{top['effect']} at magnitude {top['magnitude']:.3g} ({unit}){bound}: "
                       f"held-out RMS {base_rms:.2f} -> {top['verified']['held_out_rms']:.2f}"
                       f" (held-out chi2 drop {gain:.1f}, bar {bar(top):.1f})")
            # the others that explain the gap as well, within the bar one effect must clear
            # to be named over the baseline: these observations do not tell them apart
            rivals = [c["effect"] for c in ranked[1:]
                      if chi2_verified(c) - chi2_verified(top) <= bar(c)
                      and chi2_gate - chi2_verified(c) > bar(c)]
            if rivals:
                verdict += (f"; not told apart from {', '.join(rivals)} (verified held-out "
                            "chi2 within their naming bars)")
        else:
            verdict = ("no unmodelled effect detected among the candidates: the gap "
                       f"(held-out RMS {base_rms:.2f}, p {p_base:.2g}) is not explained by any "
                       "of them beyond noise")
    else:
        verdict = ("gap not explained: no candidate is identifiable from these observations "
                   f"(held-out RMS {base_rms:.2f}, p {p_base:.2g})")
    # the effects these observations cannot show at any magnitude in their range: on every
    # held-out observable the smallest detectable magnitude lies beyond the range (a switch:
    # beyond on). "None detected" says nothing of them (on `quick` the two angle methods
    # agree within 0.3 deg, so `angle_method` is one in every steel+stacking case of seed 8)
    blind = sorted(c["effect"] for c in candidates if _blind(c, EFFECTS[c["effect"]]))
    if best is None and blind and n_h:
        verdict += (f"; these observations cannot show {', '.join(blind)} at any magnitude "
                    "in its range (smallest detectable beyond it on every held-out "
                    "observable)")
    report = {
        "kind": "gap_diagnosis",
        "observations": [o.to_dict() for o in obs],
        "calibration": cal, "held_out": held, "parameters": params,
        "model": model.to_dict(),
        "where": where,
        "which": {"verdict": verdict, "best": best["effect"] if best else None,
                  "not_told_apart": rivals,
                  "magnitude": best["magnitude"] if best else None,
                  "magnitude_at_bound": at_bound,
                  "baseline_held_out_chi2": chi2_base, "baseline_p": p_base,
                  "baseline_held_out_chi2_correlated": chi2_gate,
                  "best_predicted_gain": best_predicted_gain, "gated": gated,
                  "blind_to": blind,
                  "candidates": candidates},
        "how_far": {
            "held_out_rms_before": base_rms,
            "held_out_rms_after": best["verified"]["held_out_rms"] if best else base_rms,
            "parameter_gap_before": {p: theta0[p] - given[p] for p in params},
            "parameter_gap_after": ({p: best["verified"]["parameters"][p] - given[p]
                                     for p in params} if best else None),
        },
        "settings": {"replicates": dict(settings.replicates), "seed": settings.seed,
                     "effects": effect_names, "ridge": settings.ridge},
        "wall_s": time.perf_counter() - t_start,
        "stage_s": stage_s,
    }
    tick("report")
    return report


def _fit_candidate(eff: Effect, S, S_se, y, s0, se0, lab_se, C_par, J, w, ridge, ic, ih,
                   params, settings: DiagnosisSettings, rng, eiv: _Eiv | None = None) -> dict:
    """Magnitude minimising the held-out chi-square with parameters re-calibrated on the
    calibration observables (all linear around the re-calibrated baseline). ``C_par`` is the
    held-out predictions' covariance from the re-calibrated parameters' error: the fit is a
    generalised least squares over the held-out rows with it, and lab and seed noise per row.
    The rows' standardised residuals (``held_out_rms``, leave-one-out) take its diagonal.
    ``s0`` (with its seed error ``se0``) is the linear model's value at the given parameters
    and magnitude 0: s(a, delta) = s0 + a S + J delta, with delta counted from the given point.

    ``eiv`` names the rows whose sensitivities are in good part seed noise (the stacking
    rows): there the linear model's own error, which grows with the magnitude, joins the
    covariance; the magnitude is fitted with each row weighted at the magnitude reached, and
    its predicted gain is the likelihood ratio, the chi-square drop less the rise of the
    log-determinant (``_Eiv``)."""
    par_var = np.zeros(len(y))
    par_var[ih] = np.diag(C_par)
    var0 = lab_se**2 + se0**2 + par_var
    C = np.diag(lab_se[ih]**2 + se0[ih]**2) + C_par
    lo, hi = eff.bounds
    n_h = int(ih.size)
    logdet_C = float(np.linalg.slogdet(C)[1]) if n_h else 0.0
    W_all = np.linalg.inv(C)
    # the held-out rows' positions within ih without each one (leave-one-out), and the
    # covariance of the rest with its inverse
    loo_pos = [np.array([u for u in range(n_h) if u != t], dtype=int) for t in range(n_h)]
    C_loo = [C[np.ix_(q, q)] for q in loo_pos]
    W_loo = [np.linalg.inv(c) if c.size else np.zeros((0, 0)) for c in C_loo]
    everything = np.arange(n_h)

    def line(S_: np.ndarray, s_: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The residual over all rows, affine in the magnitude (r(a) = r0 - a g, parameters
        re-calibrated at each a), and the linear model's own variance at a (zero without
        ``eiv``) as the coefficients of a quadratic in a."""
        d0 = recal_fn_generic(J, y - s_, w, ridge, ic, params)
        d1 = -recal_fn_generic(J, S_, w, ridge, ic, params)  # the re-calibration is linear
        r0 = y - s_ - (J @ d0 if params else 0.0)
        g = S_ + (J @ d1 if params else 0.0)
        q = eiv.variance(d0, d1) if eiv is not None else np.zeros((3, len(y)))
        return r0, g, q

    def var_at(q: np.ndarray, a) -> np.ndarray:
        """The linear model's own variance c0 + 2 a c1 + a^2 c2 (``a`` broadcasts)."""
        return q[0] + 2.0 * a * q[1] + a * a * q[2]

    def nll(a, r0h, gh, qh, Ch) -> np.ndarray:
        """Held-out chi-square and log-determinant at magnitudes ``a`` (an array), with
        the linear model's variance at each added on the diagonal."""
        a = np.atleast_1d(np.asarray(a, dtype=float))[:, None]
        r = r0h - a * gh
        M = Ch + var_at(qh, a)[:, :, None] * np.eye(len(r0h))
        chi2 = np.einsum("gi,gi->g", r, np.linalg.solve(M, r[..., None])[..., 0])
        return chi2, np.linalg.slogdet(M)[1]

    def best_a(ln, pos, W, Cp) -> float:
        r0, g, q = ln
        ih_p = ih[pos]
        r0h, gh = r0[ih_p], g[ih_p]
        gg = float(gh @ W @ gh)
        a_gls = float(min(max(float(gh @ W @ r0h) / gg, lo), hi)) if gg > 0 else 0.0
        qh = q[:, ih_p]
        if not np.any(qh):
            return a_gls  # chi-square affine in a: the closed form
        # the same fit with each row weighted by its variance at the magnitude reached, until
        # the magnitude settles (iteratively reweighted). Not the likelihood's maximum: that
        # would let a magnitude make its own prediction uncertain where the lab disagrees
        # with it (a faster lift, wrong in sign, fitted at 0.125 m/s because its noisy
        # signature then covered the 10 deg gap)
        a = a_gls
        for _ in range(100):
            Wa = np.linalg.inv(Cp + np.diag(var_at(qh, a)))
            gg = float(gh @ Wa @ gh)
            a_new = float(min(max(float(gh @ Wa @ r0h) / gg, lo), hi)) if gg > 0 else 0.0
            if abs(a_new - a) <= 1e-9 * (hi - lo):
                a = a_new
                break
            a = a_new
        # a magnitude that explains the lab worse than none by the likelihood (its rise of
        # the log-determinant above its drop of the chi-square) is none
        chi2, ld = nll(np.array([0.0, a]), r0h, gh, qh, Cp)
        return a if chi2[1] + ld[1] < chi2[0] + ld[0] else 0.0

    def at(a: float, ln) -> tuple[np.ndarray, np.ndarray, float, float]:
        """Residual over all rows at a, the rows' variance (the diagonal), and the held-out
        chi-square and log-determinant."""
        r0, g, q = ln
        chi2, ld = nll(a, r0[ih], g[ih], q[:, ih], C) if n_h else (np.zeros(1), np.zeros(1))
        return r0 - a * g, var0 + var_at(q, a), float(chi2[0]), float(ld[0])

    ln_hat = line(S, s0)
    a_hat = best_a(ln_hat, everything, W_all, C)
    r_hat, var_hat, chi2, ld_hat = at(a_hat, ln_hat)
    _, _, chi2_0, ld_0 = at(0.0, ln_hat)
    z_fit = r_hat / np.sqrt(var_hat)
    # leave-one-out over the held-out observables
    loo = []
    for t, j in enumerate(ih):
        a_j = best_a(ln_hat, loo_pos[t], W_loo[t], C_loo[t]) if loo_pos[t].size else a_hat
        r_j, var_j, _, _ = at(a_j, ln_hat)
        loo.append(r_j[j] / math.sqrt(var_j[j]))
    loo_rms = float(np.sqrt(np.mean(np.square(loo)))) if loo else math.nan
    # seed-noise uncertainty: redraw the simulated baseline and signature within their se
    draws_rms, draws_a = [], []
    for _ in range(settings.mc_draws):
        s_d = s0 + rng.standard_normal(s0.size) * se0
        S_d = S + rng.standard_normal(S.size) * S_se
        ln_d = line(S_d, s_d)
        a_d = best_a(ln_d, everything, W_all, C)
        draws_a.append(a_d)
        r_d, var_d, _, _ = at(a_d, ln_d)
        draws_rms.append(float(np.sqrt(np.mean((r_d**2 / var_d)[ih]))))
    d = recal_fn_generic(J, y - s0 - a_hat * S, w, ridge, ic, params)
    theta0_delta = dict(zip(params, d.tolist(), strict=True))
    pred = s0 + a_hat * S + (J @ d if params else 0.0)
    return {
        "effect": eff.name, "magnitude": a_hat, "unit": eff.unit,
        "magnitude_sd": float(np.std(draws_a)),
        "held_out_rms": float(np.sqrt(np.mean(z_fit[ih] ** 2))) if n_h else math.nan,
        "held_out_chi2": chi2,
        # what the fitted magnitude gains over magnitude 0 in the linear model: the held-out
        # chi-square drop (with ``eiv``, the likelihood ratio: the drop less the rise of the
        # log-determinant). With no effect, chi2 with 1 dof at most
        "predicted_gain": (chi2_0 + ld_0) - (chi2 + ld_hat),
        "loo_rms": loo_rms, "loo_rms_sd": float(np.std(draws_rms)),
        # log-likelihood with the base covariance's log-determinant as its zero
        "evidence_bic": -0.5 * (chi2 + ld_hat - logdet_C) - 0.5 * math.log(max(n_h, 1)),
        "parameter_change": theta0_delta,
        "predicted_vector": pred.tolist(),
    }


@dataclass(frozen=True)
class _Eiv:
    """The linear model's own error where its sensitivities are seed noise in good part.

    On the stacking rows the finite differences (the parameter sensitivities ``J_se``, a
    candidate's signature ``S_se``) are taken between runs that diverge, a pile being chaotic,
    so their seed error is about what independent runs give; on the bench tests common random
    numbers make them far better than that bound, and they are left out (``rows`` marks the
    rows taken). The linear model was simulated at the parameter change ``delta_ref`` and
    magnitude ``a_ref``; away from there its prediction carries the variance
    sum_j (J_se (delta - delta_ref))^2 + (S_se (a - a_ref))^2, a quadratic in the magnitude
    once the parameters are re-calibrated along delta(a) = d0 + a d1. Without it a candidate
    whose re-calibration moves a parameter the angle reads through noise (seed 10's smoother:
    d angle / d e nut-steel -71 +- 75 deg per unit) is held to that noise as if it were a
    prediction."""

    J_se: np.ndarray
    S_se: np.ndarray
    rows: np.ndarray  # boolean, over all rows
    delta_ref: np.ndarray
    a_ref: float = 0.0

    def variance(self, d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
        """(3, rows) coefficients c0, c1, c2 of the variance c0 + 2 a c1 + a^2 c2."""
        m = self.rows.astype(float)
        j2 = (self.J_se**2) * m[:, None]
        s2 = (self.S_se**2) * m
        u = d0 - self.delta_ref
        return np.array([j2 @ (u * u) + self.a_ref**2 * s2,
                         j2 @ (u * d1) - self.a_ref * s2,
                         j2 @ (d1 * d1) + s2])


@dataclass
class _PileNoise:
    """Per-run variance of each stacking observation, pooled over the evaluations of one
    diagnosis (``evaluate(..., noise=)`` adds each evaluation's runs).

    A pile's seed scatter is a property of the test, about the same for every model a diagnosis
    simulates (as given, each parameter step, re-calibrated, each effect at its probe): in
    seed 700's case 2 the 18 evaluations' standard errors of the angle, backed out of the
    report, ran from 1.0 (the floor) to 3.4 deg about a pooled 1.8, as 3-dof estimates of one
    variance do, and 16 fresh runs of its baseline read a per-run sd of 4.0 deg. Each
    evaluation's own 4 runs give a 3-dof estimate, which put the baseline's angle se at the
    floor, 1.0, and its width's at 3.8 mm where its neighbour read 8.9 (docs/gap.md section 4).
    """

    ss: dict[str, float] = field(default_factory=dict)  # sum of squared deviations
    dof: dict[str, int] = field(default_factory=dict)
    runs: dict[str, int] = field(default_factory=dict)  # runs of one evaluation

    def add(self, key: str, values: Sequence[float]) -> None:
        v = np.asarray(values, dtype=float)
        v = v[np.isfinite(v)]
        if v.size < 2:
            return
        self.ss[key] = self.ss.get(key, 0.0) + float(np.sum((v - v.mean()) ** 2))
        self.dof[key] = self.dof.get(key, 0) + int(v.size) - 1
        self.runs[key] = int(v.size)

    def sd(self, key: str) -> float | None:
        """The pooled per-run sd, or None where no evaluation has fed the key."""
        n = self.dof.get(key, 0)
        return math.sqrt(self.ss[key] / n) if n else None


def _parameter_cov(J_h: np.ndarray, J_se_h: np.ndarray, cov: np.ndarray,
                   chaotic_h: np.ndarray) -> np.ndarray:
    """The held-out rows' covariance from the re-calibrated parameters' error: J_h Cov J_h'.
    A stacking row's (``chaotic_h``) sensitivities are finite differences between chaotic
    piles, known to their seed error J_se only: the parameters' error reaches the row through
    J +- J_se, which adds sum_j J_se_j^2 Cov_jj to its variance (errors in variables, as
    ``_Eiv`` adds for a candidate's move). In seed 700's case 2 (no effect) that is 0.44 deg^2
    on the angle beside its 4.6, and 10 mm^2 on the width beside 108."""
    C = J_h @ cov @ J_h.T
    C[np.diag_indices(len(C))] += np.where(chaotic_h, J_se_h**2 @ np.diag(cov), 0.0)
    return C


def _naming_bar(detect: float, rho: np.ndarray, draws: int = 50_000) -> float:
    """The verified held-out chi-square drop that one candidate with no effect exceeds as
    seldom as chi2 with 1 dof exceeds ``detect``, where the rows ``rho`` are unpaired.

    On a bench test the candidate and the baseline share their seeds (common random numbers)
    and the drop of a candidate with no effect is its fitted magnitude's, chi2 with 1 dof at
    most. A stacking row is a fresh realisation in each model (chaotic piles): the drop gains
    z_b^2 - z_c^2 there, mean 0 and variance 4 (1 - rho^2), the two standardised residuals
    sharing the lab's noise and the re-calibrated parameters' (rho their correlation). The
    bar is the (1 - p) quantile of chi2_1 plus those terms, p = P(chi2_1 > detect): the
    terms drawn (a fixed seed), chi2_1's tail taken exactly over them. With no unpaired row,
    or rows that move together (rho 1), it is ``detect``."""
    from scipy.optimize import brentq
    from scipy.stats import chi2

    rho = np.clip(np.asarray(rho, dtype=float), 0.0, 1.0)
    if rho.size == 0 or np.all(rho >= 1.0):
        return float(detect)
    p = chi2.sf(detect, 1)
    rng = np.random.default_rng(20261225)
    zb = rng.standard_normal((draws, rho.size))
    zc = rho * zb + np.sqrt(1.0 - rho**2) * rng.standard_normal((draws, rho.size))
    u = np.sum(zb**2 - zc**2, axis=1)

    def excess(t: float) -> float:
        return float(np.mean(chi2.sf(np.maximum(t - u, 0.0), 1))) - p

    hi = detect + 1.0
    while excess(hi) > 0:
        hi += 4.0 * math.sqrt(float(np.sum(4.0 * (1.0 - rho**2)))) + 1.0
    return float(brentq(excess, detect, hi, xtol=1e-3)) if excess(detect) > 0 else float(detect)


def recal_fn_generic(J, r, w, ridge, ic, params) -> np.ndarray:
    if not params:
        return np.zeros(0)
    return _solve_recal(J[ic], r[ic], w[ic], ridge)


def _split(resid: np.ndarray, lab_se: np.ndarray, sim_se: np.ndarray,
           surrogate: np.ndarray, par_var: np.ndarray | None = None) -> dict:
    """Mean square gap split into lab noise, seed noise, the re-calibrated parameters'
    error (held-out rows), surrogate error and the remainder (in units of the observables'
    own scales: each term divided by the combined noise)."""
    if resid.size == 0:
        return {}
    par_var = np.zeros_like(resid) if par_var is None else par_var
    sig2 = lab_se**2 + sim_se**2 + par_var
    total = float(np.mean(resid**2 / sig2))
    lab = float(np.mean(lab_se**2 / sig2))
    sim = float(np.mean(sim_se**2 / sig2))
    par = float(np.mean(par_var / sig2))
    sur = float(np.mean(surrogate**2 / sig2))
    return {"total": total, "lab_noise": lab, "sim_seed_noise": sim,
            "parameter_noise": par, "surrogate": sur,
            "remainder": max(0.0, total - lab - sim - par - sur),
            "note": "mean over observables of (residual / combined noise)^2; noise alone "
                    "gives lab + seed + parameter = 1 on average"}


def _chi2_sf(x: float, k: int) -> float:
    from scipy.stats import chi2

    return float(chi2.sf(x, k))

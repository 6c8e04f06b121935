"""Calibration benchmark: the study's recipe (rsm) and the Bayesian method (bayes) side by side.

    python benchmarks/bench_calibration.py                              # surrogate-bbd, 5 seeds
    python benchmarks/bench_calibration.py --simulator quick --seeds 1 --methods bayes
    python benchmarks/bench_calibration.py --json out.json              # the rows as JSON too
    python benchmarks/bench_calibration.py --simulator quick --methods bayes --jsonl bayes.jsonl
    python benchmarks/bench_calibration.py --report-only bayes.jsonl rsm.jsonl  # merge, print

``--jsonl FILE`` appends each (method, seed) row as one JSON line the moment it finishes, so
a long run killed part-way keeps its finished seeds, and methods or seeds (``--first-seed``)
can run as separate processes; ``--report-only FILES`` prints the table and the summary from
saved rows (``.jsonl`` or ``--json`` files). Each row records how it was made: simulator,
target, procedure seed, engine version and git commit, for ``quick`` the preset, protocol,
preset settings and contact model, and every simulation's run seed, parameters, response,
CPU and wall seconds.

Both methods run in-process on the same simulator and target, over ``--seeds`` procedure
seeds (seed s: the simulator's run seeds start at ``1_000_000 * s``; rsm's stages and bayes's
runs number their seeds from there, as the service does). Printed per method and seed:
simulations used (confirmations included), the confirmation mean and its 95 % Student-t
interval of the mean, whether that interval covers the target, CPU time (this process's,
GP fits included), wall time and, for the synthetic simulator, the true error (its noise-free
mean at the returned point minus the target); then per method the median simulations and the
success rate.

Simulators (``--simulator``):

- ``quick``: ``engine.api.run_stacking_angle`` on the quick preset, the study's measured
  parameters for everything that is not a factor (300 nuts generated, overflow protocol: about
  25-30 s of CPU a run on one core);
- ``quick-emulator``: a GP fitted to the stored ``quick`` runs of this benchmark (the rows in
  EMULATOR_ROWS that varied only the three bayes factors, 210 runs), its mean plus Gaussian
  noise of the runs' pooled pure-error sd (1.95 deg on 116 df): about a second a seed, for
  trying a procedure change over tens of seeds before spending real runs on it. On it the
  target lies at the edge of the box, as on ``quick`` itself: the mean is within tolerance of
  39.59 only along the low static-friction face (minimum 38.4 deg), and 0.6-0.8 deg above it
  at the high static-friction, low rolling-friction corner;
- ``surrogate-bbd``: a stated synthetic stand-in, the study's reduced Box-Behnken equation
  ``40.25 + 2.28 A + 0.57 B + 0.44 C + 0.62 A^2 - 0.73 B^2`` (A, B, C: nut-nut static friction,
  nut-nut rolling friction and nut-steel restitution coded on the study's Box-Behnken ranges
  0.4-0.6, 0.3-0.5, 0.40-0.52; the equation is extended outside them as it stands) plus
  Gaussian noise of sd 0.45 deg, the scatter of the study's five EDEM centre points (pure
  error 0.76 on 4 df: sd 0.44), or of sd ``--noise-sd`` (2.2 deg: the pooled sd of the
  confirmation replicates on ``quick``). The other parameters have no effect in it.

rsm is the study's recipe as ``service/domain/stages.py`` drives it, with the same defaults:
Plackett-Burman 12 over the eight screening factors, the three largest significant effects
(padded by |effect|), a 6-step steepest ascent centred on the design centre, a Box-Behnken of
17 runs on the step nearest the target, the quadratic model reduced backwards (alpha 0.05),
the optimum for the target nearest the design centre, 5 confirmation runs. bayes is
``engine.calib`` with its defaults (docs/calibration.md) over the three factors the study
found significant, on the ranges the study's screening and steepest ascent explored for them
(static friction 0.4-0.9, rolling friction 0.3-0.8, nut-steel restitution 0.2-0.7), the
tolerance the lab's own repeat sd (0.535 deg). A benchmark prints figures; it asserts nothing.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import statistics
import subprocess
import sys
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from engine import ENGINE_VERSION  # noqa: E402
from engine.calib import (  # noqa: E402
    BayesCalibration,
    BayesSettings,
    Target,
    run_calibration,
    t_interval,
)
from engine.doe.ascent import nearest_step, steepest_ascent  # noqa: E402
from engine.doe.designs import box_behnken, plackett_burman  # noqa: E402
from engine.doe.factors import Factor  # noqa: E402
from engine.doe.model import fit_model  # noqa: E402
from engine.doe.optimise import optimise_to_target  # noqa: E402
from engine.doe.reduce import reduce_backward  # noqa: E402
from engine.doe.screening import screening_analysis  # noqa: E402
from engine.doe.study_data import (  # noqa: E402
    STUDY_BBD_FACTORS,
    STUDY_SCREENING_FACTORS,
    STUDY_TARGET_ANGLE,
    STUDY_TARGET_SD,
)
from engine.params import STUDY_MEASURED  # noqa: E402

# a simulator returns the response and a record of how it was made (empty for the stand-in)
Simulator = Callable[[Mapping[str, float], int], tuple[float, dict[str, Any]]]
SEED_STRIDE = 1000  # as service/domain/stages.py: stage i's runs use seeds seed + i*1000 + run - 1
BAYES_FACTORS = [
    Factor("nut-nut.static_friction", 0.4, 0.9),
    Factor("nut-nut.rolling_friction", 0.3, 0.8),
    Factor("nut-steel.restitution", 0.2, 0.7),
]
BBD_NOISE_SD = 0.45


def surrogate_bbd_mean(parameters: Mapping[str, float]) -> float:
    a, b, c = (f.to_coded(float(parameters[f.name])) for f in STUDY_BBD_FACTORS)
    return 40.25 + 2.28 * a + 0.57 * b + 0.44 * c + 0.62 * a * a - 0.73 * b * b


def surrogate_bbd_with(noise_sd: float = BBD_NOISE_SD) -> Simulator:
    """The stand-in with Gaussian noise of sd ``noise_sd`` (deg)."""

    def surrogate_bbd(parameters: Mapping[str, float], seed: int) -> tuple[float, dict[str, Any]]:
        mean = surrogate_bbd_mean(parameters)
        return float(mean + np.random.default_rng(seed).normal(0.0, noise_sd)), {
            "noise_sd": noise_sd}

    return surrogate_bbd


def quick(parameters: Mapping[str, float], seed: int) -> tuple[float, dict[str, Any]]:
    from engine.api import run_stacking_angle

    r = run_stacking_angle({**STUDY_MEASURED, **parameters}, preset="quick", seed=seed)
    return float(r.angle_deg), {"engine_version": r.engine_version, "preset": r.preset,
                                "protocol": r.protocol, "preset_settings": r.preset_settings,
                                "model_spec": r.model_spec}


# the emulator's data, fixed: rows stored later (quick_bayes3/4, quick_rsm_seed4) stay out, so
# that the emulator does not change when a benchmark adds rows
EMULATOR_ROWS = ("quick_bayes.jsonl", "quick_bayes2.jsonl", "quick_rsm.jsonl")


class Emulator(NamedTuple):
    gp: Any  # sklearn GaussianProcessRegressor on the coded bayes factors
    runs: int  # the stored runs it was fitted to
    noise_sd: float  # their pooled pure error, deg
    noise_df: int


@functools.cache
def quick_emulator_fit() -> Emulator:
    """A scikit-learn GP fitted to every stored ``quick`` run in ``benchmarks/results``
    (EMULATOR_ROWS) that varied only the three bayes factors, inside their box. Its GP is
    scikit-learn's, not ``engine.calib``'s, so that the emulator stays the same whatever
    version of the procedure runs on it: a constant times an anisotropic Matern 5/2 kernel on
    the coded factors, fitted by maximum likelihood, plus a white-noise term fixed at the runs'
    pooled pure-error variance (the replicate groups: runs at the same setting)."""
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    from engine.calib.surrogate import pure_error, replicate_groups

    names = [f.name for f in BAYES_FACTORS]
    x, y = [], []
    for row in load_rows([ROOT / "benchmarks" / "results" / n for n in EMULATOR_ROWS]):
        for run in row["runs"]:
            p = run["parameters"]
            others = all(abs(p[k] - v) < 1e-9 for k, v in STUDY_MEASURED.items()
                         if k not in names)
            inside = all(f.low - 1e-9 <= p[f.name] <= f.high + 1e-9 for f in BAYES_FACTORS)
            if others and inside:
                x.append([f.to_coded(float(p[f.name])) for f in BAYES_FACTORS])
                y.append(float(run["response"]))
    xa, ya = np.array(x), np.array(y)
    noise_var, df, _ = pure_error(ya, replicate_groups(xa))
    assert noise_var is not None
    kernel = (ConstantKernel(1.0, (1e-2, 1e2))
              * Matern(length_scale=np.ones(len(names)), length_scale_bounds=(0.05, 5.0), nu=2.5)
              + WhiteKernel(noise_var / float(np.std(ya)) ** 2, noise_level_bounds="fixed"))
    with warnings.catch_warnings():  # e's length-scale sits at its cap: nearly flat
        warnings.simplefilter("ignore", ConvergenceWarning)
        gp = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=4,
                                      random_state=0).fit(xa, ya)
    return Emulator(gp, len(ya), math.sqrt(noise_var), df)


def quick_emulator_mean(parameters: Mapping[str, float]) -> float:
    x = np.array([[f.to_coded(float(parameters[f.name])) for f in BAYES_FACTORS]])
    return float(quick_emulator_fit().gp.predict(x)[0])


def quick_emulator(parameters: Mapping[str, float], seed: int) -> tuple[float, dict[str, Any]]:
    em = quick_emulator_fit()
    y = quick_emulator_mean(parameters) + np.random.default_rng(seed).normal(0.0, em.noise_sd)
    return float(y), {"noise_sd": em.noise_sd, "emulator_runs": em.runs,
                      "emulator_pure_error_df": em.noise_df}


SIMULATORS: dict[str, Simulator] = {"surrogate-bbd": surrogate_bbd_with(), "quick": quick,
                                    "quick-emulator": quick_emulator}
# the noise-free mean of the synthetic simulators, for the true error at the returned point
TRUE_MEANS: dict[str, Callable[[Mapping[str, float]], float]] = {
    "surrogate-bbd": surrogate_bbd_mean, "quick-emulator": quick_emulator_mean}


class Counter:
    """Counts the simulations and keeps each one's seed, parameters, response and times."""

    def __init__(self, sim: Simulator, label: str = "") -> None:
        self.sim, self.n, self.label = sim, 0, label
        self.runs: list[dict[str, Any]] = []
        self.made: dict[str, Any] = {}  # the simulator's record of the first run

    def __call__(self, parameters: Mapping[str, float], seed: int) -> float:
        self.n += 1
        c0, t0 = time.process_time(), time.perf_counter()
        y, made = self.sim(parameters, seed)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        self.made = self.made or made
        self.runs.append({"seed": seed, "parameters": {**STUDY_MEASURED, **parameters},
                          "response": y, "cpu_s": cpu, "wall_s": wall})
        if self.label:  # progress, for a long run's log
            print(f"  {self.label} sim {self.n}: seed {seed}, {y:.3f}, cpu {cpu:.1f} s, "
                  f"wall {wall:.1f} s", file=sys.stderr, flush=True)
        return y


# -- the study's recipe, in-process --------------------------------------------------------
def run_rsm(sim: Counter, target: float, seed: int, confirmations: int = 5) -> dict[str, Any]:
    base = dict(STUDY_MEASURED)

    def run_all(param_sets: list[dict[str, float]], stage: int) -> list[float]:
        return [sim(p, seed + stage * SEED_STRIDE + i) for i, p in enumerate(param_sets)]

    screening_names = {f.name for f in STUDY_SCREENING_FACTORS}
    fixed = {k: v for k, v in base.items() if k not in screening_names}
    pb = plackett_burman(STUDY_SCREENING_FACTORS, n_runs=12, seed=None, fixed=fixed)
    y = run_all(pb.parameter_sets(), 0)
    scr = screening_analysis(pb.with_response("angle", y), "angle", alpha=0.05)
    by_effect = [scr.factor_names[j] for j in np.argsort(-np.abs(scr.effects))]
    chosen = [n for n in by_effect if n in scr.significant][:3]
    chosen += [n for n in by_effect if n not in chosen][: 3 - len(chosen)]
    factors = [f for f in scr.factors or [] if f.name in chosen]

    n_steps = 6
    base_step = 2.0 / (n_steps - 1)
    probe = steepest_ascent(factors, scr, base_step=base_step, n_steps=1)
    half = (n_steps - 1) / 2.0
    start = {f.name: f.center - probe.step[f.name] * half for f in factors}
    plan = steepest_ascent(factors, scr, start=start, base_step=base_step, n_steps=n_steps,
                           fixed=fixed)
    y_path = run_all(plan.parameter_sets(), 1)
    choice = nearest_step(plan, y_path, target)

    held = {k: v for k, v in plan.fixed.items() if k not in {f.name for f in factors}}
    bbd = box_behnken(choice.next_factors, center=5, seed=None, fixed=held)
    y_bbd = run_all(bbd.parameter_sets(), 2)
    full = fit_model(bbd.with_response("angle", y_bbd), "angle", "quadratic", alpha=0.05)
    model = reduce_backward(full, alpha=0.05, hierarchy=True)
    opt = optimise_to_target(model, target, n_samples=400)
    point = {**held, **(opt.natural or {})}
    angles = [sim(point, seed + 4 * SEED_STRIDE + i) for i in range(confirmations)]
    return {"point": opt.natural, "angles": angles}


# --bayes-factors screening: the study's eight screening factors (nut-steel restitution over
# 0.2-0.7 as for three), screening folded into the search; a budget of 30 for the larger start
SCREENING_FACTORS = [f if f.name != "nut-steel.restitution" else Factor(f.name, 0.2, 0.7)
                     for f in STUDY_SCREENING_FACTORS]
BAYES_SETUPS = {"three": (BAYES_FACTORS, 24), "screening": (SCREENING_FACTORS, 30)}


def run_bayes(sim: Counter, target: float, seed: int, setup: str = "three") -> dict[str, Any]:
    factors, budget = BAYES_SETUPS[setup]
    cal = BayesCalibration(factors, [Target("angle_deg", target, STUDY_TARGET_SD)],
                           BayesSettings(seed=seed, max_simulations=budget))

    def observe(point: Mapping[str, float], run_seed: int) -> dict[str, float]:
        return {"angle_deg": sim(point, run_seed)}

    res = run_calibration(cal, observe, seed=seed)
    conf = res.confirmations[-1] if res.confirmations else None
    angles = [] if conf is None else [o.values["angle_deg"] for o in cal.observations
                                      if o.purpose == "confirmation" and o.batch == conf.batch]
    point = conf.point if conf is not None else res.recommended["point"]  # what was confirmed
    return {"point": {f.name: point[f.name] for f in BAYES_FACTORS},
            "angles": angles, "status": res.status,
            "set_spread": res.equivalent_set["spread"],
            "no_effect": [f["name"] for f in res.factor_effects if f["no_effect"]],
            "warnings": res.warnings}


def git_commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


HEADER = (f"{'method':<7}{'seed':>5}{'sims':>6}{'conf mean':>11}{'95 % interval':>22}"
          f"{'covers':>8}{'cpu s':>9}{'wall s':>9}{'true err':>10}  point")


def print_row(row: Mapping[str, Any]) -> None:
    pt = ", ".join(f"{v:.3f}" for v in (row["point"] or {}).values())
    print(f"{row['method']:<7}{row['seed']:>5}{row['simulations']:>6}{row['mean']:>11.3f}   "
          f"[{row['low']:>7.3f}, {row['high']:>7.3f}]{'yes' if row['covers'] else 'no':>8}"
          f"{row.get('cpu_s', math.nan):>9.1f}{row['wall_s']:>9.1f}{row['true_error']:>10.3f}"
          f"  ({pt})", flush=True)
    for w in row.get("warnings", []):
        print(f"{'':12}warning: {w}")


def print_summary(rows: list[dict[str, Any]], methods: list[str], target: float) -> None:
    print()
    for method in methods:
        rs = [r for r in rows if r["method"] == method]
        if not rs:
            print(f"{method}: no finished seed")
            continue
        ok = sum(r["covers"] for r in rs)
        truth = ""  # the synthetic stand-in's interval against its noise-free mean at the point
        if all(r.get("covers_truth") is not None for r in rs):
            truth = (f"covers the true mean at its point in "
                     f"{sum(bool(r['covers_truth']) for r in rs)}/{len(rs)}, ")
        print(f"{method}: median simulations {statistics.median(r['simulations'] for r in rs):g}"
              f", confirmation interval covers the target in {ok}/{len(rs)}, median "
              f"|mean - target| {statistics.median(abs(r['mean'] - target) for r in rs):.3f}"
              f" deg, median interval width "
              f"{statistics.median(r['high'] - r['low'] for r in rs):.3f} deg, {truth}"
              f"total cpu {sum(r.get('cpu_s', math.nan) for r in rs):.1f} s, "
              f"total wall {sum(r['wall_s'] for r in rs):.1f} s")


def load_rows(paths: list[Path]) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for path in paths:
        text = path.read_text()
        if path.suffix == ".jsonl":
            rows += [json.loads(line) for line in text.splitlines() if line.strip()]
        else:
            rows += json.loads(text)
    return rows


def report(paths: list[Path]) -> int:
    rows = load_rows(paths)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    for key in ("simulator", "target"):
        values = {r.get(key) for r in rows}
        if len(values) > 1:
            print(f"warning: the rows mix {key}s: {sorted(map(str, values))}")
    target = rows[0]["target"] if rows else math.nan
    print(f"simulator {rows[0].get('simulator') if rows else '?'}, target {target:g} deg, "
          f"{len(rows)} rows from {', '.join(map(str, paths))}")
    print(HEADER)
    for row in sorted(rows, key=lambda r: (methods.index(r["method"]), r["seed"])):
        print_row(row)
    print_summary(rows, methods, target)
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--simulator", choices=sorted(SIMULATORS), default="surrogate-bbd")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="procedure seeds first-seed .. first-seed + seeds - 1")
    ap.add_argument("--methods", default="rsm,bayes")
    ap.add_argument("--target", type=float, default=STUDY_TARGET_ANGLE)
    ap.add_argument("--noise-sd", type=float, default=BBD_NOISE_SD,
                    help="surrogate-bbd's run-to-run sd (deg); 2.2 is quick's measured scatter")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--jsonl", type=Path, default=None,
                    help="append each (method, seed) row to this file as soon as it finishes")
    ap.add_argument("--report-only", type=Path, nargs="+", default=None, metavar="FILE",
                    help="run nothing: print the table and summary from saved rows")
    ap.add_argument("--bayes-factors", choices=sorted(BAYES_SETUPS), default="three",
                    help="bayes over the three significant factors, or all eight screening "
                         "factors (screening folded in)")
    args = ap.parse_args(argv)
    if args.report_only:
        return report(args.report_only)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    commit = git_commit()
    noise = f", noise sd {args.noise_sd:g} deg" if args.simulator == "surrogate-bbd" else ""
    print(f"simulator {args.simulator}{noise}, target {args.target:g} deg, seeds "
          f"{seeds[0]}..{seeds[-1]}")
    print(HEADER)
    rows = []
    for method in methods:
        for s in seeds:
            simulator = (surrogate_bbd_with(args.noise_sd) if args.simulator == "surrogate-bbd"
                         else SIMULATORS[args.simulator])
            sim = Counter(simulator, label=f"{method} seed {s}")
            c0, t0 = time.process_time(), time.perf_counter()
            if method == "rsm":
                out = run_rsm(sim, args.target, 1_000_000 * s)
            else:
                out = run_bayes(sim, args.target, 1_000_000 * s, args.bayes_factors)
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
            mean, sd, lo, hi = t_interval(out["angles"]) if out["angles"] else (math.nan,) * 4
            covers = bool(lo <= args.target <= hi)
            # known for the synthetic stand-in: its noise-free mean at the confirmation's
            # setting (the last run's full parameter set), minus the target
            truth = math.nan
            if args.simulator in TRUE_MEANS and out["angles"]:
                truth = TRUE_MEANS[args.simulator](sim.runs[-1]["parameters"]) - args.target
            covers_truth = bool(lo <= args.target + truth <= hi) if math.isfinite(truth) else None
            made = {"simulator": args.simulator, "target": args.target,
                    "procedure_seed": 1_000_000 * s, "engine_version": ENGINE_VERSION,
                    "git_commit": commit, "bayes_factors": args.bayes_factors,
                    **sim.made, "runs": sim.runs}
            row = {"method": method, "seed": s, "simulations": sim.n, "mean": mean, "sd": sd,
                   "low": lo, "high": hi, "covers": covers, "cpu_s": cpu, "wall_s": wall,
                   "true_error": truth, "covers_truth": covers_truth, **out, **made}
            rows.append(row)
            print_row(row)
            if args.jsonl is not None:
                with args.jsonl.open("a") as f:
                    f.write(json.dumps(row, default=float) + "\n")
    print_summary(rows, methods, args.target)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

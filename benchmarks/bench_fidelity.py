"""How closely demcal's stacking test reproduces the study's EDEM runs (a benchmark, not a test).

Runs the study's 17 Box-Behnken settings (docs/study.md section 4; the other factors at the
steepest-ascent hold values) with replicates, and optionally the study's optimum, then prints:

- per setting: EDEM's angle, demcal's mean, sd and n for each measurement method;
- RMSE, bias and Pearson r of demcal's means against EDEM's 17 angles;
- the quadratic fit of demcal's own 17 means: R^2, the coded coefficients, the largest term;
- the per-run sd at the centre point (all its seeds);
- at the optimum (0.50, 0.36, 0.42): the mean of its seeds against EDEM's verified 41.12.

Every run's result JSON and final state are kept under ``--out`` (one folder per run), and
results already there are reused, so a benchmark can be extended with more seeds and the
measurement can be redone on stored piles (``--remeasure``).

    python benchmarks/bench_fidelity.py --preset paper --replicates 2 --jobs 2 --optimum 10
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from engine.doe.study_data import (
    STUDY_ASCENT_HOLD,
    STUDY_BBD_FACTORS,
    STUDY_BBD_RUNS,
    STUDY_OPTIMUM,
    STUDY_VERIFICATION_MEAN,
)

METHODS = ("silhouette", "surface", "height_ratio")


def bbd_parameters(i: int) -> dict[str, float]:
    """Natural parameters of Box-Behnken run i (0-based) of the study."""
    p = dict(STUDY_ASCENT_HOLD)
    for f, c in zip(STUDY_BBD_FACTORS, STUDY_BBD_RUNS[i, :3], strict=True):
        p[f.name] = float(f.low + (c + 1) / 2 * (f.high - f.low))
    return p


def _task(label: str, params: dict, seed: int, preset: str, model: dict, overrides: dict,
          out: str) -> dict:
    from engine.api import run_stacking_angle

    folder = Path(out) / f"{label}_s{seed}"
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    r = run_stacking_angle(params, preset=preset, seed=seed, model=model or None,
                           overrides=overrides or None, out_dir=folder)
    row = {
        "label": label, "seed": seed, "parameters": params,
        "silhouette": r.silhouette.mean_deg, "surface": r.surface.mean_deg,
        "height_ratio": r.height_ratio_angle_deg, "n_in_pile": r.n_in_pile,
        "n_spilled": r.n_spilled, "n_on_tube": r.n_on_tube, "pile_height_mm": r.pile_height_mm,
        "n_generated": r.n_generated, "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - cpu0, "protocol": r.protocol,
        "stages": [(s.name, s.end_reason, s.sim_time_s, s.wall_s) for s in r.stages],
    }
    (folder / "row.json").write_text(json.dumps(row))
    return row


def remeasure(folder: Path, **kw) -> dict | None:
    """Measure a stored pile again (for comparing measurement choices without rerunning)."""
    from engine.measure.repose import measure_pile

    state = folder / "final_state.npz"
    if not state.exists():
        return None
    z = np.load(state)
    m = measure_pile(z["sphere_pos"], z["sphere_radius"], z["sphere_body"], **kw)
    return {"silhouette": m.silhouette.mean_deg, "surface": m.surface.mean_deg,
            "height_ratio": m.height_ratio_angle_deg}


def summarise(rows: list[dict], label: str, method: str) -> tuple[float, float, int]:
    vals = np.array([r[method] for r in rows if r["label"] == label and
                     math.isfinite(r[method])])
    if vals.size == 0:
        return math.nan, math.nan, 0
    sd = float(vals.std(ddof=1)) if vals.size > 1 else math.nan
    return float(vals.mean()), sd, int(vals.size)


def noise_split(rows: list[dict], method: str, means: np.ndarray, edem: np.ndarray,
                coded: np.ndarray) -> str:
    """How much of the RMSE and of the linear coefficients is replicate noise.

    The per-run sd pooled over the settings (s_p) makes each mean's error s_p^2 / n_i, so
    replicate noise alone gives an RMSE of sqrt(mean(s_p^2 / n_i)) against a noiseless
    reference; EDEM's own runs scatter too (the sd of its five centre runs). What is left of the
    RMSE after both is the systematic part. The coded linear coefficients of the quadratic fit
    of the means get their standard errors the same way (EDEM's from its centre sd).
    """
    from engine.doe.terms import model_matrix, model_terms, term_name

    values = [np.array([r[method] for r in rows if r["label"] == f"bbd{i + 1:02d}"
                        and math.isfinite(r[method])]) for i in range(len(edem))]
    n = np.array([v.size for v in values])
    ss = sum(float(np.sum((v - v.mean()) ** 2)) for v in values if v.size > 1)
    dof = int(np.sum(np.maximum(n - 1, 0)))
    if dof == 0 or np.any(n == 0):
        return ""
    s_p = math.sqrt(ss / dof)
    centre = [i for i in range(len(edem)) if not np.any(coded[i])]
    s_edem = float(np.std(edem[centre], ddof=1))
    rmse = float(np.sqrt(np.mean((means - edem) ** 2)))
    noise = float(np.sqrt(np.mean(s_p**2 / n)))
    systematic = math.sqrt(max(rmse**2 - noise**2 - s_edem**2, 0.0))
    terms = model_terms("quadratic", 3)
    X = model_matrix(coded, terms)
    H = np.linalg.solve(X.T @ X, X.T)  # coefficients = H @ y
    column = {term_name(t): j for j, t in enumerate(terms)}
    b_demcal, b_edem = H @ means, H @ edem
    se_demcal = s_p * np.sqrt(np.sum(H**2 / n, axis=1))
    se_edem = s_edem * np.sqrt(np.sum(H**2, axis=1))
    lines = [f"{'':12s} replicate noise: pooled per-run sd {s_p:.2f} ({dof} df); it alone "
             f"gives RMSE {noise:.2f}, EDEM's centre sd {s_edem:.2f}; systematic part "
             f"{systematic:.2f}"]
    for name in ("A", "B", "C"):
        j = column[name]
        z = (b_demcal[j] - b_edem[j]) / math.hypot(se_demcal[j], se_edem[j])
        lines.append(f"{'':12s} {name}: demcal {b_demcal[j]:+.2f} +- {se_demcal[j]:.2f}, EDEM "
                     f"{b_edem[j]:+.2f} +- {se_edem[j]:.2f}, difference {z:+.1f} se")
    return "\n".join(lines)


def report(rows: list[dict], n_runs: int, opt_seeds: int) -> None:
    from engine.doe.model import fit_model

    edem = STUDY_BBD_RUNS[:, 3]
    coded = STUDY_BBD_RUNS[:, :3]
    centre = [i for i in range(n_runs) if not np.any(coded[i])]
    print(f"\n{len(rows)} runs; means per Box-Behnken run (EDEM | demcal mean (sd, n) per method)")
    print("run  X4 X5 X6   EDEM | " + " | ".join(f"{m:>18s}" for m in METHODS))
    means = {m: np.full(n_runs, math.nan) for m in METHODS}
    for i in range(n_runs):
        cells = []
        for m in METHODS:
            mean, sd, n = summarise(rows, f"bbd{i + 1:02d}", m)
            means[m][i] = mean
            cells.append(f"{mean:6.2f} ({sd:4.2f}, {n:2d})")
        c = coded[i]
        print(f"{i + 1:3d} {c[0]:3.0f} {c[1]:2.0f} {c[2]:2.0f}  {edem[i]:5.2f} | "
              + " | ".join(f"{x:>18s}" for x in cells))
    print("\nmethod        RMSE  bias  Pearson r   own quadratic R^2  largest coef   "
          "centre per-run sd (n)")
    for m in METHODS:
        y = means[m]
        ok = np.isfinite(y)
        if ok.sum() < 3:
            continue
        d = y[ok] - edem[ok]
        rmse, bias = float(np.sqrt(np.mean(d**2))), float(np.mean(d))
        r = float(np.corrcoef(y[ok], edem[ok])[0, 1])
        r2, largest = math.nan, "-"
        if ok.all():
            fit = fit_model(coded, y, "quadratic", factor_names=["A", "B", "C"])
            r2 = fit.statistics.r2
            coefs = {c.term: c.estimate for c in fit.coefficients if c.term != "Intercept"}
            largest = max(coefs, key=lambda k: abs(coefs[k]))
            eq = fit.equation_coded(2)
        cvals = np.array([row[m] for row in rows
                          if row["label"] in {f"bbd{i + 1:02d}" for i in centre}
                          and math.isfinite(row[m])])
        csd = float(cvals.std(ddof=1)) if cvals.size > 1 else math.nan
        print(f"{m:12s} {rmse:5.2f} {bias:+5.2f}  {r:9.3f}   {r2:17.3f}  {largest:>12s}   "
              f"{csd:5.2f} ({cvals.size})")
        if ok.all():
            print(f"{'':12s} fit: {eq}")
            split = noise_split(rows, m, y, edem, coded)
            if split:
                print(split)
    if opt_seeds:
        print(f"\noptimum (0.50, 0.36, 0.42), EDEM verified {STUDY_VERIFICATION_MEAN}:")
        for m in METHODS:
            mean, sd, n = summarise(rows, "optimum", m)
            print(f"  {m:12s} mean {mean:6.2f}  sd {sd:4.2f}  n {n}  "
                  f"diff {mean - STUDY_VERIFICATION_MEAN:+5.2f}")
    walls = np.array([r["wall_s"] for r in rows])
    cpus = np.array([r.get("cpu_s", math.nan) for r in rows])
    print(f"\nwall per run: median {np.median(walls):.1f} s (min {walls.min():.1f}, max "
          f"{walls.max():.1f}); CPU per run median {np.nanmedian(cpus):.1f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--replicates", type=int, default=1, help="seeds per Box-Behnken run")
    ap.add_argument("--replicate-from", type=int, default=0,
                    help="run replicates from this index on (lower ones are run elsewhere)")
    ap.add_argument("--optimum", type=int, default=0, help="seeds at the study's optimum")
    ap.add_argument("--optimum-from", type=int, default=0,
                    help="first optimum seed index to run (extend a stored benchmark)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--runs", default="", help="comma-separated run numbers (default all 17)")
    ap.add_argument("--model", action="append", default=[], metavar="SLOT=VARIANT")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="SETTING=VALUE")
    ap.add_argument("--out", default="bench_fidelity_out")
    ap.add_argument("--remeasure", action="store_true",
                    help="measure the stored piles again instead of using stored angles")
    ap.add_argument("--report-only", action="store_true",
                    help="print the figures of the stored runs, run nothing")
    ap.add_argument("--flank-window", default="0.15,0.85", metavar="LO,HI",
                    help="silhouette window used by --remeasure, fractions of the distance to "
                         "the toe (docs/stacking.md, 'What sets the slope')")
    ap.add_argument("--flank-from", default="axis", choices=("axis", "crest"),
                    help="silhouette flank reference used by --remeasure")
    args = ap.parse_args()

    model = dict(kv.split("=", 1) for kv in args.model)
    overrides: dict[str, object] = {}
    for kv in args.overrides:
        k, v = kv.split("=", 1)
        try:
            overrides[k] = json.loads(v)
        except json.JSONDecodeError:
            overrides[k] = v
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(
        {"preset": args.preset, "model": model, "overrides": overrides}))
    n_runs = len(STUDY_BBD_RUNS)
    runs = [int(x) for x in args.runs.split(",")] if args.runs else list(range(1, n_runs + 1))
    tasks = []
    for i in runs:
        for j in range(args.replicate_from, args.replicates):
            tasks.append((f"bbd{i:02d}", bbd_parameters(i - 1), 1000 * i + j))
    for j in range(args.optimum_from, args.optimum):
        tasks.append(("optimum", {**STUDY_ASCENT_HOLD, **STUDY_OPTIMUM}, 50000 + j))
    rows, todo = [], []
    for label, params, seed in tasks:
        done = out / f"{label}_s{seed}" / "row.json"
        if done.exists():
            rows.append(json.loads(done.read_text()))
        elif not args.report_only:
            todo.append((label, params, seed))
    print(f"preset {args.preset}, model {model or 'default'}, overrides {overrides or 'none'}: "
          f"{len(rows)} stored, {len(todo)} to run on {args.jobs} process(es)", flush=True)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futs = [pool.submit(_task, lb, p, s, args.preset, model, overrides, str(out))
                for lb, p, s in todo]
        for k, fut in enumerate(as_completed(futs), 1):
            row = fut.result()
            rows.append(row)
            print(f"[{k}/{len(todo)} {time.perf_counter() - t0:6.0f} s] {row['label']} seed "
                  f"{row['seed']}: silhouette {row['silhouette']:.2f} surface "
                  f"{row['surface']:.2f} atan(2H/D) {row['height_ratio']:.2f} "
                  f"({row['n_in_pile']} in pile, {row['wall_s']:.0f} s)", flush=True)
    if args.remeasure:
        window = tuple(float(x) for x in args.flank_window.split(","))
        for row in rows:
            new = remeasure(out / f"{row['label']}_s{row['seed']}", flank_from=args.flank_from,
                            flank_window=window)
            if new:
                row.update(new)
    report(rows, n_runs, args.optimum)
    print(f"\n{time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()

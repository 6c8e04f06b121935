"""The study's stacking gap on the `paper` protocol: which model lets the directly measured
parameters reach the lab's 39.59 deg (a benchmark, not a test; docs/gap.md section 6).

    python benchmarks/bench_gap_study.py --seeds 5 --jsonl rows.jsonl     # run (resumable)
    python benchmarks/bench_gap_study.py --report-only rows.jsonl          # print the table

Each model is a parameter set plus at most one effect of the library (`engine.gap.effects`)
that reaches the stacking scene, run on the `paper` preset (500 nuts generated, the overflow
kept) over seeds 1..N. Every run's silhouette (headline) and surface angles are kept, so the
`angle_method` effect costs nothing: it is the surface column of the same piles. Printed per
model: n, mean +- sd and the standard error of the silhouette and surface angles, the
difference from the lab's 39.59 deg in units of its combined standard error (the lab's 20
repeats, sd 0.535, and the model's seeds), and the CPU per run. ``--jsonl`` appends each run as
it finishes, so a run stopped part-way keeps its rows and a second call runs only what is
missing.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from engine.params import STUDY_CALIBRATED, STUDY_MEASURED  # noqa: E402

LAB_MEAN, LAB_SD, LAB_N = 39.59, 0.535, 20

#: the values the virtual bench tests map the lab's bench readings to (docs/gap.md section 6:
#: `demcal gap diagnose --study --parameter-set study-measured`), the rest as measured
BENCH_MAPPED = {
    **STUDY_MEASURED,
    "nut-steel.restitution": 0.389,
    "nut-nut.restitution": 0.480,
    "nut-steel.static_friction": 0.577,
    "nut-nut.static_friction": 0.49,
    "nut-steel.rolling_friction": 0.456,
    "nut-nut.rolling_friction": 0.43,
}

# name -> (parameters, contact-model slots, preset overrides, what it is)
MODELS: dict[str, tuple[dict, dict, dict, str]] = {
    "measured": (STUDY_MEASURED, {}, {}, "the directly measured parameters (study section 2)"),
    "calibrated": (STUDY_CALIBRATED, {}, {}, "the study's calibrated optimum"),
    "bench-mapped": (BENCH_MAPPED, {}, {}, "the bench-test-mapped parameters"),
}
#: the library's effects that reach the stacking scene, each at its reference magnitude on the
#: measured parameters ("measured+EFFECT"); angle_method is the surface column of "measured"
STACKING_EFFECTS = ("lever", "rolling_form", "fill_protocol", "lift_speed", "flattened",
                    "smoother", "cohesion")


def effect_model(effect: str) -> tuple[dict, dict, dict, str]:
    """The measured parameters with one library effect at its reference magnitude, as the
    stacking scene takes it (engine.scenes.bench.stacking_overrides: clump, cohesion,
    protocol settings)."""
    from engine.gap.effects import EFFECTS
    from engine.scenes.bench import BenchModel, stacking_overrides

    eff = EFFECTS[effect]
    m = eff.apply(BenchModel(parameters=dict(STUDY_MEASURED)))
    return (STUDY_MEASURED, dict(m.model), stacking_overrides(m, "paper"),
            f"effect {effect} ({eff.reference:g} {eff.unit})")


for _name in STACKING_EFFECTS:
    MODELS[f"measured+{_name}"] = effect_model(_name)


def run_one(name: str, seed: int) -> dict:
    from engine.api import run_stacking_angle

    params, model, overrides, _ = MODELS[name]
    cpu, wall = time.process_time(), time.perf_counter()
    r = run_stacking_angle(params, preset="paper", seed=seed, model=model or None,
                           overrides=overrides or None)
    return {"model": name, "seed": seed, "silhouette": r.silhouette.mean_deg,
            "surface": r.surface.mean_deg, "n_in_pile": r.n_in_pile,
            "cpu_s": time.process_time() - cpu, "wall_s": time.perf_counter() - wall,
            "protocol": r.protocol, "engine_version": r.engine_version,
            "model_spec": r.model_spec}


def load(paths: list[str]) -> list[dict]:
    rows = []
    for p in paths:
        if Path(p).exists():
            rows += [json.loads(line) for line in Path(p).read_text().splitlines() if line]
    return rows


def report(rows: list[dict]) -> str:
    out = [f"lab: {LAB_MEAN} +- {LAB_SD} deg (n {LAB_N}); demcal `paper`, mean +- sd (se), "
           "z = (mean - lab) / combined se", "",
           "| model | n | silhouette | z | surface | z | CPU s/run |",
           "|---|---|---|---|---|---|---|"]
    for name in MODELS:
        mine = [r for r in rows if r["model"] == name]
        if not mine:
            continue
        cells = [name, str(len(mine))]
        for method in ("silhouette", "surface"):
            v = [r[method] for r in mine if math.isfinite(r[method])]
            m = statistics.fmean(v)
            sd = statistics.stdev(v) if len(v) > 1 else float("nan")
            se = sd / math.sqrt(len(v))
            z = (m - LAB_MEAN) / math.sqrt(se ** 2 + LAB_SD ** 2 / LAB_N)
            cells += [f"{m:.2f} +- {sd:.2f} ({se:.2f})", f"{z:+.1f}"]
        cells.append(f"{statistics.median(r['cpu_s'] for r in mine):.1f}")
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--jsonl", default="gap_study.jsonl")
    ap.add_argument("--report-only", nargs="*")
    args = ap.parse_args(argv)
    if args.report_only is not None:
        print(report(load(args.report_only or [args.jsonl])))
        return 0
    done = {(r["model"], r["seed"]) for r in load([args.jsonl])}
    todo = [(m, s) for s in range(1, args.seeds + 1) for m in args.models.split(",")
            if (m, s) not in done]
    for k, (name, seed) in enumerate(todo, 1):
        row = run_one(name, seed)
        with open(args.jsonl, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(f"[{k}/{len(todo)}] {name} seed {seed}: silhouette {row['silhouette']:.2f} "
              f"surface {row['surface']:.2f} ({row['cpu_s']:.0f} s CPU)", flush=True)
    print(report(load([args.jsonl])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

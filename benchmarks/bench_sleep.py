"""Do sleeping bodies change the stacking angle? Paired seeds with and without, one setting.

    python benchmarks/bench_sleep.py --preset paper --seeds 8 --rule speed --jobs 2

Runs the Box-Behnken centre point of the study (the other factors at the steepest-ascent hold
values) with seeds 1..N, each once without sleeping bodies and once with ``--speed`` /
``--time`` / ``--rule``, and prints per seed the angles and CPU times, then the paired
difference of each angle (mean, its standard error, the paired t-test's p), the two-sample
Kolmogorov-Smirnov p, the median CPU ratio and the wall time per simulated second of the fill
and the lift. A benchmark prints figures; it asserts nothing. ``--out FILE`` keeps the rows
(JSON lines).
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from bench_fidelity import bbd_parameters
from scipy import stats

CENTRE = 2  # Box-Behnken run 3 (0-based 2): the centre point


def _run(job: tuple[str, int, dict]) -> dict:
    from engine.api import run_stacking_angle

    preset, seed, overrides = job
    cpu0 = time.process_time()
    r = run_stacking_angle(bbd_parameters(CENTRE), preset=preset, seed=seed,
                           overrides=overrides or None)
    return {"seed": seed, "overrides": overrides, "silhouette": r.silhouette.mean_deg,
            "surface": r.surface.mean_deg, "cpu_s": time.process_time() - cpu0,
            "stages": [(s.name, s.sim_time_s, s.wall_s) for s in r.stages]}


def _per_sim_second(rows: list[dict], stage: str) -> float:
    return float(np.median([w / t for r in rows for name, t, w in r["stages"]
                            if name == stage and t > 0]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--first", type=int, default=1, help="first seed (seeds first..first+N-1)")
    ap.add_argument("--speed", type=float, default=0.002, help="sleep_speed, m/s")
    ap.add_argument("--time", type=float, default=0.05, help="sleep_time, s")
    ap.add_argument("--rule", default="speed", help="sleep_rule: exact or speed")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", metavar="FILE")
    args = ap.parse_args(argv)
    sleep = {"sleep_speed": args.speed, "sleep_time": args.time, "sleep_rule": args.rule}
    seeds = range(args.first, args.first + args.seeds)
    jobs = [(args.preset, s, o) for s in seeds for o in ({}, sleep)]
    with ProcessPoolExecutor(args.jobs) as ex:
        rows = list(ex.map(_run, jobs))
    if args.out:
        Path(args.out).write_text("".join(json.dumps(r) + "\n" for r in rows))
    off = [r for r in rows if not r["overrides"]]
    on = [r for r in rows if r["overrides"]]
    print(f"{args.preset}, Box-Behnken centre, sleep {sleep}, seeds {seeds[0]}-{seeds[-1]}")
    print("seed  silhouette off / on   surface off / on   CPU s off / on")
    for a, b in zip(off, on, strict=True):
        print(f"{a['seed']:4d}  {a['silhouette']:7.2f} / {b['silhouette']:6.2f}   "
              f"{a['surface']:7.2f} / {b['surface']:6.2f}   {a['cpu_s']:6.1f} / {b['cpu_s']:5.1f}")
    for method in ("silhouette", "surface"):
        x = np.array([r[method] for r in off])
        y = np.array([r[method] for r in on])
        d = y - x
        print(f"{method}: off {x.mean():.2f} (sd {x.std(ddof=1):.2f}), on {y.mean():.2f} "
              f"(sd {y.std(ddof=1):.2f}); on - off {d.mean():+.2f} +- "
              f"{d.std(ddof=1) / np.sqrt(d.size):.2f} (paired t p = "
              f"{stats.ttest_rel(y, x).pvalue:.3f}); KS p = {stats.ks_2samp(x, y).pvalue:.3f}")
    cpu = np.median([r["cpu_s"] for r in on]) / np.median([r["cpu_s"] for r in off])
    print(f"CPU per run, median on / off: {cpu:.3f}")
    for stage in ("fill", "lift"):
        print(f"{stage}: wall s per simulated s, off {_per_sim_second(off, stage):.2f}, "
              f"on {_per_sim_second(on, stage):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

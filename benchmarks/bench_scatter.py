"""Where the run-to-run scatter of the stacking angle comes from (a benchmark, not a test).

Runs one setting (a Box-Behnken run of the study, default the centre) for several beds (seeds)
and, for each bed, several lifts: the same run to the bit up to the start of the lift, then
every free nut's velocity kicked by a random 1e-9 m/s (normal, per component; kick k = 0 is no
kick). A pile is chaotic, so a kick far below anything physical gives another realisation of
the lift from the same bed. Prints each bed's angles, the pooled within-bed sd (the lift's
share of the scatter) and the sd over the beds' unkicked runs.

    python benchmarks/bench_scatter.py --seeds 3000,9000 --kicks 5 --jobs 2

The kick is applied by the stacking scene's ``on_stage`` hook as the lift starts.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

KICK_MPS = 1e-9


def _run(run: int, preset: str, seed: int, kick: int, model: dict) -> dict:
    from bench_fidelity import bbd_parameters

    from engine.api import warm_up
    from engine.scenes.stacking import run_stacking

    warm_up()

    def kick_the_bed(stage, sim):
        if kick > 0 and stage == "lift":
            rng = np.random.default_rng(kick)
            free = sim.free()
            sim.b_vel[free] += rng.normal(scale=KICK_MPS, size=(free.size, 3))

    t0 = time.perf_counter()
    r = run_stacking(bbd_parameters(run - 1), preset=preset, seed=seed, model=model or None,
                     on_stage=kick_the_bed)
    return {"run": run, "preset": preset, "seed": seed, "kick": kick, "model": r.model_spec,
            "kick_mps": KICK_MPS if kick else 0.0, "silhouette": r.silhouette.mean_deg,
            "surface": r.surface.mean_deg, "height_ratio": r.height_ratio_angle_deg,
            "n_spilled": r.n_spilled, "n_on_tube": r.n_on_tube, "n_in_pile": r.n_in_pile,
            "pile_height_mm": r.pile_height_mm, "engine_version": r.engine_version,
            "wall_s": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=int, default=3, help="Box-Behnken run (1-17; 3 = centre)")
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--seeds", default="3000,9000", help="the beds, comma-separated")
    ap.add_argument("--kicks", type=int, default=5, help="lifts per bed (the first unkicked)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--model", action="append", default=[], metavar="SLOT=VARIANT",
                    help="a contact sub-model variant (docs/engine.md), repeatable")
    ap.add_argument("--out", help="append the rows as JSON lines to this file")
    args = ap.parse_args(argv)
    if not 1 <= args.run <= 17:
        ap.error("--run must be 1-17")
    seeds = [int(s) for s in args.seeds.split(",")]
    model = dict(kv.split("=", 1) for kv in args.model)
    tasks = [(args.run, args.preset, s, k, model) for s in seeds for k in range(args.kicks)]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = list(pool.map(_run, *zip(*tasks, strict=True)))
    if args.out:
        with open(args.out, "a") as fh:
            for row in rows:
                fh.write(json.dumps(row) + "\n")
    for s in seeds:
        v = np.array([r["silhouette"] for r in rows if r["seed"] == s])
        sd = f"{float(v.std(ddof=1)):4.2f}" if v.size > 1 else "n/a"
        print(f"bed {s}: " + " ".join(f"{x:6.2f}" for x in v) + f"   mean {v.mean():6.2f} sd {sd}")
    # pooled over the beds, each weighted by its degrees of freedom
    df = len(rows) - len(seeds)
    first = np.array([r["silhouette"] for r in rows if r["kick"] == 0])
    between = f"{float(first.std(ddof=1)):.2f}" if first.size > 1 else "n/a"
    if df > 0:
        ss = sum(float(np.sum((v - v.mean()) ** 2)) for v in
                 (np.array([r["silhouette"] for r in rows if r["seed"] == s]) for s in seeds))
        print(f"silhouette: pooled within-bed sd (the lift alone) {math.sqrt(ss / df):.2f} deg "
              f"({df} df, {len(rows)} runs); sd of the {first.size} beds' unkicked runs "
              f"{between}")
    else:
        print(f"silhouette: one lift per bed, so no within-bed sd; sd of the {first.size} "
              f"beds' runs {between}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

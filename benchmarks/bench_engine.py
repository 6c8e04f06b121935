"""Engine speed benchmark: the stacking-angle presets and the LIGGGHTS peer deck's scene.

    python benchmarks/bench_engine.py                  # quick, paper, peer (full phases)
    python benchmarks/bench_engine.py --only peer --phases short
    python benchmarks/bench_engine.py --peer-log /tmp/peer/ms500.log   # LIGGGHTS figures too

Prints, per scenario: the warm-up time (numba compile or cache load, and the measurement's
imports), wall seconds per simulated second, sphere-steps per second, wall time per stage and
in total, and peak memory (ru_maxrss of the process that ran it: each scenario runs in its own
child process, so the figures do not mix).

``peer`` rebuilds ``shared/peers/liggghts/repose_ms.in`` with ``Simulation`` + ``Factory``:
steel plane z = 0, steel tube r = 40 mm h = 150 mm, 500 seven-sphere nut clumps inserted at
200/s (10 every 0.05 s) at random non-overlapping spots in r <= 39 mm, z 0.22-0.30 m, random
orientation, v = 0.5 m/s down; dt = 2.93e-5 s; phases 2.5 s insert, 1 s settle, 4 s lift at
0.05 m/s, 1 s settle (``--phases short``: 2.5 + 0.5 + 0.5 + 0). Bodies leaving the deck's
domain (|x|, |y| > 0.5 m, z outside [-0.01, 0.6] m) are removed, as LIGGGHTS loses them.
The deck's headline figure is sphere-steps per second over the phases after insertion; that is
the figure compared.

Timings are of the whole run with numba's cache warmed first (a two-body scene, and the
measurement's scipy modules loaded, as a worker does when it starts), so that time is reported
separately and never counted; ``--cold`` points numba at an empty cache so the
compile time is the real one. A benchmark prints figures; it never asserts a time limit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TAG = "BENCH-JSON "

# the deck's phases, s: insert, settle1, lift, settle2
PHASES = {"full": (2.5, 1.0, 4.0, 1.0), "short": (2.5, 0.5, 0.5, 0.0)}
PEER_DT = 2.93e-5  # s, 0.2 x Rayleigh of the 4 mm end sphere
PEER_N = 500


def peak_rss_mib() -> float:
    """Peak resident memory of this process, MiB (Linux reports ru_maxrss in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def warm() -> float:
    """Compile (or load from the disk cache) every kernel; returns the wall seconds taken."""
    t0 = time.perf_counter()
    from engine.api import warm_up

    warm_up()
    return time.perf_counter() - t0


# ----------------------------------------------------------------------------- presets


def bench_preset(preset: str, seed: int) -> dict:
    """One ``run_stacking_angle`` run of a preset with the study's calibrated parameters."""
    compile_s = warm()
    from engine.api import run_stacking_angle
    from engine.dem.templates import NUT_TEMPLATE

    t0 = time.perf_counter()
    r = run_stacking_angle(preset=preset, seed=seed)
    total = time.perf_counter() - t0
    sim_time = sum(s.sim_time_s for s in r.stages)
    stages = [{"name": s.name, "sim_s": s.sim_time_s, "wall_s": s.wall_s, "steps": s.steps,
               "end": s.end_reason} for s in r.stages]
    stages.append({"name": "measure+output", "sim_s": 0.0,
                   "wall_s": r.wall_s - sum(s.wall_s for s in r.stages), "steps": 0, "end": ""})
    # after the fill the count is fixed: spheres x steps / wall over those stages (approximate:
    # the few nuts removed during them are counted as present throughout)
    after = [s for s in r.stages if s.name != "fill"]
    spheres = NUT_TEMPLATE.n_spheres * (r.n_generated - r.n_removed)
    wall_after = sum(s.wall_s for s in after)
    return {
        "scenario": preset, "compile_s": compile_s, "total_wall_s": total,
        "sim_time_s": sim_time, "wall_per_sim_s": r.wall_s / sim_time, "steps": r.steps,
        "dt_s": r.dt_s, "sphere_steps_per_s": r.sphere_steps_per_s,
        "sphere_steps_per_s_after_fill": (spheres * sum(s.steps for s in after) / wall_after
                                          if wall_after > 0 else 0.0),
        "stages": stages, "n_bodies": r.n_generated, "n_in_pile": r.n_in_pile,
        "angle_deg": r.angle_deg, "peak_rss_mib": peak_rss_mib(),
    }


# ----------------------------------------------------------------------------- peer scene


def peer_simulation():
    """The deck's materials and walls: nut E 1.95e7, steel E 2.1e11, both nu 0.3 (G = E/2.6);
    e 0.35 nut-nut, 0.42 nut-steel; mu_s 0.5 / 0.55; rolling 0.36 nut-nut (EDEM type A; the
    deck's 0.72 for LIGGGHTS cdt, whose lever arm is R* = R/2) and 0.5 nut-steel. Every part of
    the law on: Hertz with its tail, Mindlin with history, Coulomb cap, type A rolling."""
    from engine.dem.materials import Material, PairProperties
    from engine.dem.simulation import Simulation

    nut = Material("nut", 875.4, 0.3, 1.95e7 / 2.6)
    steel = Material("steel", 7850.0, 0.3, 2.1e11 / 2.6)
    nn = PairProperties(restitution=0.35, static_friction=0.5, rolling_friction=0.36)
    ns = PairProperties(restitution=0.42, static_friction=0.55, rolling_friction=0.5)
    sim = Simulation([nut, steel], {("nut", "nut"): nn, ("nut", "steel"): ns,
                                    ("steel", "steel"): ns}, dt=PEER_DT,
                     model={"normal": "hertz", "tangential": "mindlin", "coulomb": "total",
                            "rolling": "type_a", "rolling_lever": "com"},
                     body_capacity=PEER_N)
    sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "steel")
    cylinder = sim.add_cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.04, 0.15, "steel")
    return sim, cylinder


def bench_peer(phases: str, seed: int) -> dict:
    import numpy as np

    compile_s = warm()
    from engine.dem import state as S
    from engine.dem.factory import CylinderRegion, Factory
    from engine.dem.templates import NUT_TEMPLATE

    t_ins, t_set1, t_lift, t_set2 = PHASES[phases]
    t0 = time.perf_counter()
    sim, cyl = peer_simulation()
    rng = np.random.default_rng(seed)
    factory = Factory(NUT_TEMPLATE, "nut", CylinderRegion(0.0, 0.0, 0.039, 0.22, 0.30),
                      velocity=(0.0, 0.0, -0.5))
    every = round(0.05 / sim.dt)  # steps between batches of 10 (200/s)
    lost = 0

    def drop_lost() -> None:
        nonlocal lost
        act = sim.active()
        p = sim.b_pos[act]
        out = act[(np.abs(p[:, 0]) > 0.5) | (np.abs(p[:, 1]) > 0.5) | (p[:, 2] < -0.01)
                  | (p[:, 2] > 0.6)]
        if out.size:
            sim.remove_bodies(out)
            lost += int(out.size)

    stages = []
    inserted = 0

    def phase(name: str, duration: float, insert: bool = False) -> None:
        nonlocal inserted
        w0, s0, ss0 = time.perf_counter(), sim.steps, sim.sphere_steps
        n_steps = round(duration / sim.dt)
        while sim.steps - s0 < n_steps:
            if insert and inserted < PEER_N and (sim.steps - s0) % every == 0:
                inserted += len(factory.insert(sim, min(10, PEER_N - inserted), rng))
            chunk = every - (sim.steps - s0) % every
            sim.run(min(chunk, n_steps - (sim.steps - s0)))
            drop_lost()
        stages.append({"name": name, "sim_s": (sim.steps - s0) * sim.dt,
                       "wall_s": time.perf_counter() - w0, "steps": sim.steps - s0,
                       "sphere_steps": sim.sphere_steps - ss0, "n_bodies": int(sim.active().size),
                       "end": "fixed time"})

    build_s = time.perf_counter() - t0
    phase("insert", t_ins, insert=True)
    phase("settle1", t_set1)
    sim.set_wall_velocity(cyl, (0.0, 0.0, 0.05))
    phase("lift", t_lift)
    sim.set_wall_velocity(cyl, (0.0, 0.0, 0.0))
    if t_set2 > 0:
        phase("settle2", t_set2)
    total = time.perf_counter() - t0
    after = stages[1:]
    wall_after = sum(s["wall_s"] for s in after)
    sim_time = sim.steps * sim.dt
    sp, sr, sb = sim.sphere_state()
    # clumps still up on the lifted tube (centre above its original rim), and the pile without
    act = sim.active()
    high = act[sim.b_pos[act, 2] > 0.16]
    low = ~np.isin(sb, high)
    return {
        "scenario": f"peer-{phases}", "compile_s": compile_s, "build_s": build_s,
        "total_wall_s": total, "sim_time_s": sim_time, "wall_per_sim_s": total / sim_time,
        "steps": sim.steps, "dt_s": sim.dt,
        "sphere_steps_per_s": sim.sphere_steps / total,
        "sphere_steps_per_s_after_fill": (sum(s["sphere_steps"] for s in after) / wall_after
                                          if wall_after > 0 else 0.0),
        "stages": stages, "n_bodies": inserted, "n_lost": lost,
        "n_on_plate": int(sim.active().size),
        "n_carried_up": int(high.size),
        "pile_top_mm": float((sp[low, 2] + sr[low]).max() * 1000) if low.any() else 0.0,
        "pair_rebuilds": int(sim.stats[S.STAT_REBUILDS]),
        "peak_rss_mib": peak_rss_mib(),
    }


# ----------------------------------------------------------------------------- LIGGGHTS log

_LOOP = re.compile(r"^Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")


def parse_liggghts_log(path: str | Path, dt: float = PEER_DT) -> dict:
    """Per-phase wall time, steps and atom-steps of a repose_ms.in log (its ``PHASE`` prints
    label the runs; atoms are the clumps' spheres). Same figures as ``bench_peer``."""
    phase = "setup"
    stages: list[dict] = []
    seen: dict[str, int] = {}
    for line in Path(path).read_text(errors="replace").splitlines():
        if line.startswith("PHASE "):
            phase = line.split()[1]
            continue
        m = _LOOP.match(line)
        if m:
            name = phase if phase not in seen else f"{phase}-final"
            seen[phase] = 1
            wall, steps, atoms = float(m.group(1)), int(m.group(3)), int(m.group(4))
            stages.append({"name": name, "wall_s": wall, "steps": steps, "atoms": atoms,
                           "sim_s": steps * dt, "sphere_steps": steps * atoms})
    if not stages:
        raise ValueError(f"{path}: no 'Loop time' lines (not a LIGGGHTS log?)")
    after = [s for s in stages if s["name"] in ("settle1", "lift", "settle2")]
    total = sum(s["wall_s"] for s in stages)
    sim_time = sum(s["sim_s"] for s in stages)
    wall_after = sum(s["wall_s"] for s in after)
    extra: dict = {}
    dump = Path(path).with_name(Path(path).stem + "_final.dump")  # the deck's ${outp}_final
    if dump.exists():
        extra = _dump_summary(dump)
    return {
        **extra,
        "scenario": "liggghts", "total_wall_s": total, "sim_time_s": sim_time,
        "wall_per_sim_s": total / sim_time if sim_time else math.nan,
        "sphere_steps_per_s_after_fill": (sum(s["sphere_steps"] for s in after) / wall_after
                                          if wall_after else math.nan),
        "stages": stages, "atoms_end": stages[-1]["atoms"],
    }


def _dump_summary(path: Path) -> dict:
    """Highest sphere top (mm) and spheres above z 0.16 m in a LIGGGHTS custom dump with
    columns id type radius x y z ... (the deck's final dump)."""
    lines = path.read_text().splitlines()
    start = next(k for k, ln in enumerate(lines) if ln.startswith("ITEM: ATOMS")) + 1
    cols = lines[start - 1].split()[2:]
    iz, ir = cols.index("z"), cols.index("radius")
    rows = [ln.split() for ln in lines[start:] if ln.strip()]
    z = [float(r[iz]) for r in rows]
    top = [zz + float(r[ir]) for zz, r in zip(z, rows, strict=True)]
    high = [k for k, zz in enumerate(z) if zz > 0.16]
    low = [t for k, t in enumerate(top) if k not in set(high)]
    return {"pile_top_mm": max(low) * 1000 if low else 0.0, "spheres_above_0.16m": len(high)}


# ----------------------------------------------------------------------------- driver


def run_child(name: str, args: argparse.Namespace) -> dict:
    """Run one scenario in a fresh interpreter (own peak memory); return its JSON record."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", name,
           "--phases", args.phases, "--seed", str(args.seed)]
    env = dict(os.environ)
    if args.cold:
        env["NUMBA_CACHE_DIR"] = args.cold_dir
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    for line in proc.stdout.splitlines():
        if line.startswith(TAG):
            return json.loads(line[len(TAG):])
    sys.stderr.write(proc.stdout + proc.stderr)
    raise RuntimeError(f"scenario {name} failed (exit {proc.returncode})")


def report(rec: dict) -> None:
    print(f"\n== {rec['scenario']} ==")
    if "compile_s" in rec:
        print(f"  warm-up, kernels + imports (not timed) {rec['compile_s']:7.2f} s")
    print(f"  simulated {rec['sim_time_s']:.3f} s in {rec['total_wall_s']:.2f} s wall"
          f" -> {rec['wall_per_sim_s']:.2f} wall-s per simulated s")
    if "sphere_steps_per_s" in rec:
        print(f"  sphere-steps/s, whole run       {rec['sphere_steps_per_s'] / 1e6:8.2f} M")
    print(f"  sphere-steps/s, after insertion {rec['sphere_steps_per_s_after_fill'] / 1e6:8.2f} M")
    for s in rec["stages"]:
        extra = f"  {s['end']}" if s.get("end") else ""
        print(f"    {s['name']:<15} {s['sim_s']:7.3f} s sim  {s['wall_s']:8.2f} s wall"
              f"  {s['steps']:7d} steps{extra}")
    for key, label in (("n_bodies", "clumps made"), ("n_in_pile", "nuts in pile"),
                       ("n_on_plate", "clumps left at the end"), ("n_lost", "clumps lost"),
                       ("n_carried_up", "clumps above z 0.16 m (on the tube)"),
                       ("pile_top_mm", "highest sphere top, mm"), ("angle_deg", "angle, deg"),
                       ("atoms_end", "spheres at the end"),
                       ("spheres_above_0.16m", "spheres above z 0.16 m (on the tube)"),
                       ("peak_rss_mib", "peak memory (ru_maxrss), MiB")):
        if key in rec:
            v = rec[key]
            print(f"  {label:<32} {v:.1f}" if isinstance(v, float) else f"  {label:<32} {v}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", choices=("quick", "paper", "peer"), action="append",
                    help="run only this scenario (repeatable); default all three")
    ap.add_argument("--phases", choices=tuple(PHASES), default="full",
                    help="peer scene phases: full 2.5+1+4+1 s, short 2.5+0.5+0.5+0 s")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cold", action="store_true", help="empty numba cache: real compile time")
    ap.add_argument("--peer-log", metavar="LOG", help="a LIGGGHTS log of repose_ms.in to "
                    "report the same way, with the demcal / LIGGGHTS ratio")
    ap.add_argument("--json", metavar="FILE", help="also write all records as JSON")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    if args.child:
        if args.child == "peer":
            rec = bench_peer(args.phases, args.seed)
        else:
            rec = bench_preset(args.child, args.seed)
        print(TAG + json.dumps(rec))
        return 0
    print(f"demcal engine benchmark, {time.strftime('%Y-%m-%d %H:%M')}, "
          f"load average {os.getloadavg()[0]:.2f} / {os.cpu_count()} CPUs")
    records = []
    with tempfile.TemporaryDirectory() as cold_dir:
        args.cold_dir = cold_dir
        for name in args.only or ["quick", "paper", "peer"]:
            rec = run_child(name, args)
            rec["load_avg_after"] = os.getloadavg()[0]
            records.append(rec)
            report(rec)
    if args.peer_log:
        peer = parse_liggghts_log(args.peer_log)
        records.append(peer)
        report(peer)
        ours = next((r for r in records if r["scenario"].startswith("peer")), None)
        if ours is not None:
            speed = ours["sphere_steps_per_s_after_fill"] / peer["sphere_steps_per_s_after_fill"]
            print(f"\ndemcal / LIGGGHTS sphere-steps/s after insertion: {speed:.2f} "
                  f"(demcal {ours['sphere_steps_per_s_after_fill'] / 1e6:.2f} M, LIGGGHTS "
                  f"{peer['sphere_steps_per_s_after_fill'] / 1e6:.2f} M)")
            print(f"wall-s per simulated s: demcal {ours['wall_per_sim_s']:.2f}, LIGGGHTS "
                  f"{peer['wall_per_sim_s']:.2f} (ratio "
                  f"{ours['wall_per_sim_s'] / peer['wall_per_sim_s']:.2f})")
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(records, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

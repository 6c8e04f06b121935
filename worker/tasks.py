"""What a worker runs for each job kind. The service never imports this module (no numba there).

``stacking_angle`` calls :func:`engine.api.run_stacking_angle`, or
:func:`engine.api.run_replicates` when the payload asks for adaptive replication
(``replication``: ``target_se_deg``, ``max_replicates``): one job, seeds added until the standard
error of the mean angle reaches the target; ``probe`` runs no physics at all:
it waits ``duration_s`` while reporting progress, so the queue (claim, lease, heartbeat, retry,
cancel) can be exercised and monitored end to end without a simulation.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.queue import ClaimedJob

ProgressCallback = Callable[[dict[str, Any]], None]


class PermanentError(RuntimeError):
    """A failure that retrying cannot fix (bad parameters, unknown job kind)."""


@dataclass
class Outcome:
    """What a job produced, ready for :func:`service.queue.complete`."""

    payload: dict[str, Any]
    angle_deg: float | None = None
    files_dir: str | None = None
    wall_s: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def run_job(job: ClaimedJob, progress: ProgressCallback, files_root: Path) -> Outcome:
    """Dispatch on the job's kind."""
    if job.kind == "stacking_angle":
        return run_stacking_angle(job, progress, files_root)
    if job.kind == "probe":
        return run_probe(job, progress)
    raise PermanentError(f"unknown job kind {job.kind!r}")


def run_stacking_angle(job: ClaimedJob, progress: ProgressCallback, files_root: Path) -> Outcome:
    """One cylinder-lifting simulation; files go to ``files_root/jobs/<id>-<attempt>``."""
    from engine.api import ParameterError, run_stacking_angle

    p = job.payload
    out_dir = files_root / "jobs" / f"{job.id}-{job.attempt}"
    out_dir.mkdir(parents=True, exist_ok=True)

    def on_progress(report: Any) -> None:
        progress(report.model_dump() if hasattr(report, "model_dump") else dict(report))

    t0 = time.perf_counter()
    replication = p.get("replication")
    try:
        if replication:
            from engine.api import run_replicates

            result = run_replicates(
                p["parameters"], preset=p["preset"], seed=int(p["seed"]),
                target_se_deg=replication.get("target_se_deg"),
                max_replicates=replication.get("max_replicates"), progress=on_progress,
                out_dir=out_dir, model=p.get("model"), overrides=p.get("overrides"),
            )
        else:
            result = run_stacking_angle(
                p["parameters"], preset=p["preset"], seed=int(p["seed"]), progress=on_progress,
                out_dir=out_dir, model=p.get("model"), overrides=p.get("overrides"),
            )
    except (ParameterError, ValueError) as exc:  # bad input, or a pile that cannot be measured
        raise PermanentError(str(exc)) from exc
    wall = time.perf_counter() - t0
    return Outcome(payload=result.model_dump(mode="json"), angle_deg=float(result.angle_deg),
                   files_dir=str(out_dir.resolve()), wall_s=wall)


def run_probe(job: ClaimedJob, progress: ProgressCallback) -> Outcome:
    """Wait ``duration_s`` seconds in small steps, reporting progress; no physics.

    ``fail_attempts`` makes the first N attempts raise, to exercise the retry strategy.
    """
    p = job.payload
    duration = float(p.get("duration_s", 0.0))
    if job.attempt <= int(p.get("fail_attempts", 0)):
        raise RuntimeError(f"probe asked to fail attempt {job.attempt}")
    t0 = time.perf_counter()
    step = 0.1
    while (elapsed := time.perf_counter() - t0) < duration:
        progress({"stage": "probe", "stage_index": 0, "n_stages": 1, "sim_time_s": elapsed,
                  "sim_time_estimate_s": duration, "n_particles": 0, "sphere_steps_per_s": 0.0,
                  "fraction": min(elapsed / duration, 1.0) if duration else 1.0})
        time.sleep(min(step, max(duration - elapsed, 0.0)))
    wall = time.perf_counter() - t0
    return Outcome(payload={"kind": "probe", "label": p.get("label", ""), "waited_s": wall,
                            "attempt": job.attempt, "worker_id": job.worker_id,
                            "pid": os.getpid()}, wall_s=wall)

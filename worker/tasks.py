"""What a worker runs for each job kind. The service never imports this module (no numba there).

``stacking_angle`` calls :func:`engine.api.run_stacking_angle`, or
:func:`engine.api.run_replicates` when the payload asks for adaptive replication
(``replication``: ``target_se_deg``, ``max_replicates``): one job, seeds added until the standard
error of the mean angle reaches the target; ``gap_diagnosis`` runs
:func:`engine.gap.report.run_request` in this process, each finished step of the diagnosis a
progress report (``stage``, ``fraction``); ``probe`` runs no physics at all:
it waits ``duration_s`` while reporting progress, so the queue (claim, lease, heartbeat, retry,
cancel) can be exercised and monitored end to end without a simulation.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.store.queue import ClaimedJob

ProgressCallback = Callable[[dict[str, Any]], None]


class PermanentError(RuntimeError):
    """A failure that retrying cannot fix (bad parameters, unknown job kind, a pile that cannot
    be measured: the same seed gives the same pile)."""


def unmeasurable(payload: dict[str, Any]) -> str | None:
    """Why a stacking result has no usable angle (None when it has one).

    An empty plate or a pile whose flanks could not be fitted gives a NaN or missing angle; such
    a run is a failure with this reason, not a success without a value.
    """
    angle = payload.get("angle_deg")
    n = payload.get("n_in_pile")
    if isinstance(n, int) and n <= 0:
        return "no nuts stayed on the plate, so there is no pile to measure"
    if not isinstance(angle, (int, float)) or not math.isfinite(angle):
        return f"the pile's angle could not be measured (angle {angle!r}, {n} nuts in the pile)"
    return None


def finite_json(value: Any) -> Any:
    """A result record with non-finite numbers as None: the store's JSON must stay valid."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    return value


@dataclass
class Outcome:
    """What a job produced, ready for :func:`service.store.queue.complete`."""

    payload: dict[str, Any]
    angle_deg: float | None = None
    files_dir: str | None = None
    wall_s: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def run_job(job: ClaimedJob, progress: ProgressCallback, files_root: Path) -> Outcome:
    """Dispatch on the job's kind."""
    if job.kind == "stacking_angle":
        return run_stacking_angle(job, progress, files_root)
    if job.kind == "gap_diagnosis":
        return run_gap_diagnosis(job, progress)
    if job.kind == "probe":
        return run_probe(job, progress)
    raise PermanentError(f"unknown job kind {job.kind!r}")


def run_stacking_angle(job: ClaimedJob, progress: ProgressCallback, files_root: Path) -> Outcome:
    """One cylinder-lifting simulation; files go to ``files_root/jobs/<id>-<attempt>``."""
    from engine.api import ParameterError, run_stacking_angle

    p = job.payload
    out_dir = files_root / "jobs" / f"{job.id}-{job.attempt}"
    for earlier in range(1, job.attempt):  # folders of attempts killed or failed before this
        shutil.rmtree(files_root / "jobs" / f"{job.id}-{earlier}", ignore_errors=True)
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
    payload = result.model_dump(mode="json")
    reason = unmeasurable(payload)
    if reason is not None:
        raise PermanentError(reason)
    # files by their names inside the job's folder: a public read shows no server path
    payload["files"] = {k: Path(v).name for k, v in (payload.get("files") or {}).items()}
    return Outcome(payload=finite_json(payload), angle_deg=float(result.angle_deg),
                   files_dir=str(out_dir.resolve()), wall_s=wall)


def run_gap_diagnosis(job: ClaimedJob, progress: ProgressCallback) -> Outcome:
    """One sim-to-real gap diagnosis of the request in the payload; its report is the result.

    A request the engine refuses (an unknown effect, no calibration observable) fails for good,
    its message naming the field.
    """
    from engine.gap.report import run_request
    from engine.params import ParameterError

    def on_step(stage: str, fraction: float) -> None:
        progress({"stage": stage, "fraction": fraction})

    t0 = time.perf_counter()
    on_step("started", 0.0)  # replaces what an earlier, lost attempt last reported
    try:
        report = run_request(job.payload["request"], progress=on_step)
    except ParameterError as exc:
        raise PermanentError(str(exc)) from exc
    # numpy scalars as plain numbers (as ``python -m engine.gap.report`` writes them)
    plain = json.loads(json.dumps(report, default=float))
    return Outcome(payload=finite_json(plain), wall_s=time.perf_counter() - t0)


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

"""Real simulations through the whole service: uvicorn subprocess, the pool of 2 worker
processes, a SQLite file in tmp_path, the engine's quick preset.

To keep CI short the fast tests shrink the quick preset's scene through the engine's documented
scene overrides (``run_stacking_angle(..., overrides=...)``: a 60 mm tube filled flush, about 45
nuts, 2-5 s a run); the whole ``demcal calibrate`` on that small scene (35 runs, ~90 s) and the
runs on the quick preset as it is are marked ``slow``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from engine.doe import Design, fit_model
from service.testing import REPO_ROOT, ServerProcess, WorkerProcess, process_env

SMALL = {"fill_protocol": "flush", "n_particles": 0, "cylinder_height_mm": 60.0,
         "plate_radius_mm": 150.0}
REAL = {"lease_seconds": 10, "heartbeat_seconds": 1, "poll_seconds": 0.2,
        "progress_seconds": 0.2}


def test_small_design_over_http_both_workers_and_analysis(tmp_path: Path) -> None:
    db_path = tmp_path / "demcal.sqlite"
    server = ServerProcess(db_path, workers=2, **REAL).start()
    try:
        with server.client() as c:
            # both pool workers warmed up and polling before the runs are queued
            deadline = time.monotonic() + 300
            while not (len(ws := c.workers().data) == 2 and all(w.state == "idle" for w in ws)):
                assert time.monotonic() < deadline, server.log()[-3000:]
                time.sleep(0.2)
            study = c.create_study({
                "design": "full-factorial", "center": 2, "preset": "quick", "overrides": SMALL,
                "factors": [{"name": "nut-nut.static_friction", "low": 0.3, "high": 0.8},
                            {"name": "nut-nut.rolling_friction", "low": 0.1, "high": 0.5}]})
            assert study.n_runs == 6
            study = c.wait_study(study.id, progress=False, timeout=400)
            assert study.status == "succeeded", server.log()[-3000:]
            runs = c.study_runs(study.id).data
            workers = {c.get_job(r.job_id).worker_id for r in runs}
            assert len(workers) == 2  # both pool workers took jobs
            assert len(c.workers().data) == 2
            # the service's analysis is engine.doe's on the same stored results
            api = c.study_analysis(study.id, model="linear")
            design = Design.from_dict(study.design_info["design"])
            local = fit_model(design.with_response("angle", [r.angle_deg for r in runs]),
                              "angle", "linear")
            assert api.result["anova"] == local.to_dict()["anova"]
            assert api.result["equation_coded"] == local.equation_coded()
            assert c.study_plot(study.id, "residuals-vs-run", model="linear")[:4] == b"\x89PNG"

            # results: engine records, PNG of the pile, DataFrame-ready rows
            sim = c.create_simulation(parameters={"nut-nut.static_friction": 0.55},
                                      replicates=2, overrides=SMALL)
            sim = c.wait_simulation(sim.id, progress=False, timeout=300)
            results = c.simulation_results(sim.id)
            assert [r.seed for r in results] == [0, 1] and all(r.n_in_pile > 10 for r in results)
            assert results[0].parameters["nut-nut.static_friction"] == 0.55
            assert c.simulation_png(sim.id, replicate=1)[:4] == b"\x89PNG"
            rows = c.simulation_rows(sim.id)
            assert rows[0]["angle_deg"] == results[0].angle_deg and "seed" in rows[0]
            job = c.get_job(sim.jobs[0].id)
            assert job.progress is not None and job.progress.stage  # stored engine progress

            # identical (parameters, preset, seed, engine version) reuse; force re-runs
            again = c.create_simulation(parameters={"nut-nut.static_friction": 0.55},
                                        replicates=2, overrides=SMALL)
            assert again.status == "succeeded" and all(j.reused for j in again.jobs)
            assert again.summary.angles_deg == sim.summary.angles_deg
            forced = c.create_simulation(parameters={"nut-nut.static_friction": 0.55},
                                         overrides=SMALL, force=True)
            forced = c.wait_simulation(forced.id, progress=False, timeout=300)
            assert not forced.jobs[0].reused
            assert forced.summary.angles_deg[0] == sim.summary.angles_deg[0]  # deterministic
            assert c.throughput().jobs_succeeded >= 9
    finally:
        server.stop()


def test_server_restart_during_a_study(tmp_path: Path) -> None:
    """Stop the server while a study's runs are queued and running; a standalone worker keeps
    going; the restarted server has the study, its queue and its results, and analyses it."""
    db_path = tmp_path / "demcal.sqlite"
    server = ServerProcess(db_path, workers=0, **REAL).start()
    worker = WorkerProcess(db_path, **REAL).start()
    try:
        with server.client() as c:
            body = {
                "design": "table", "preset": "quick", "overrides": SMALL,
                "factors": [{"name": "nut-nut.static_friction", "low": 0.3, "high": 0.8}],
                "table": [{"nut-nut.static_friction": v} for v in (0.3, 0.45, 0.65, 0.8)]}
            study = c.create_study(body, idempotency_key="restart-study")
            deadline = time.monotonic() + 300
            while c.get_study(study.id).counts.get("succeeded", 0) < 1:
                assert time.monotonic() < deadline, worker.log()[-2000:]
                time.sleep(0.2)
        server.stop()
        time.sleep(1.0)  # the worker goes on without the API
        server = ServerProcess(db_path, workers=0, port=server.port, **REAL).start()
        with server.client() as c:
            again = c.create_study(body, idempotency_key="restart-study")  # a client retry
            assert again.id == study.id and again.n_runs == 4
            done = c.wait_study(study.id, progress=False, timeout=300)
            assert done.status == "succeeded" and done.counts == {"succeeded": 4}
            fit = c.study_analysis(study.id, model="linear")
            assert fit.result["terms"] == ["Intercept", "A"]
    finally:
        worker.stop()
        server.stop()


@pytest.mark.slow
def test_calibrate_command_end_to_end_small_scene(tmp_path: Path) -> None:
    out = tmp_path / "report"
    env = process_env(tmp_path / "unused.sqlite", lease_seconds=10, heartbeat_seconds=1)
    env.pop("DEMCAL_DB_PATH")
    cmd = [sys.executable, "-m", "service.cli", "calibrate", "--preset", "lab", "--target",
           "30", "--demo", "--scene", "cylinder_height_mm=60", "--scene",
           "plate_radius_mm=150", "--out", str(out), "--quiet"]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, env=env, cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for heading in ("Plackett-Burman screening", "Steepest ascent", "Box-Behnken",
                    "Optimum", "Confirmation"):
        assert heading in proc.stdout
    names = {p.name for p in out.iterdir()}
    for f in ("report.txt", "report.json", "decisions.json", "settings.json", "database.txt",
              "screening_runs.csv", "steepest_ascent_runs.csv", "box_behnken_runs.csv",
              "confirmation_runs.csv", "screening_pareto.png", "steepest_ascent_path.png",
              "box_behnken_predicted-vs-actual.png", "demcal.sqlite"):
        assert f in names, (f, sorted(names))
    settings = json.loads((out / "settings.json").read_text())
    assert settings["database"] == str(out / "demcal.sqlite")
    assert settings["calibration_request"]["overrides"] == {"cylinder_height_mm": 60,
                                                            "plate_radius_mm": 150}
    assert settings["calibration_request"]["box_behnken"]["center"] == 3
    report = json.loads((out / "report.json").read_text())
    assert report["calibration"]["status"] == "succeeded"
    assert len(report["sections"]["box_behnken"]["runs"]) == 15
    print(f"calibrate --demo on the small scene: {time.monotonic() - t0:.0f} s")


def test_kill9_during_a_real_simulation(tmp_path: Path) -> None:
    db_path = tmp_path / "demcal.sqlite"
    fast = {**REAL, "lease_seconds": 10, "heartbeat_seconds": 1}
    server = ServerProcess(db_path, workers=0, **fast).start()
    first = WorkerProcess(db_path, **fast).start()
    second = None
    try:
        with server.client() as c:
            sim = c.create_simulation(parameter_set="study-calibrated", preset="quick",
                                      overrides=SMALL)
            job_id = sim.jobs[0].id
            deadline = time.monotonic() + 300
            while ((j := c.get_job(job_id)).status != "running" or j.progress is None
                   or j.progress.fraction < 0.2):
                assert time.monotonic() < deadline
                time.sleep(0.2)
            first.kill9()
            second = WorkerProcess(db_path, **fast).start()
            sim = c.wait_simulation(sim.id, progress=False, timeout=600)
            assert sim.status == "succeeded" and sim.jobs[0].attempts == 2
            assert len(c.simulation_results(sim.id)) == 1
    finally:
        for w in (first, second):
            if w is not None:
                w.stop()
        server.stop()


@pytest.mark.slow
def test_calibrate_command_quick_preset_demo(tmp_path: Path) -> None:
    """The README's main job on the quick preset, demo size (several minutes on 2 cores)."""
    out = tmp_path / "report"
    env = process_env(tmp_path / "unused.sqlite")
    env.pop("DEMCAL_DB_PATH")
    proc = subprocess.run([sys.executable, "-m", "service.cli", "calibrate", "--preset",
                           "quick", "--target", "39.59", "--demo", "--out", str(out),
                           "--quiet"], env=env, cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=3000)
    assert proc.returncode in (0, 1), proc.stderr[-3000:]
    assert (out / "report.txt").exists() and (out / "settings.json").exists()


def test_adaptive_replication_through_the_service(tmp_path: Path) -> None:
    """target_se_deg: one job per design run adds seeds; the analysis fits the means with the
    replicate scatter as pure error; a simulation's summary lists every seed."""
    server = ServerProcess(tmp_path / "demcal.sqlite", workers=2, **REAL).start()
    try:
        with server.client() as c:
            study = c.create_study({
                "design": "table", "preset": "quick", "overrides": SMALL,
                "target_se_deg": 10.0, "max_replicates": 3,
                "factors": [{"name": "nut-nut.static_friction", "low": 0.3, "high": 0.8}],
                "table": [{"nut-nut.static_friction": v} for v in (0.3, 0.8)]})
            study = c.wait_study(study.id, progress=False, timeout=600)
            assert study.status == "succeeded", server.log()[-3000:]
            runs = c.study_runs(study.id).data
            assert [r.seed for r in runs] == [0, 3]  # run i's seeds: i*3 .. i*3 + 2, unshared
            for r in runs:
                res = c.get_job(r.job_id)
                assert res.status == "succeeded"
            fit = c.study_analysis(study.id, model="linear").result
            # 2 settings x 3 seeds: 6 observations, pure error on 2 x (3 - 1) = 4 df
            pe = [row for row in fit["anova"] if row["source"] == "Pure Error"]
            assert pe and pe[0]["df"] == 4, fit["anova"]
            resid = [row for row in fit["anova"] if row["source"] == "Residual"][0]
            assert resid["df"] == 4  # 6 observations - 2 coefficients

            sim = c.create_simulation(parameters={"nut-nut.static_friction": 0.55},
                                      overrides=SMALL, target_se_deg=10.0, max_replicates=3)
            sim = c.wait_simulation(sim.id, progress=False, timeout=300)
            assert len(sim.jobs) == 1 and len(sim.summary.angles_deg) == 3
            mean = sum(sim.summary.angles_deg) / 3
            assert sim.summary.mean_angle_deg == pytest.approx(mean)
            assert sim.summary.se_angle_deg == pytest.approx(sim.summary.sd_angle_deg / 3**0.5)
            with pytest.raises(Exception, match="replicates or target_se_deg"):
                c.create_simulation(overrides=SMALL, replicates=2, target_se_deg=1.0)
    finally:
        server.stop()

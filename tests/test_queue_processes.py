"""The queue with real processes: a uvicorn server subprocess, worker subprocesses, a SQLite file.

Probe jobs (no physics; a worker waits and reports progress) keep these fast. The simulation
path through the same queue is covered by ``test_service_study.py``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from sqlalchemy import func, select

from service.store.db import Database
from service.store.models import Job, JobEvent, Result, Simulation
from service.testing import REPO_ROOT, ServerProcess, WorkerProcess, process_env

FAST = {"lease_seconds": 3, "heartbeat_seconds": 0.5, "poll_seconds": 0.1, "warm_up": False,
        "progress_seconds": 0.2}


def _wait(cond, timeout: float = 60.0, step: float = 0.1):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(step)
    raise AssertionError("condition not met in time")


def _count(db_path: Path, model: type) -> int:
    d = Database(db_path)
    try:
        with d.read_session() as s:
            return int(s.scalar(select(func.count()).select_from(model)) or 0)
    finally:
        d.dispose()


def test_pool_of_two_workers_shares_the_jobs(tmp_path: Path) -> None:
    server = ServerProcess(tmp_path / "demcal.sqlite", workers=2, **FAST).start()
    try:
        with server.client() as c:
            # both workers idle (started, polling) before anything is submitted
            workers = _wait(lambda: len(ws := c.workers().data) == 2
                            and all(w.state == "idle" for w in ws) and ws)
            assert all(w.alive for w in workers)
            jobs = [c.create_probe(duration_s=0.6, label=f"p{i}") for i in range(8)]
            done = c.wait_jobs([j.id for j in jobs], progress=False, timeout=60)
            assert {j.status for j in done} == {"succeeded"}
            assert len({j.worker_id for j in done}) == 2  # both workers took jobs
            assert c.queue().depth["succeeded"] == 8
            tp = c.throughput()
            assert tp.jobs_succeeded == 8 and tp.mean_wall_s is not None
            assert c.health().workers_alive == 2
    finally:
        server.stop()
    assert _count(tmp_path / "demcal.sqlite", Result) == 8


def test_kill9_mid_job_is_reclaimed_after_the_lease(tmp_path: Path) -> None:
    db_path = tmp_path / "demcal.sqlite"
    server = ServerProcess(db_path, workers=0, **FAST).start()
    first = WorkerProcess(db_path, **FAST).start()
    second = None
    try:
        with server.client() as c:
            job = c.create_probe(duration_s=4.0, label="victim")
            bystander = c.create_probe(duration_s=0.0, label="after")
            running = _wait(lambda: (j := c.get_job(job.id)).status == "running"
                            and j.progress is not None and j.progress.fraction > 0.1 and j)
            first.kill9()
            killed_at = time.time()
            second = WorkerProcess(db_path, **FAST).start()
            (done, after) = c.wait_jobs([job.id, bystander.id], progress=False, timeout=60)
            assert done.status == "succeeded" and after.status == "succeeded"
            assert done.attempts == 2 and done.worker_id != running.worker_id
            events = c.job_events(job.id).data
            names = [e.event for e in events]
            assert "lease_expired_requeued" in names and names[-1] == "succeeded"
            # not taken over before the lease ran out: 3 s from the last renewal, which was at
            # most one 0.5 s heartbeat before the kill
            expired = next(e for e in events if e.event == "lease_expired_requeued")
            assert expired.at.timestamp() - killed_at >= 2.0
            assert c.job_result(job.id).payload["attempt"] == 2
    finally:
        for w in (first, second):
            if w is not None:
                w.stop()
        server.stop()
    d = Database(db_path)
    with d.read_session() as s:
        assert s.scalar(select(func.count()).select_from(Result)
                        .where(Result.job_id == job.id)) == 1
        assert s.scalar(select(func.count()).select_from(Result)) == 2  # nothing else lost
        assert s.scalar(select(func.count()).select_from(JobEvent)
                        .where(JobEvent.event == "succeeded")) == 2
    d.dispose()


def test_server_restart_keeps_state_and_queue(tmp_path: Path) -> None:
    db_path = tmp_path / "demcal.sqlite"
    server = ServerProcess(db_path, workers=0, **FAST).start()
    try:
        with server.client() as c:
            sim = c.create_simulation(replicates=2, idempotency_key="restart-sim")
            c.cancel_simulation(sim.id)  # real simulations: not this test's business
            probes = [c.create_probe(duration_s=0.3) for _ in range(3)]
            c.create_parameter_set("kept", {"nut-nut.static_friction": 0.6})
    finally:
        server.stop()
    server = ServerProcess(db_path, workers=0, port=server.port, **FAST).start()
    worker = None
    try:
        worker = WorkerProcess(db_path, **FAST).start()
        with server.client() as c:
            assert c.get_parameter_set("kept").values["nut-nut.static_friction"] == 0.6
            again = c.create_simulation(replicates=2, idempotency_key="restart-sim")
            assert again.id == sim.id and [j.id for j in again.jobs] == [j.id for j in sim.jobs]
            assert again.status == "cancelled"
            done = c.wait_jobs([p.id for p in probes], progress=False, timeout=60)
            assert {j.status for j in done} == {"succeeded"}
    finally:
        if worker is not None:
            worker.stop()
        server.stop()


def test_50_concurrent_idempotent_submissions_each_stored_once(tmp_path: Path) -> None:
    db_path = tmp_path / "demcal.sqlite"
    server = ServerProcess(db_path, workers=0, api_token="s3cret", **FAST).start()
    keys = [f"key-{i % 30}" for i in range(50)]  # 20 of the 50 repeat an earlier key
    try:
        def submit(i: int) -> tuple[str, int, list[int]]:
            with server.client() as c:
                sim = c.create_simulation(seed=int(keys[i].split("-")[1]), replicates=2,
                                          idempotency_key=keys[i])
                return keys[i], sim.id, [j.id for j in sim.jobs]

        with ThreadPoolExecutor(max_workers=16) as pool:
            answers = list(pool.map(submit, range(50)))
    finally:
        server.stop()
    by_key: dict[str, set[int]] = {}
    for key, sim_id, _ in answers:
        by_key.setdefault(key, set()).add(sim_id)
    assert all(len(ids) == 1 for ids in by_key.values())  # a repeat got the first answer
    assert len({sid for ids in by_key.values() for sid in ids}) == 30
    d = Database(db_path)
    with d.read_session() as s:
        assert s.scalar(select(func.count()).select_from(Simulation)) == 30
        assert s.scalar(select(func.count()).select_from(Job)) == 60
    d.dispose()


@pytest.mark.parametrize("token", [None, "wrong"])
def test_real_server_refuses_writes_without_the_token(tmp_path: Path, token: str | None) -> None:
    server = ServerProcess(tmp_path / "demcal.sqlite", workers=0, api_token="s3cret",
                           **FAST).start()
    try:
        with server.client(token=token or "") as c:
            assert c.health().auth
            for path, body in [("/simulations", {}), ("/queue/probes", {}),
                               ("/parameter-sets", {"name": "x"})]:
                r = c._http.post(path, json=body)
                assert r.status_code == 401, path
        with server.client() as c:
            probe = c.create_probe()
            assert probe.status == "queued"
            if token is None:  # the client command line against the same server
                out = subprocess.run(
                    [sys.executable, "-m", "service.cli", "status", "--url", server.url],
                    capture_output=True, text=True, env=process_env(tmp_path / "x.sqlite"),
                    cwd=REPO_ROOT, timeout=60)
                assert out.returncode == 0, out.stderr
                assert json.loads(out.stdout)["queue"]["queued"] == 1
    finally:
        server.stop()


def test_pool_backs_off_a_crashing_worker_and_stop_leaves_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from service.cli import pool
    from service.config import Settings

    monkeypatch.setattr(pool, "worker_command",
                        lambda: [sys.executable, "-c", "import sys; sys.exit(3)"])
    p = pool.WorkerPool(Settings(db_path=tmp_path / "p.sqlite"), size=1)
    p.start()
    try:
        time.sleep(4.5)  # restarts after 1 s, then 2 s: two or three, not one per poll
        assert 1 <= p.restarts <= 3
    finally:
        procs = list(p.processes)
        supervisor = p._supervisor
        p.stop()
    assert supervisor is not None and not supervisor.is_alive()
    assert all(proc.poll() is not None for proc in procs) and p.processes == []
    time.sleep(1.5)  # a supervisor still running would have respawned by now
    assert p.processes == []

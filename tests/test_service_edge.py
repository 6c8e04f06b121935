"""Hostile input, unmeasurable results and a failing store: the service's edge, in-process.

Each test reproduces one finding of the API probe: bad input answered with a 422 naming the
field (never a 500, never stored), runs without a measurable angle counted as failed, a full or
read-only database answered with a 503 and reported by ``/v1/health``, public reads without
server paths or tracebacks, and an OpenAPI that lists what the routes answer.
"""

from __future__ import annotations

import json
import logging
import random
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from db_scan import non_finite_cells
from fastapi.testclient import TestClient
from sqlalchemy import event, func, select

from service.config import Settings
from service.http.app import create_app
from service.store import queue
from service.store.models import Job, JobEvent, Result, Simulation, WorkerRecord, now
from service.testing import REPO_ROOT, process_env

TOKEN = {"Authorization": "Bearer tok"}
JSON = {**TOKEN, "Content-Type": "application/json"}
BIG = 2**63  # one past SQLite's largest integer
FACTORS = [{"name": "nut-nut.static_friction", "low": 0.3, "high": 0.8},
           {"name": "nut-nut.rolling_friction", "low": 0.1, "high": 0.5}]


@pytest.fixture
def api(tmp_path: Path) -> Iterator[TestClient]:
    app = create_app(Settings(db_path=tmp_path / "edge.sqlite", api_token="tok"),
                     coordinator=False)
    with TestClient(app, raise_server_exceptions=False) as client:
        yield client


def _db(client: TestClient) -> Any:
    return client.app.state.db  # type: ignore[attr-defined]


def _count(client: TestClient, model: Any) -> int:
    with _db(client).read_session() as s:
        return int(s.scalar(select(func.count()).select_from(model)) or 0)


def _post_raw(client: TestClient, path: str, text: str) -> Any:
    return client.post(path, content=text.encode(), headers=JSON)


def _field_named(r: Any, *words: str) -> None:
    assert r.status_code == 422, (r.status_code, r.text)
    detail = r.json()["detail"]
    text = json.dumps(detail)
    for w in words:
        assert w in text, (w, text)


# -- 1. non-finite numbers -------------------------------------------------------------------
@pytest.mark.parametrize("body, field", [
    ('{"replicates": NaN}', "replicates"),
    ('{"seed": Infinity}', "seed"),
    ('{"parameters": {"nut.density": -Infinity}}', "nut.density"),
    ('{"parameters": {"nut.density": 1e400}}', "nut.density"),
    ('{"overrides": {"factory_gap_mm": NaN}}', "factory_gap_mm"),
    ('{"model": {"options": {"epsd_damping_ratio": NaN}}}', "epsd_damping_ratio"),
])
def test_non_finite_numbers_are_a_422_naming_the_field(api: TestClient, body: str,
                                                       field: str) -> None:
    r = _post_raw(api, "/v1/simulations", body)
    _field_named(r, field)
    assert _count(api, Job) == 0 and _count(api, Simulation) == 0


def test_non_finite_numbers_everywhere_and_in_queries(api: TestClient) -> None:
    for path, body in (("/v1/studies", '{"design": "box-behnken", "fixed": {"a": NaN}}'),
                       ("/v1/calibrations", '{"target": NaN}'),
                       ("/v1/parameter-sets", '{"name": "x", "values": {"nut.density": NaN}}'),
                       ("/v1/analysis", '{"factors": [], "rows": [], "alpha": Infinity}'),
                       ("/v1/queue/probes", '{"duration_s": NaN}')):
        assert _post_raw(api, path, body).status_code == 422, path
    # a query value that fails its range with NaN is echoed back as text, not as a bare NaN
    r = api.get("/v1/throughput", params={"window_s": "nan"})
    assert r.status_code == 422 and "window_s" in r.text
    r = api.get("/v1/studies/1/ascent", params={"target": "inf"})
    assert r.status_code == 422 and "target" in r.text


def test_idempotency_never_confuses_nan_and_infinity(api: TestClient) -> None:
    key = {**JSON, "Idempotency-Key": "k1"}
    for text in ('{"overrides": {"factory_gap_mm": NaN}}',
                 '{"overrides": {"factory_gap_mm": Infinity}}'):
        r = api.post("/v1/simulations", content=text.encode(), headers=key)
        assert r.status_code == 422, r.text  # not stored, so never replayed for the other
    assert _count(api, Simulation) == 0


# -- 2. integers beyond SQLite's range ------------------------------------------------------
def test_integers_beyond_int64_are_a_422_not_an_overflow(api: TestClient) -> None:
    for method, path in (("POST", f"/v1/jobs/{BIG}/cancel"), ("GET", f"/v1/jobs/{BIG}"),
                         ("GET", f"/v1/simulations/{BIG}"), ("GET", f"/v1/studies/{BIG}/runs"),
                         ("GET", f"/v1/calibrations/{BIG}/report"),
                         ("GET", f"/v1/parameter-sets/study-measured/versions/{BIG}"),
                         ("GET", f"/v1/jobs?skip={BIG}"), ("GET", f"/v1/studies?skip={BIG}"),
                         ("GET", f"/v1/studies?calibration_id={BIG}")):
        r = api.request(method, path, headers=TOKEN)
        assert r.status_code == 422, (method, path, r.status_code, r.text)
        assert r.json()["detail"][0]["loc"][0] in ("path", "query")
    r = api.post("/v1/studies", headers=TOKEN, json={
        "design": "steepest-ascent", "path": {"from_study": BIG}})
    _field_named(r, "from_study")
    r = api.post("/v1/simulations", headers=TOKEN,
                 json={"parameter_set": f"study-measured@{BIG}"})
    _field_named(r, "parameter_set")
    assert api.get("/v1/jobs/9223372036854775807").status_code == 404  # the largest id is fine


# -- 3. overrides, templates and study options: ranges and sizes before anything is stored --
@pytest.mark.parametrize("name", ["factory_gap_mm", "factory_depth_mm", "fill_margin_mm",
                                  "lift_clearance_mm", "min_stage_time"])
@pytest.mark.parametrize("value", [1e308, -1.0])
def test_every_override_has_a_range(api: TestClient, name: str, value: float) -> None:
    r = api.post("/v1/simulations", headers=TOKEN, json={"overrides": {name: value}})
    _field_named(r, name)
    assert _count(api, Job) == 0


@pytest.mark.parametrize("overrides, field", [
    ({"n_particles": True}, "n_particles"), ({"n_particles": 1.5}, "n_particles"),
    ({"n_particles": 10**6}, "n_particles"), ({"template": [[0, 0, 0, 1]] * 3}, "template"),
    ({"template": "x" * 10_000}, "template"), ({"template": "sphere:0"}, "template"),
    ({"template": {"a": 1}}, "template"), ({"no_such_setting": 1}, "no_such_setting"),
    ({"factory_depth_mm": 20.0}, "factory_depth_mm"),  # too thin to hold a nut
])
def test_overrides_refuse_wrong_types_and_sizes(api: TestClient, overrides: dict,
                                                field: str) -> None:
    r = api.post("/v1/simulations", headers=TOKEN, json={"overrides": overrides,
                                                         "replicates": 50})
    _field_named(r, field)
    assert _count(api, Job) == 0


def test_a_large_body_is_a_413_and_stores_nothing(api: TestClient) -> None:
    body = json.dumps({"overrides": {"template": "x" * (3 * 1024 * 1024)}, "replicates": 50})
    r = api.post("/v1/simulations", content=body.encode(), headers=JSON)
    assert r.status_code == 413 and "larger than" in r.json()["detail"]
    assert _count(api, Job) == 0


def test_study_options_refused(api: TestClient) -> None:
    dup = [FACTORS[0], FACTORS[0]]
    _field_named(api.post("/v1/studies", headers=TOKEN, json={
        "design": "full-factorial", "factors": dup}), "more than once")
    _field_named(api.post("/v1/studies", headers=TOKEN, json={
        "design": "full-factorial",
        "factors": [{"name": "nut-nut.static_friction", "low": 0.8, "high": 0.3}]}), "below")
    _field_named(api.post("/v1/studies", headers=TOKEN, json={
        "design": "steepest-ascent",
        "path": {"factors": ["nut-nut.static_friction"],
                 "step_sizes": {"nut-nut.static_friction": 0.0}}}), "zero")
    _field_named(api.post("/v1/calibrations", headers=TOKEN, json={
        "screening": {"min_factors": 5, "max_factors": 3}}), "min_factors")
    _field_named(api.post("/v1/queue/probes", headers=TOKEN, json={"fail_attempts": False}),
                 "fail_attempts")
    assert _count(api, Job) == 0


# -- 4. a result without a measurable angle ---------------------------------------------------
class _Unmeasured:
    """What the engine hands back for a run whose pile could not be measured."""

    def __init__(self, angle: float, n_in_pile: int):
        self.angle_deg = angle
        self._record = {"angle_deg": angle, "n_in_pile": n_in_pile, "files": {}}

    def model_dump(self, mode: str = "python") -> dict[str, Any]:
        return dict(self._record)


@pytest.mark.parametrize("angle, n", [(float("nan"), 40), (12.0, 0)])
def test_an_unmeasurable_run_is_a_failed_job_with_the_reason(
        api: TestClient, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, angle: float,
        n: int) -> None:
    import engine.api
    from worker.runner import Worker

    monkeypatch.setattr(engine.api, "run_stacking_angle",
                        lambda *a, **k: _Unmeasured(angle, n))
    sim = api.post("/v1/simulations", headers=TOKEN, json={}).json()
    settings = api.app.state.settings  # type: ignore[attr-defined]
    worker = Worker(settings.model_copy(update={"warm_up": False}), db=_db(api))
    job = queue.claim(_db(api), worker.id, 30)
    assert job is not None
    worker._run_one(job)
    got = api.get(f"/v1/jobs/{sim['jobs'][0]['id']}").json()
    assert got["status"] == "failed", got
    assert "angle" in got["error"] or "pile" in got["error"]
    assert _count(api, Result) == 0
    assert non_finite_cells(settings.db_path) == []


def test_a_stored_result_without_angle_is_not_reused_and_retry_reruns_it(
        api: TestClient) -> None:
    r = api.post("/v1/studies", headers=TOKEN, json={
        "design": "table", "factors": FACTORS[:1],
        "table": [{"nut-nut.static_friction": 0.4}, {"nut-nut.static_friction": 0.6}]})
    study = r.json()
    db = _db(api)
    # results as a server before this change stored them: succeeded without an angle
    while (job := queue.claim(db, "old-server", 30)) is not None:
        queue.complete(db, job, {"angle_deg": None, "n_in_pile": 0}, angle_deg=None)
    again = api.post("/v1/simulations", headers=TOKEN, json={
        "parameter_set": "study-measured", "parameters": {"nut-nut.static_friction": 0.4},
        "seed": 0})
    assert again.json()["jobs"][0]["reused"] is False  # the cache does not hand it out
    retried = api.post(f"/v1/studies/{study['id']}/retry", headers=TOKEN).json()
    assert retried["counts"] == {"queued": 2}


# -- 5 and 7. stateless analysis: the token, cost bounds, huge values ------------------------
def _table(n: int, y: Any = None) -> list[dict[str, float]]:
    rows = []
    for i in range(n):
        a, b = 0.3 + 0.5 * (i % 3) / 2, 0.1 + 0.4 * ((i // 3) % 3) / 2
        rows.append({"nut-nut.static_friction": a, "nut-nut.rolling_friction": b,
                     "angle": (30 + 10 * a + 5 * b + 0.01 * i) if y is None else y(i)})
    return rows


def test_analysis_needs_the_token_and_bounds_its_cost(api: TestClient) -> None:
    body = {"factors": FACTORS, "rows": _table(12)}
    assert api.post("/v1/analysis", json=body).status_code == 401
    assert api.post("/v1/analysis", json=body, headers=TOKEN).status_code == 200
    _field_named(api.post("/v1/analysis", headers=TOKEN,
                          json={"factors": FACTORS, "rows": _table(2001)}), "rows")
    many = [{"name": f"x{i}", "low": 0, "high": 1} for i in range(13)]
    _field_named(api.post("/v1/analysis", headers=TOKEN,
                          json={"factors": many, "rows": _table(3)}), "factors")
    twelve = [{"name": f"x{i}", "low": 0, "high": 1} for i in range(12)]
    rows = [{**{f"x{i}": (j >> i) & 1 for i in range(12)}, "angle": float(j)}
            for j in range(500)]
    r = api.post("/v1/analysis", headers=TOKEN,
                 json={"factors": twelve, "rows": rows, "model": "cubic"})
    _field_named(r, "model", "terms")
    _field_named(api.post("/v1/analysis", headers=TOKEN, json={
        "factors": FACTORS, "rows": _table(12), "model": "A^9"}), "model", "order")
    # the largest tables allowed stay cheap: 2000 rows x 12 factors quadratic; a backward
    # reduction of it is refused, of 7 factors over 500 rows it is allowed
    rng = random.Random(9)
    rows = [{**{f"x{i}": rng.random() for i in range(12)}, "angle": 30 + rng.random()}
            for _ in range(2000)]
    body = {"factors": twelve, "rows": rows, "model": "quadratic"}
    t0 = time.perf_counter()
    r = api.post("/v1/analysis", headers=TOKEN, json=body)
    assert r.status_code == 200, r.text
    assert time.perf_counter() - t0 < 20
    _field_named(api.post("/v1/analysis", headers=TOKEN, json={**body, "reduce": "backward"}),
                 "reduce", "costs too much")
    seven = [{**{f"x{i}": r[f"x{i}"] for i in range(7)}, "angle": r["angle"]} for r in rows]
    r = api.post("/v1/analysis", headers=TOKEN, json={
        "factors": twelve[:7], "rows": seven[:500], "model": "quadratic", "reduce": "backward"})
    assert r.status_code == 200, r.text


def test_analysis_errors_name_rows_and_huge_values_are_no_server_error(api: TestClient) -> None:
    rows = _table(12)
    del rows[4]["angle"]
    _field_named(api.post("/v1/analysis", headers=TOKEN, json={"factors": FACTORS,
                                                               "rows": rows}), "rows[4]")
    r = api.post("/v1/analysis", headers=TOKEN, json={
        "factors": FACTORS, "rows": _table(12, lambda i: 1e30 * (1 + i % 3))})
    assert r.status_code == 200, r.text
    r = api.post("/v1/analysis", headers=TOKEN, json={
        "factors": FACTORS, "rows": _table(12, lambda i: 1e308)})
    _field_named(r, "rows[0].angle")
    r = api.post("/v1/analysis", headers=TOKEN, json={
        "factors": FACTORS, "rows": _table(12, lambda i: 39.0)})  # no variation at all
    assert r.status_code in (200, 422), r.text


# -- 6. storage failures ---------------------------------------------------------------------
def _break_store(client: TestClient, pragma: str) -> None:
    db = _db(client)

    @event.listens_for(db.engine, "connect")
    def _broken(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.execute(pragma)

    db.engine.dispose()
    db._probed = (0.0, None)


def test_a_read_only_database_is_a_503_and_health_says_so(api: TestClient) -> None:
    assert api.get("/v1/health").json()["database_writable"] is True
    _break_store(api, "PRAGMA query_only = ON")
    r = api.post("/v1/simulations", headers=TOKEN, json={})
    assert r.status_code == 503, r.text
    assert "database" in r.json()["detail"] and "Traceback" not in r.text
    h = api.get("/v1/health").json()
    assert h["status"] == "degraded" and h["database_writable"] is False
    assert "readonly" in h["database_error"]
    assert api.get("/v1/jobs").status_code == 200  # reads go on


def test_a_full_database_is_a_503_and_health_says_so(api: TestClient) -> None:
    db = _db(api)
    with db.read_session() as s:
        pages = int(s.connection().exec_driver_sql("PRAGMA page_count").scalar() or 0)
    _break_store(api, f"PRAGMA max_page_count = {pages + 1}")
    r = api.post("/v1/studies", headers=TOKEN, json={
        "design": "full-factorial", "levels": 5,
        "factors": [{"name": n, "low": 0.1, "high": 0.4} for n in (
            "nut-nut.static_friction", "nut-nut.rolling_friction", "nut-steel.restitution",
            "nut-nut.restitution")]})
    assert r.status_code == 503, r.text
    assert "full" in r.json()["detail"]
    h = api.get("/v1/health").json()
    assert h["status"] == "degraded" and "full" in h["database_error"]


def test_coordinator_and_worker_back_off_quietly(api: TestClient,
                                                 caplog: pytest.LogCaptureFixture) -> None:
    from service.domain.coordinator import Coordinator
    from worker.runner import Worker

    settings = api.app.state.settings  # type: ignore[attr-defined]
    _break_store(api, "PRAGMA query_only = ON")
    caplog.set_level(logging.INFO)
    coord = Coordinator(_db(api), settings, interval=0.05)
    worker = Worker(settings.model_copy(update={"warm_up": False, "poll_seconds": 0.05}),
                    db=_db(api))
    t = threading.Thread(target=worker.run)
    coord.start()
    t.start()
    time.sleep(2.5)
    coord.stop()
    worker.stop()
    t.join(timeout=20)
    assert not t.is_alive()
    records = [r for r in caplog.records if r.name.startswith("demcal")]
    assert all(r.exc_info is None for r in records), [r.getMessage() for r in records]
    assert len(records) <= 6, [r.getMessage() for r in records]
    assert any("refuses writes" in r.getMessage() for r in records)


def test_serve_refuses_an_unwritable_path_with_one_line(tmp_path: Path) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    env = process_env(blocker / "demcal.sqlite", workers=0)
    p = subprocess.run([sys.executable, "-m", "service.cli", "serve"], env=env, cwd=REPO_ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("demcal serve: error:"), p.stderr
    assert "Traceback" not in p.stderr


# -- 8. public reads: names, not server paths; summaries, not tracebacks --------------------
def test_public_reads_show_names_and_summaries(api: TestClient, tmp_path: Path) -> None:
    from worker.runner import Worker

    health = api.get("/v1/health").json()
    assert health["database"] == "edge.sqlite"
    db = _db(api)
    sim = api.post("/v1/simulations", headers=TOKEN, json={}).json()
    job = queue.claim(db, "w", 30)
    assert job is not None
    folder = tmp_path / "files" / "jobs" / f"{job.id}-1"
    queue.complete(db, job, {"angle_deg": 38.0, "n_in_pile": 90, "files": {
        "side_view": str(folder / "pile_side.png")}}, angle_deg=38.0, files_dir=str(folder))
    shown = api.get(f"/v1/jobs/{sim['jobs'][0]['id']}/result").json()
    assert shown["payload"]["files"] == {"side_view": "pile_side.png"}
    assert str(tmp_path) not in json.dumps(shown)
    probe = api.post("/v1/queue/probes", headers=TOKEN, json={"fail_attempts": 1}).json()
    settings = api.app.state.settings  # type: ignore[attr-defined]
    worker = Worker(settings.model_copy(update={"warm_up": False}), db=db)
    claimed = queue.claim(db, worker.id, 30)
    assert claimed is not None and claimed.id == probe["id"]
    worker._run_one(claimed)
    got = api.get(f"/v1/jobs/{probe['id']}").json()
    assert got["error"] == "RuntimeError: probe asked to fail attempt 1"
    events = api.get(f"/v1/jobs/{probe['id']}/events").json()["data"]
    assert all("Traceback" not in (e["detail"] or "") for e in events)
    with db.read_session() as s:
        assert not any("File \"" in (e.detail or "") for e in s.scalars(select(JobEvent)))


# -- 10. smaller points ----------------------------------------------------------------------
def test_path_errors_are_located_in_the_path(api: TestClient) -> None:
    r = api.get("/v1/studies/1/plots/nope.png")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["path", "kind"]
    r = api.post("/v1/calibrations/1/decisions/nope", headers=TOKEN, json={"value": {}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["path", "stage"]


def test_a_dead_worker_is_lost_not_busy(api: TestClient) -> None:
    with _db(api).write_session() as s:
        s.add(WorkerRecord(id="gone", hostname="h", pid=1, state="busy", current_job_id=7,
                           started_at=now() - 3600, heartbeat_at=now() - 3600))
    w = api.get("/v1/workers").json()["data"][0]
    assert w["state"] == "lost" and w["alive"] is False and w["current_job_id"] is None


def test_public_reads_show_no_host_or_pid(api: TestClient, tmp_path: Path) -> None:
    """Host names and pids only to the operator (the token); a worker's id, shown on jobs and
    events, names neither."""
    import os
    import socket

    from worker.runner import Worker

    with _db(api).write_session() as s:
        s.add(WorkerRecord(id="worker-1", hostname="build-host", pid=4242, state="idle",
                           started_at=now(), heartbeat_at=now()))
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "tok"}):
        w = api.get("/v1/workers", headers=headers).json()["data"][0]
        assert w["hostname"] is None and w["pid"] is None, headers
    w = api.get("/v1/workers", headers=TOKEN).json()["data"][0]
    assert w["hostname"] == "build-host" and w["pid"] == 4242
    spec = api.get("/openapi.json").json()["paths"]["/v1/workers"]["get"]
    assert "security" not in spec  # still a public read
    worker = Worker(Settings(db_path=tmp_path / "w.sqlite", warm_up=False))
    assert socket.gethostname() not in worker.id and str(os.getpid()) not in worker.id


def test_listing_simulations_takes_a_fixed_number_of_queries(api: TestClient) -> None:
    for seed in range(15):
        api.post("/v1/simulations", headers=TOKEN, json={"seed": seed, "replicates": 2})
    statements: list[str] = []
    engine = _db(api).engine

    def _count_sql(*args: Any) -> None:
        statements.append(str(args[2]))

    event.listen(engine, "before_cursor_execute", _count_sql)
    try:
        r = api.get("/v1/simulations")
    finally:
        event.remove(engine, "before_cursor_execute", _count_sql)
    assert r.status_code == 200 and r.json()["count"] == 15
    selects = [s for s in statements if s.lstrip().upper().startswith("SELECT")]
    assert len(selects) <= 4, selects


def test_the_simulation_list_is_what_the_model_writes(api: TestClient) -> None:
    """The list is written straight from plain records (no pydantic on the way): it must be
    the page SimulationsPublic validates and writes, value for value, jobs in every state."""
    from service.domain.views import simulation_public
    from service.schemas.core import SimulationsPublic

    for seed in range(4):
        api.post("/v1/simulations", headers=TOKEN, json={"seed": seed, "replicates": 3})
    t = 1_765_800_000.0
    with _db(api).write_session() as s:
        jobs = list(s.scalars(select(Job).order_by(Job.id)))
        plain = Result(job_id=jobs[0].id, kind="stacking_angle", cache_key="a", angle_deg=31,
                       payload={"angle_deg": 31})
        adaptive = Result(job_id=jobs[1].id, kind="stacking_angle", cache_key="b",
                          angle_deg=30.5, payload={"angles_deg": [30, 31.0, 30.5]})
        s.add_all([plain, adaptive])
        s.flush()
        for job, result in ((jobs[0], plain), (jobs[1], adaptive), (jobs[3], adaptive)):
            job.status, job.result_id, job.started_at, job.finished_at = (
                "succeeded", result.id, t, t + 0.5)
        jobs[3].reused = True
        jobs[2].status, jobs[2].error, jobs[2].attempts = "failed", "boom", 3
        jobs[4].status, jobs[4].lease_owner, jobs[4].lease_expires_at = "running", "w1", t + 1
        jobs[4].progress = {"stage": "fill", "fraction": 0.25, "updated_at": t + 0.123456,
                            "extra": [1, 2]}
        jobs[5].progress = {"stage_index": 2}
        jobs[6].progress = None  # a JSON null in the column
        jobs[7].created_at = t  # a whole second
        jobs[8].created_at = t + 1e-6
    r = api.get("/v1/simulations")
    assert r.status_code == 200 and r.headers["content-type"] == "application/json"
    page = r.json()
    with _db(api).read_session() as s:
        sims = list(s.scalars(select(Simulation).order_by(Simulation.id.desc())))
        expected = SimulationsPublic(data=[simulation_public(s, x) for x in sims],
                                     count=len(sims)).model_dump(mode="json")
    assert SimulationsPublic.model_validate(page).model_dump(mode="json") == page
    assert page == expected
    summary = page["data"][-1]["summary"]
    assert summary["angles_deg"] == [31.0, 30.0, 31.0, 30.5] and summary["se_angle_deg"] > 0
    skipped = api.get("/v1/simulations", params={"skip": 1, "limit": 2}).json()
    assert skipped == {"data": expected["data"][1:3], "count": 4}
    assert api.get("/v1/simulations", params={"skip": 9}).json() == {"data": [], "count": 4}


def test_a_listed_page_follows_every_write_of_any_process(api: TestClient) -> None:
    """Pages are kept by the file's list stamp: a write by another connection (a worker
    process) to a job, a result or a simulation shows at once."""
    import sqlite3

    for seed in range(2):
        api.post("/v1/simulations", headers=TOKEN, json={"seed": seed, "replicates": 2})
    first = api.get("/v1/simulations").content
    assert api.get("/v1/simulations").content == first  # a hit: the same bytes
    path = _db(api).path
    con = sqlite3.connect(path)
    try:
        with con:
            con.execute("UPDATE jobs SET status = 'running', lease_owner = 'w9' WHERE id = 1")
        page = api.get("/v1/simulations").json()
        job = page["data"][-1]["jobs"][0]
        assert job["status"] == "running" and job["lease_owner"] == "w9"
        with con:
            con.execute("INSERT INTO results (job_id, kind, cache_key, angle_deg, payload, "
                        "created_at) VALUES (1, 'stacking_angle', 'k', 33.0, '{}', 0)")
            con.execute("UPDATE jobs SET status = 'succeeded', result_id = 1 WHERE id = 1")
        summary = api.get("/v1/simulations").json()["data"][-1]["summary"]
        assert summary["angles_deg"] == [33.0] and summary["n_succeeded"] == 1
        with con:
            con.execute("DELETE FROM jobs WHERE id = 4")
        assert len(api.get("/v1/simulations").json()["data"][0]["jobs"]) == 1
    finally:
        con.close()


def test_openapi_lists_statuses_and_allowed_values(api: TestClient) -> None:
    spec = api.get("/openapi.json").json()
    paths = spec["paths"]
    cancel = paths["/v1/jobs/{job_id}/cancel"]["post"]["responses"]
    assert {"200", "401", "404", "409", "413", "422", "503"} <= set(cancel)
    assert {"200", "404", "422", "503"} <= set(paths["/v1/jobs/{job_id}"]["get"]["responses"])
    assert "401" in paths["/v1/analysis"]["post"]["responses"]
    plot = paths["/v1/studies/{study_id}/plots/{kind}.png"]["get"]["parameters"]
    kind = next(p for p in plot if p["name"] == "kind")["schema"]
    assert "contour" in kind["enum"]
    stage = next(p for p in paths["/v1/calibrations/{calibration_id}/decisions/{stage}"]["post"]
                 ["parameters"] if p["name"] == "stage")["schema"]
    assert stage["enum"] == ["screening", "steepest_ascent", "box_behnken", "optimum"]
    schemas = spec["components"]["schemas"]
    assert "lost" in schemas["WorkerPublic"]["properties"]["state"]["enum"]
    assert "probe" in schemas["JobPublic"]["properties"]["kind"]["enum"]


def test_vocabularies_match_the_engine() -> None:
    from dataclasses import fields
    from typing import get_args

    from engine.doe.plots import PLOT_KINDS
    from engine.scenes.stacking import StackingSettings
    from service.schemas.core import StackingOverrides
    from service.schemas.study import PlotKind

    assert set(get_args(PlotKind)) == set(PLOT_KINDS)
    assert set(StackingOverrides.model_fields) == {f.name for f in fields(StackingSettings)}


# -- the bad-input suite leaves nothing non-finite in the store -----------------------------
BAD_BODIES = [
    ("/v1/simulations", '{"parameters": {"nut.density": NaN}, "replicates": 3}'),
    ("/v1/simulations", '{"overrides": {"min_stage_time": Infinity}}'),
    ("/v1/simulations", '{"overrides": {"fill_margin_mm": 1e308}}'),
    ("/v1/simulations", '{"overrides": {"n_particles": Infinity}}'),
    ("/v1/simulations", '{"model": {"options": {"epsd_damping_ratio": "x"}}}'),
    ("/v1/simulations", '{"model": {"options": "x"}}'),
    ("/v1/studies", '{"design": "table", "factors": [{"name": "nut.density", "low": 900,'
                    ' "high": 1000}], "table": [{"nut.density": NaN}]}'),
    ("/v1/studies", '{"design": "box-behnken", "seed": -Infinity}'),
    ("/v1/studies", '{"design": "steepest-ascent", "path": {"start": {"a": NaN}}}'),
    ("/v1/calibrations", '{"fixed": {"nut.density": Infinity}}'),
    ("/v1/calibrations", '{"ascent": {"step_sizes": {"nut.density": NaN}}}'),
    ("/v1/parameter-sets", '{"name": "bad", "values": {"nut.density": NaN}}'),
    ("/v1/queue/probes", '{"duration_s": Infinity}'),
    ("/v1/queue/probes", '{"label": "x", "priority": 1e400}'),
    ("/v1/analysis", '{"factors": [{"name": "a", "low": 0, "high": 1}], "rows": '
                     '[{"a": 0, "angle": NaN}, {"a": 1, "angle": 1}]}'),
    ("/v1/simulations", "[" * 5000 + "]" * 5000),
    ("/v1/simulations", "\xff\xfe not json"),
]


def test_bad_input_suite_no_server_error_and_nothing_non_finite_stored(api: TestClient) -> None:
    ok = api.post("/v1/simulations", headers=TOKEN, json={"replicates": 2}).json()
    for path, body in BAD_BODIES:
        r = _post_raw(api, path, body)
        assert r.status_code < 500, (path, body[:80], r.status_code, r.text)
        assert r.status_code in (413, 422), (path, body[:80], r.status_code, r.text)
    for path in (f"/v1/simulations/{ok['id']}", "/v1/simulations", "/v1/jobs", "/v1/health"):
        assert api.get(path).status_code == 200
    assert non_finite_cells(api.app.state.settings.db_path) == []  # type: ignore[attr-defined]

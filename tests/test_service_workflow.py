"""Studies and calibrations: the orchestration and its decisions, in-process and fast.

Runs are completed here through the real queue (claim -> complete) with a *stand-in response*
``synthetic_angle`` -- a fixed quadratic in three parameters plus seeded noise -- so that the
workflow's bookkeeping (stages, decisions, overrides, idempotency, validation) is tested in
seconds. The payloads say ``"kind": "synthetic-test-response"``; nothing here is physics. The
same workflow on real simulations is ``test_service_study.py``.
"""

from __future__ import annotations

import dataclasses
import random
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from engine.doe import (
    Design,
    fit_model,
    nearest_step,
    optimise_to_target,
    reduce_backward,
    screening_analysis,
)
from engine.doe.ascent import AscentPlan
from engine.doe.confirm import confirm
from service.config import Settings
from service.domain import stages, workflow
from service.http.app import create_app
from service.store import queue
from service.store.models import Calibration, Job, Study

TOKEN = {"Authorization": "Bearer tok"}
SIX_FACTORS = [("nut-nut.static_friction", 0.3, 0.8), ("nut-nut.rolling_friction", 0.1, 0.5),
               ("nut-steel.static_friction", 0.3, 0.8), ("nut-steel.rolling_friction", 0.1, 0.5),
               ("nut-nut.restitution", 0.2, 0.5), ("nut-steel.restitution", 0.2, 0.5)]


def synthetic_angle(p: dict[str, float], seed: int) -> float:
    """Stand-in response (degrees) for orchestration tests; not a simulation."""
    a = (p["nut-nut.static_friction"] - 0.65) / 0.25
    b = (p["nut-nut.rolling_friction"] - 0.55) / 0.25
    c = (p["nut-steel.restitution"] - 0.3) / 0.1
    noise = random.Random(seed).gauss(0.0, 0.3)
    return 38 + 3 * a + 1.5 * b + 0.8 * c + 0.5 * a * a - 0.6 * b * b + noise


@pytest.fixture
def env(tmp_path: Path) -> Iterator[tuple[TestClient, Settings]]:
    settings = Settings(db_path=tmp_path / "wf.sqlite", api_token="tok")
    app = create_app(settings, coordinator=False)
    with TestClient(app) as client:
        yield client, settings


def drain(client: TestClient) -> int:
    """Complete every queued job with the stand-in response."""
    db = client.app.state.db  # type: ignore[attr-defined]
    n = 0
    while (job := queue.claim(db, "test", 30)) is not None:
        y = synthetic_angle(job.payload["parameters"], job.payload["seed"])
        queue.complete(db, job, {"kind": "synthetic-test-response", "angle_deg": y},
                       angle_deg=y)
        n += 1
    return n


def run_calibration(client: TestClient, settings: Settings, cid: int) -> dict:
    db = client.app.state.db  # type: ignore[attr-defined]
    for _ in range(20):
        drain(client)
        workflow.advance(db, settings, cid)
        cal = client.get(f"/v1/calibrations/{cid}").json()
        if cal["status"] != "running":
            return cal
    raise AssertionError("calibration did not finish")


def _angles(client: TestClient, study_id: int) -> list[float]:
    return [r["angle_deg"] for r in client.get(f"/v1/studies/{study_id}/runs").json()["data"]]


def test_calibration_decisions_equal_engine_doe_on_the_same_results(env) -> None:  # type: ignore[no-untyped-def]
    client, settings = env
    r = client.post("/v1/calibrations", json={"target": 39.59}, headers=TOKEN)
    assert r.status_code == 201, r.text
    cal = run_calibration(client, settings, r.json()["id"])
    assert cal["status"] == "succeeded" and cal["stage"] == "done"
    studies = cal["studies"]
    decisions = {d["stage"]: d for d in client.get(
        f"/v1/calibrations/{cal['id']}/decisions").json() if not d["superseded"]}

    # 1. screening: the same significant factors as engine.doe on the same 12 angles
    pb = client.get(f"/v1/studies/{studies['screening']}").json()
    design = Design.from_dict(pb["design_info"]["design"]).with_response(
        "angle", _angles(client, studies["screening"]))
    scr = screening_analysis(design, "angle", alpha=0.05)
    assert decisions["screening"]["value"]["significant"] == scr.significant
    assert len(pb["design_info"]["design"]["coded"]) == 12

    # 2. steepest ascent: nearest step and next levels as engine.doe picks them
    path = client.get(f"/v1/studies/{studies['steepest_ascent']}").json()
    plan = AscentPlan.from_dict(path["design_info"]["plan"])
    choice = nearest_step(plan, _angles(client, studies["steepest_ascent"]), 39.59)
    assert decisions["steepest_ascent"]["value"]["step"] == choice.step
    assert decisions["steepest_ascent"]["value"]["levels"] == [
        f.to_dict() for f in choice.next_factors]

    # 3. Box-Behnken: 17 runs, backward-reduced quadratic as engine.doe reduces it
    bb = client.get(f"/v1/studies/{studies['box_behnken']}").json()
    bdesign = Design.from_dict(bb["design_info"]["design"]).with_response(
        "angle", _angles(client, studies["box_behnken"]))
    assert bdesign.n_runs == 17
    full = fit_model(bdesign, "angle", "quadratic")
    reduced = reduce_backward(full, alpha=0.05, hierarchy=True)
    assert decisions["box_behnken"]["value"]["terms"] == reduced.term_names[1:]
    api_full = client.get(f"/v1/studies/{studies['box_behnken']}/analysis",
                          params={"model": "quadratic"}).json()["result"]
    assert api_full["anova"] == full.to_dict()["anova"]
    assert api_full["fit_statistics"] == pytest.approx(full.to_dict()["fit_statistics"])

    # 4. optimum and 5. confirmation
    opt = optimise_to_target(reduced, 39.59)
    point = decisions["optimum"]["value"]["point"]
    assert point == pytest.approx(opt.natural)
    conf_id = cal["progress"]["confirmation"]["confirmation_id"]
    c = client.get(f"/v1/studies/{studies['box_behnken']}/confirmations/{conf_id}").json()
    expected = confirm(reduced, point, c["angles_deg"], target=39.59)
    assert len(c["angles_deg"]) == 5
    assert c["result"]["pi_low"] == pytest.approx(expected.pi_low)
    assert c["result"]["verdict"] == expected.verdict
    assert cal["summary"]["confirmation"]["verdict"] == expected.verdict

    report = client.get(f"/v1/calibrations/{cal['id']}/report").json()
    for heading in ("Plackett-Burman screening", "Steepest ascent", "Box-Behnken",
                    "Optimum", "Confirmation"):
        assert heading in report["text"]
    png = client.get(f"/v1/studies/{studies['box_behnken']}/plots/contour.png",
                     params={"model": ",".join(reduced.term_names[1:]), "target": 39.59})
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"


def test_override_redoes_later_stages_and_reuses_runs(env) -> None:  # type: ignore[no-untyped-def]
    client, settings = env
    cid = client.post("/v1/calibrations", json={"target": 39.59, "pause_after": ["screening"]},
                      headers=TOKEN).json()["id"]
    cal = run_calibration(client, settings, cid)
    assert cal["status"] == "paused" and cal["stage"] == "steepest_ascent"
    chosen = ["nut-nut.static_friction", "nut-nut.rolling_friction", "nut.poisson_ratio"]
    bad = client.post(f"/v1/calibrations/{cid}/decisions/screening",
                      json={"value": {"factors": ["nut-nut.bogus"]}}, headers=TOKEN)
    assert bad.status_code == 422 and "nut-nut.bogus" in bad.text
    r = client.post(f"/v1/calibrations/{cid}/decisions/screening",
                    json={"value": {"factors": chosen}, "note": "engineering judgement"},
                    headers=TOKEN)
    assert r.status_code == 200 and r.json()["source"] == "user"
    cal = run_calibration(client, settings, cid)
    assert cal["status"] == "succeeded"
    path = client.get(f"/v1/studies/{cal['studies']['steepest_ascent']}").json()
    assert [f["name"] for f in path["factors"]] == chosen

    # override the optimum: only the confirmation is redone
    before = client.get(f"/v1/studies?calibration_id={cid}").json()["count"]
    levels = {f["name"]: (f["low"] + f["high"]) / 2 for f in client.get(
        f"/v1/studies/{cal['studies']['box_behnken']}").json()["factors"]}
    r = client.post(f"/v1/calibrations/{cid}/decisions/optimum",
                    json={"value": {"point": levels}}, headers=TOKEN)
    assert r.status_code == 200, r.text
    cal2 = run_calibration(client, settings, cid)
    assert cal2["status"] == "succeeded"
    assert cal2["studies"] == cal["studies"]
    assert client.get(f"/v1/studies?calibration_id={cid}").json()["count"] == before
    assert cal2["summary"]["optimum"] == pytest.approx(levels)
    sources = [(d["stage"], d["source"], d["superseded"]) for d in cal2["decisions"]]
    assert ("optimum", "user", False) in sources and ("optimum", "auto", True) in sources

    # malformed levels are a 422 naming value.levels, not a 500
    for levels_value in (["abc"], [{"name": "nut-nut.static_friction"}], [{"low": [1]}]):
        bad = client.post(f"/v1/calibrations/{cid}/decisions/steepest_ascent",
                          json={"value": {"levels": levels_value}}, headers=TOKEN)
        assert bad.status_code == 422, bad.text
        assert bad.json()["detail"][0]["field"] == "value.levels"

    # redoing the steepest ascent with the same step reuses every stored run
    step = cal2["summary"]["ascent_step"]
    n_jobs = _job_count(client)
    client.post(f"/v1/calibrations/{cid}/decisions/steepest_ascent",
                json={"value": {"step": step}}, headers=TOKEN)
    workflow.advance(client.app.state.db, settings, cid)  # type: ignore[attr-defined]
    bb = client.get(f"/v1/calibrations/{cid}").json()["studies"]["box_behnken"]
    assert bb != cal2["studies"]["box_behnken"]
    assert client.get(f"/v1/studies/{bb}").json()["counts"] == {"succeeded": 17}
    # the 17 design runs and the 5 confirmation runs (same optimum) all came from the store
    assert _job_count(client, reused=True) == 22 and _job_count(client) == n_jobs + 22
    assert client.get(f"/v1/calibrations/{cid}").json()["status"] == "succeeded"


def test_unexpected_error_fails_the_calibration_and_writes_no_stage(env, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    client, settings = env
    cid = client.post("/v1/calibrations", json={"target": 39.59}, headers=TOKEN).json()["id"]
    drain(client)

    def broken(ctx):  # type: ignore[no-untyped-def]
        ctx.session.add(Study(name="half-written", design="table", request={}, design_info={},
                              base_parameters={}, preset="quick"))
        ctx.session.flush()
        raise RuntimeError("boom in the screening decision")

    screening = dataclasses.replace(stages.STAGE_TABLE["screening"], decide=broken)
    monkeypatch.setitem(stages.STAGE_TABLE, "screening", screening)
    workflow.advance(client.app.state.db, settings, cid)  # type: ignore[attr-defined]
    cal = client.get(f"/v1/calibrations/{cid}").json()
    assert cal["status"] == "failed"
    assert "RuntimeError" in cal["error"] and "boom in the screening decision" in cal["error"]
    with client.app.state.db.read_session() as s:  # type: ignore[attr-defined]
        assert s.scalar(select(func.count()).select_from(Study)) == 1  # the screening only


def test_retry_keeps_the_studys_force(env) -> None:  # type: ignore[no-untyped-def]
    client, _ = env
    db = client.app.state.db  # type: ignore[attr-defined]
    body = {"design": "table", "factors": [
        {"name": "nut-nut.static_friction", "low": 0.4, "high": 0.8}],
        "table": [{"nut-nut.static_friction": 0.5}]}
    first = client.post("/v1/studies", json=body, headers=TOKEN).json()
    drain(client)  # an identical stored result now exists
    forced = client.post("/v1/studies", json={**body, "force": True}, headers=TOKEN).json()
    job = queue.claim(db, "test", 30)
    assert job is not None and forced["id"] != first["id"]
    queue.fail(db, job, "boom", retryable=False)
    r = client.post(f"/v1/studies/{forced['id']}/retry", headers=TOKEN)
    assert r.status_code == 200, r.text
    (run,) = client.get(f"/v1/studies/{forced['id']}/runs").json()["data"]
    assert run["job_id"] != job.id
    retried = client.get(f"/v1/jobs/{run['job_id']}").json()
    assert retried["status"] == "queued" and not retried["reused"]


def _job_count(client: TestClient, reused: bool | None = None) -> int:
    db = client.app.state.db  # type: ignore[attr-defined]
    with db.read_session() as s:
        q = select(func.count()).select_from(Job)
        if reused is not None:
            q = q.where(Job.reused.is_(reused))
        return int(s.scalar(q) or 0)


def test_bad_requests_are_refused_and_write_nothing(env) -> None:  # type: ignore[no-untyped-def]
    client, _ = env
    cases = [
        ("/v1/calibrations", {"screening": {"factors": [
            {"name": "nut-nut.static_friction", "low": 0.4, "high": 2.5}]}},
         "nut-nut.static_friction"),
        ("/v1/calibrations", {"fixed": {"nut.density": -1}}, "nut.density"),
        ("/v1/calibrations", {"target": 120}, "target"),
        ("/v1/studies", {"design": "box-behnken", "factors": [
            {"name": "nut-nut.static_friction", "low": 0.4, "high": 0.6},
            {"name": "nut-nut.rolling_friction", "low": 0.3, "high": 0.5}]}, "factors"),
        ("/v1/studies", {"design": "plackett-burman", "factors": [
            {"name": "nut.unknown", "low": 0, "high": 1}]}, "nut.unknown"),
        ("/v1/simulations", {"parameters": {"nut-steel.restitution": 0}},
         "nut-steel.restitution"),
        ("/v1/simulations", {"replicates": 0}, "replicates"),
        ("/v1/simulations", {"model": {"rolling": "type_z"}}, "rolling"),
        ("/v1/parameter-sets", {"name": "x", "values": {"nut.poisson_ratio": 0.7}},
         "nut.poisson_ratio"),
        ("/v1/studies", {"design": "full-factorial", "levels": 5, "factors": [  # 5^6 runs
            {"name": n, "low": lo, "high": hi} for n, lo, hi in SIX_FACTORS]}, "levels"),
        ("/v1/studies", {"design": "full-factorial", "levels": 3, "replicates": 20,
                         "factors": [{"name": n, "low": lo, "high": hi}
                                     for n, lo, hi in SIX_FACTORS[:5]]}, "replicates"),
        ("/v1/studies", {"design": "full-factorial", "levels": 3, "replicates": 20,
                         "center": 20, "factors": [{"name": n, "low": lo, "high": hi}
                                                   for n, lo, hi in SIX_FACTORS[:4]]},
         "center"),
        ("/v1/studies", {"design": "latin-hypercube", "n_runs": 500, "replicates": 5,
                         "factors": [{"name": n, "low": lo, "high": hi}
                                     for n, lo, hi in SIX_FACTORS[:2]]}, "replicates"),
    ]
    for path, body, field in cases:
        r = client.post(path, json=body, headers=TOKEN)
        assert r.status_code == 422, (path, body, r.text)
        detail = r.json()["detail"]
        assert any(field in ".".join(str(x) for x in d["loc"]) or field in d.get("field", "")
                   for d in detail), (path, detail)
    r = client.post("/v1/simulations", json={"parameters": {"nut-nut.static_friction": 3}},
                    headers=TOKEN)
    assert r.json()["detail"][0]["allowed"] == {"low": 0.0, "high": 2.0, "unit": ""}
    r = client.post("/v1/studies", headers=TOKEN, json={
        "design": "full-factorial", "levels": 5,
        "factors": [{"name": n, "low": lo, "high": hi} for n, lo, hi in SIX_FACTORS]})
    assert r.json()["detail"][0]["allowed"] == {"max_runs": 2000}
    db = client.app.state.db  # type: ignore[attr-defined]
    with db.read_session() as s:
        for model in (Calibration, Study, Job):
            assert s.scalar(select(func.count()).select_from(model)) == 0, model


def test_study_analysis_optimum_confirmation_and_table_endpoint(env) -> None:  # type: ignore[no-untyped-def]
    client, _ = env
    factors = [{"name": "nut-nut.static_friction", "low": 0.4, "high": 0.6},
               {"name": "nut-nut.rolling_friction", "low": 0.3, "high": 0.5},
               {"name": "nut-steel.restitution", "low": 0.4, "high": 0.52}]
    r = client.post("/v1/studies", json={"design": "box-behnken", "factors": factors,
                                         "design_seed": 3}, headers=TOKEN)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert client.get(f"/v1/studies/{sid}/analysis").status_code == 409  # not run yet
    drain(client)
    runs = client.get(f"/v1/studies/{sid}/runs").json()
    assert runs["count"] == 17 and "angle" in runs["text"]
    design = Design.from_dict(client.get(f"/v1/studies/{sid}").json()["design_info"]["design"])
    y = [row["angle_deg"] for row in runs["data"]]
    model = reduce_backward(fit_model(design.with_response("angle", y), "angle", "quadratic"))
    api = client.get(f"/v1/studies/{sid}/analysis", params={"reduce": "backward"}).json()
    assert api["result"]["terms"] == model.term_names
    assert api["result"]["equation_coded"] == model.equation_coded()
    assert api["full"] is not None and "Lack of Fit" in api["full_text"]
    opt = client.get(f"/v1/studies/{sid}/optimum",
                     params={"target": 39.0, "reduce": "backward"}).json()
    assert opt["result"]["chosen"]["predicted"][0] == pytest.approx(39.0, abs=0.01)
    conf = client.post(f"/v1/studies/{sid}/confirmations",
                       json={"target": 39.0, "replicates": 3, "reduce": "backward"},
                       headers=TOKEN).json()
    assert conf["status"] == "queued" and len(conf["jobs"]) == 3
    drain(client)
    done = client.get(f"/v1/studies/{sid}/confirmations/{conf['id']}").json()
    assert done["status"] == "succeeded" and done["result"]["n"] == 3
    for kind in ("predicted-vs-actual", "residuals-normal", "surface"):
        png = client.get(f"/v1/studies/{sid}/plots/{kind}.png")
        assert png.status_code == 200 and png.headers["content-type"] == "image/png", kind
    # the same table, brought by a user, through the stateless endpoint
    rows = [{**row["factors"], "angle": row["angle_deg"]} for row in runs["data"]]
    table = client.post("/v1/analysis", json={"factors": factors, "rows": rows,
                                              "reduce": "backward", "target": 39.0},
                        headers=TOKEN).json()
    assert table["analysis"]["result"]["equation_coded"] == model.equation_coded()
    assert table["optimum"]["chosen"]["predicted"][0] == pytest.approx(39.0, abs=0.01)


def test_every_write_endpoint_needs_the_token(env) -> None:  # type: ignore[no-untyped-def]
    client, _ = env
    paths = client.get("/openapi.json").json()["paths"]
    writes = [(m.upper(), path) for path, ops in paths.items() for m in ops
              if m in ("post", "put", "patch", "delete")]
    assert len(writes) >= 14  # /v1/analysis stores nothing but costs CPU: it needs it too
    for method, path in writes:
        url = path.replace("{stage}", "screening")
        for param in ("simulation_id", "job_id", "study_id", "calibration_id"):
            url = url.replace("{" + param + "}", "1")
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "tok"}):
            r = client.request(method, url, json={}, headers=headers)
            assert r.status_code == 401, (method, url, headers, r.text)
            assert r.headers.get("www-authenticate") == "Bearer"
    ops = [op["operationId"] for p in paths.values() for op in p.values()]
    assert len(ops) == len(set(ops)) and "create_calibration" in ops and "create_study" in ops
    assert all(op.replace("_", "").isalnum() for op in ops)


def test_list_paging_and_windows_are_bounded(env) -> None:  # type: ignore[no-untyped-def]
    client, _ = env
    for path in ("/v1/jobs", "/v1/simulations", "/v1/studies", "/v1/calibrations"):
        for query, field in (("limit=-1", "limit"), ("limit=5000", "limit"),
                             ("skip=-3", "skip")):
            r = client.get(f"{path}?{query}")
            assert r.status_code == 422, (path, query, r.text)
            assert field in r.text
        assert client.get(f"{path}?limit=10&skip=0").status_code == 200
    r = client.get("/v1/throughput?window_s=-5")
    assert r.status_code == 422 and "window_s" in r.text


def test_serve_refuses_an_open_interface_without_a_token(monkeypatch, tmp_path, capsys) -> None:
    from service.cli import main

    monkeypatch.delenv("DEMCAL_API_TOKEN", raising=False)
    code = main(["serve", "--host", "0.0.0.0", "--db", str(tmp_path / "x.sqlite"),
                 "--workers", "0"])
    assert code == 2
    err = capsys.readouterr().err
    assert "DEMCAL_API_TOKEN" in err and "--allow-open" in err
    assert not (tmp_path / "x.sqlite").exists()  # refused before anything was created

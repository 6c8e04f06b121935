"""Calibrations with ``method: bayes`` through the REST API, the real queue and the store.

Runs are completed through the real queue (claim -> complete) with the same *stand-in
response* as ``test_service_workflow.py`` (a fixed quadratic plus seeded noise, payload kind
``synthetic-test-response``): this tests the service's bookkeeping of the Bayesian method in
seconds, not physics.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from engine.calib import BayesCalibration
from service.cli.bayes import write_bayes_files
from service.client import Client
from service.config import Settings
from service.domain import workflow
from service.http.app import create_app
from service.store import queue
from tests.test_service_workflow import TOKEN, synthetic_angle


@pytest.fixture
def env(tmp_path: Path) -> Iterator[tuple[TestClient, Settings]]:
    settings = Settings(db_path=tmp_path / "bayes.sqlite", api_token="tok")
    app = create_app(settings, coordinator=False)
    with TestClient(app) as client:
        yield client, settings


def drain(client: TestClient) -> list[dict]:
    db = client.app.state.db  # type: ignore[attr-defined]
    done = []
    while (job := queue.claim(db, "test", 30)) is not None:
        y = synthetic_angle(job.payload["parameters"], job.payload["seed"])
        queue.complete(db, job, {"kind": "synthetic-test-response", "angle_deg": y},
                       angle_deg=y)
        done.append(job.payload)
    return done


def test_bayes_calibration_runs_end_to_end(env, tmp_path) -> None:  # type: ignore[no-untyped-def]
    client, settings = env
    db = client.app.state.db  # type: ignore[attr-defined]
    body = {"target": 39.0, "method": "bayes", "seed": 7,
            "bayes": {"tolerance": 0.5, "reference": "study-measured"}}
    r = client.post("/v1/calibrations", json=body, headers=TOKEN)
    assert r.status_code == 201, r.text
    cal = r.json()
    assert cal["stage"] == "bayes" and cal["progress"]["bayes"]["total"] == 6
    runs = []
    for _ in range(30):
        runs += drain(client)
        workflow.advance(db, settings, cal["id"])
        cal = client.get(f"/v1/calibrations/{cal['id']}").json()
        if cal["status"] != "running":
            break
    assert cal["status"] == "succeeded", cal.get("error")
    s = cal["summary"]
    assert s["method"] == "bayes" and s["verdict"] == "confirmed"
    assert s["n_simulations"] == len(runs) <= 24
    conf = s["confirmation"]
    assert conf["ci_low"] <= 39.0 <= conf["ci_high"] and conf["n"] == 3
    # the factors held fixed come from the parameter set; the others from the proposals
    assert all(p["parameters"]["nut-nut.restitution"] == 0.38 for p in runs)
    # seeds: batch b's runs from seed + 100 b
    assert sorted({p["seed"] // 100 for p in runs})[0] == 0

    # the same result as engine.calib on the same runs, told in the same order
    decisions = client.get(f"/v1/calibrations/{cal['id']}/decisions").json()
    (d,) = [d for d in decisions if d["stage"] == "bayes"]
    studies = [client.get(f"/v1/studies/{sid}").json() for sid in cal["studies"].values()]
    assert [st["design"] for st in studies] == ["table"] * len(studies)
    from service.domain.bayes_workflow import rebuild, studies_of
    from service.schemas.bayes import BayesMethodSettings
    from service.schemas.study import CalibrationCreate

    with db.read_session() as session:
        from service.store.models import Calibration

        row = session.get(Calibration, cal["id"])
        calib = rebuild(session, CalibrationCreate(**row.request), studies_of(session, row))
    assert isinstance(calib, BayesCalibration) and calib.ask() == []
    assert calib.result().recommended["point"] == d["value"]["recommended"]["point"]
    assert BayesMethodSettings().tolerance == pytest.approx(0.535)

    report = client.get(f"/v1/calibrations/{cal['id']}/report").json()
    assert "Equivalent set" in report["text"] and "bayes" in report["sections"]

    # the Python client rebuilds the same surrogate from the stored runs; the command's report
    # files (result with its sample, run sheet, plots) come from it
    api = Client("http://testserver", token="tok", transport=client._transport)
    again = api.bayes_calibration(cal["id"])
    assert again.result().recommended == calib.result().recommended
    out = tmp_path / "report"
    out.mkdir()
    files = write_bayes_files(api, cal["id"], out)
    assert {f.name for f in files} >= {"bayes_result.json", "bayes_runs.csv",
                                       "bayes_slices.png", "bayes_equivalent_set.png",
                                       "bayes_convergence.png"}
    assert len((out / "bayes_runs.csv").read_text().splitlines()) == len(runs) + 1


def test_bayes_calibrates_two_responses_of_the_same_runs_jointly(env) -> None:  # type: ignore[no-untyped-def]
    client, settings = env
    db = client.app.state.db  # type: ignore[attr-defined]
    body = {"target": 39.0, "method": "bayes", "seed": 3,
            "bayes": {"tolerance": 0.6, "extra_targets": [
                {"response": "silhouette_deg", "target": 37.0, "tolerance": 0.6}]}}
    cal = client.post("/v1/calibrations", json=body, headers=TOKEN).json()
    told = set()
    for _ in range(30):
        while (job := queue.claim(db, "test", 30)) is not None:
            p = job.payload["parameters"]
            y = synthetic_angle(p, job.payload["seed"])
            # a second observable of the same pile that weighs the factors differently
            y2 = y - 2.0 - 3.0 * (p["nut-nut.rolling_friction"] - 0.55)
            queue.complete(db, job, {"kind": "synthetic-test-response", "angle_deg": y,
                                     "silhouette": {"mean_deg": y2}}, angle_deg=y)
            told.add(job.id)
        workflow.advance(db, settings, cal["id"])
        cal = client.get(f"/v1/calibrations/{cal['id']}").json()
        if cal["status"] != "running":
            break
    assert cal["status"] == "succeeded", cal.get("error")
    (d,) = [d for d in client.get(f"/v1/calibrations/{cal['id']}/decisions").json()
            if d["stage"] == "bayes"]
    value = d["value"]
    assert [t["name"] for t in value["targets"]] == ["angle_deg", "silhouette_deg"]
    assert set(value["recommended"]["predicted"]) == {"angle_deg", "silhouette_deg"}
    assert set(value["noise"]) == {"angle_deg", "silhouette_deg"}
    assert value["n_simulations"] == len(told)
    if value["confirmations"]:
        assert set(value["confirmations"][-1]["per_target"]) == {"angle_deg", "silhouette_deg"}


def test_bayes_requests_are_checked_before_anything_is_stored(env) -> None:  # type: ignore[no-untyped-def]
    client, _ = env
    bad = [{"method": "bayes", "bayes": {"factors": [
               {"name": "nut-nut.static_friction", "low": 0.4, "high": 0.9},
               {"name": "nut-nut.static_friction", "low": 0.4, "high": 0.9}]}},
           {"method": "bayes", "bayes": {"factors": [
               {"name": "nut-nut.static_friction", "low": 0.4, "high": 9.0}]}},
           {"method": "bayes", "bayes": {"tolerance": 0}},
           {"method": "bayes", "target_se_deg": 0.2},
           {"method": "gradient"}]
    for body in bad:
        r = client.post("/v1/calibrations", json=body, headers=TOKEN)
        assert r.status_code == 422, (body, r.text)
    assert client.get("/v1/calibrations").json()["count"] == 0
    assert client.get("/v1/jobs").json()["count"] == 0


def test_calibrate_command_flags_make_a_bayes_request() -> None:
    import argparse

    from service.cli.calibrate import add_calibrate_arguments, calibration_body
    from service.schemas.study import CalibrationCreate

    p = argparse.ArgumentParser()
    add_calibrate_arguments(p)
    req = CalibrationCreate(**calibration_body(p.parse_args(
        ["--method", "bayes", "--tolerance", "0.4", "--max-simulations", "18",
         "--reference", "study-measured"])))
    assert req.method == "bayes" and req.bayes is not None
    assert (req.bayes.tolerance, req.bayes.max_simulations, req.bayes.reference) == (
        0.4, 18, "study-measured")
    plain = CalibrationCreate(**calibration_body(p.parse_args([])))
    assert plain.method == "rsm" and plain.bayes is None  # the recipe's request is unchanged

"""The Python client and the calibrate command's report writer, over an in-process app.

Runs are completed with a stand-in response (payload kind ``synthetic-test-response``), as in
``test_service_workflow.py``: this checks the client's typing, errors, waiting and the report
folder, not physics. Real simulations through the client: ``test_service_study.py``.
"""

from __future__ import annotations

import json
import random
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.cli import build_parser
from service.cli.calibrate import calibration_body, scene_overrides, write_report
from service.client import ApiError, Client
from service.config import Settings
from service.domain import workflow
from service.http.app import create_app
from service.store import queue


def stand_in_angle(p: dict[str, float], seed: int) -> float:
    """Not a simulation: a fixed function of two parameters plus seeded noise."""
    return (30 + 12 * p["nut-nut.static_friction"] + 6 * p["nut-nut.rolling_friction"]
            + random.Random(seed).gauss(0, 0.2))


@pytest.fixture
def api(tmp_path: Path) -> Iterator[tuple[Client, TestClient, Settings]]:
    settings = Settings(db_path=tmp_path / "c.sqlite", api_token="tok")
    with TestClient(create_app(settings, coordinator=False)) as tc:
        client = Client("http://testserver", token="tok", transport=tc._transport)
        yield client, tc, settings
        client.close()


def drain(tc: TestClient) -> None:
    db = tc.app.state.db  # type: ignore[attr-defined]
    while (job := queue.claim(db, "test", 30)) is not None:
        y = stand_in_angle(job.payload["parameters"], job.payload["seed"])
        queue.complete(db, job, {"kind": "synthetic-test-response", "angle_deg": y},
                       angle_deg=y)


def test_typed_methods_and_errors(api) -> None:  # type: ignore[no-untyped-def]
    client, tc, _ = api
    assert client.health().auth
    specs = client.parameter_specs()
    assert specs.count == len(specs.data) and any(s.name == "nut.shear_modulus"
                                                  for s in specs.data)
    sets = client.list_parameter_sets(latest=True)
    assert {s.name for s in sets.data} >= {"study-measured", "study-calibrated"}
    v1 = client.create_parameter_set("mine", {"nut-nut.static_friction": 0.6})
    v2 = client.create_parameter_set("mine", {"nut-nut.static_friction": 0.7}, base="mine@1")
    assert (v1.version, v2.version) == (1, 2)
    assert client.get_parameter_set("mine@1").values["nut-nut.static_friction"] == 0.6
    with pytest.raises(ApiError) as err:
        client.create_simulation(parameters={"nut-nut.rolling_friction": 1.5})
    assert err.value.status_code == 422
    assert "nut-nut.rolling_friction" in str(err.value) and "allowed 0..1" in str(err.value)
    with pytest.raises(ApiError) as err:
        Client("http://testserver", token="bad", transport=tc._transport).create_probe()
    assert err.value.status_code == 401
    sim = client.create_simulation(replicates=3, seed=5, idempotency_key="k")
    assert [j.seed for j in sim.jobs] == [5, 6, 7] and sim.status == "queued"
    assert client.create_simulation(replicates=3, seed=5, idempotency_key="k").id == sim.id
    with pytest.raises(TimeoutError):
        client.wait_simulation(sim.id, progress=False, timeout=0.2, poll=0.05)
    with pytest.raises(TimeoutError):
        client.wait(sim, progress=True, timeout=0.2, poll=0.05)
    cancelled = client.cancel_simulation(sim.id)
    assert cancelled.status == "cancelled"
    assert client.queue().depth["cancelled"] == 3
    probe = client.create_probe(duration_s=0.0, label="x")
    assert client.get_job(probe.id).kind == "probe"
    assert [e.event for e in client.job_events(probe.id).data] == ["queued"]


def test_calibration_report_folder(api, tmp_path: Path,  # type: ignore[no-untyped-def]
                                   capsys: pytest.CaptureFixture[str]) -> None:
    client, tc, settings = api
    parser = build_parser()
    args = parser.parse_args(["calibrate", "--demo", "--target", "39", "--scene",
                              "cylinder_height_mm=90"])
    body = calibration_body(args)
    assert body["ascent"]["n_steps"] == 5 and body["box_behnken"]["center"] == 3
    assert body["confirmation"]["replicates"] == 3
    assert body["overrides"] == {"cylinder_height_mm": 90}
    cal = client.create_calibration(body)
    db = tc.app.state.db  # type: ignore[attr-defined]
    for _ in range(12):
        drain(tc)
        workflow.advance(db, settings, cal.id)
    seen: list[str] = []
    done = client.wait_calibration(cal.id, progress=True, poll=0.01,
                                   on_stage=lambda c: seen.append(c.stage))
    assert done.status == "succeeded" and seen
    out = tmp_path / "report"
    out.mkdir()
    write_report(client, cal.id, out, body, args, settings, str(db.path))
    names = {p.name for p in out.iterdir()}
    expected = {"report.txt", "report.json", "decisions.json", "settings.json", "database.txt",
                "screening_runs.csv", "steepest_ascent_runs.csv", "box_behnken_runs.csv",
                "confirmation_runs.csv", "screening_pareto.png", "screening_half-normal.png",
                "steepest_ascent_path.png", "box_behnken_predicted-vs-actual.png",
                "box_behnken_contour_01.png", "box_behnken_surface_12.png"}
    assert expected <= names, expected - names
    saved = json.loads((out / "settings.json").read_text())
    assert saved["database"] == str(db.path)
    assert saved["calibration_request"]["confirmation"]["replicates"] == 3
    assert saved["flags"]["demo"] is True
    assert "api_token" not in saved["server_settings"]
    rows = (out / "box_behnken_runs.csv").read_text().splitlines()
    assert len(rows) == 1 + 15 and "angle_deg" in rows[0]
    text = (out / "report.txt").read_text()
    assert "Lack of Fit" in text and "Decision (auto)" in text


def test_scene_overrides_parse() -> None:
    assert scene_overrides(["a=1", "b=2.5", "c=x"]) == {"a": 1, "b": 2.5, "c": "x"}
    with pytest.raises(SystemExit):
        scene_overrides(["novalue"])

"""`demcal gap` and /v1/gap-diagnoses: the request path, bounds, the diagnosis as a queued job
(state, progress, report, refusals, a lost worker) and a small real diagnosis."""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from service.cli import main
from service.client import ApiError, Client
from service.config import Settings
from service.http.app import create_app
from service.store import queue
from service.store.db import Database
from service.store.models import JobEvent, Result
from worker import runner

# a diagnosis of one observation: a second or two once the kernels are compiled
TINY = {"observations": [{"observable": "slide.tan_tilt", "conditions": {"plate": "steel"},
                          "mean": 0.58, "sd": 0.028, "n": 20, "role": "calibration"}],
        "effects": ["lever"]}


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(db_path=tmp_path / "g.sqlite", api_token="tok", warm_up=False,
                    progress_seconds=0, poll_seconds=0.05)


@pytest.fixture
def api(settings: Settings) -> Iterator[Client]:
    with TestClient(create_app(settings, coordinator=False)) as tc:
        client = Client("http://testserver", token="tok", transport=tc._transport)
        yield client
        client.close()


def _work(settings: Settings) -> None:
    """An in-process worker runs what is queued, then returns."""
    runner.Worker(settings, worker_id="w-test").run(exit_when_idle=True)


def test_gap_effects_lists_the_library(capsys):
    assert main(["gap", "effects"]) == 0
    out = capsys.readouterr().out
    for name in ("flattened", "spread", "cohesion", "rolling_form", "lever", "smoother",
                 "kernel", "fill_protocol", "lift_speed", "angle_method"):
        assert name in out


def test_gap_diagnose_needs_a_request_or_study(capsys, tmp_path):
    assert main(["gap", "diagnose"]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"observations": [{"observable": "roll.tan_tilt"}]}))
    assert main(["gap", "diagnose", str(bad), "--quiet"]) == 2
    assert "observations" in capsys.readouterr().err
    # the process count and the stacking seeds are checked before anything runs
    assert main(["gap", "diagnose", "--study", "--jobs", "0", "--quiet"]) == 2
    assert "--jobs in [1, 64]" in capsys.readouterr().err
    assert main(["gap", "benchmark", "--suite", "steel+stacking", "--stacking-seeds", "0"]) == 2
    assert "--stacking-seeds in [1, 50]" in capsys.readouterr().err


def test_gap_benchmark_keeps_each_case_on_disk_as_it_finishes(tmp_path, monkeypatch):
    """A blind case takes minutes: `demcal gap benchmark --out F` writes F after every case,
    so a run stopped in its second case keeps its first. The benchmark is a stand-in that
    finishes one case and then fails."""
    import engine.gap.benchmark as bm

    def one_case_then_stop(n_cases, seed, suite, checkpoint=None, **kw):  # type: ignore[no-untyped-def]
        checkpoint({"kind": "gap_benchmark", "cases_done": 1, "cases": [{"case": 0}]})
        raise KeyboardInterrupt

    monkeypatch.setattr(bm, "run_benchmark", one_case_then_stop)
    out = tmp_path / "bench.json"
    assert main(["gap", "benchmark", "--cases", "2", "--suite", "tiny", "--out", str(out),
                 "--quiet"]) == 130  # interrupted
    assert json.loads(out.read_text())["cases"] == [{"case": 0}]
    assert not (tmp_path / "bench.json.part").exists()


def test_rest_refuses_stacking_observables(api):
    body = {"observations": [{"observable": "stacking.angle", "conditions": {},
                              "mean": 39.59, "sd": 0.535, "n": 20}]}
    with pytest.raises(ApiError) as err:
        api.create_gap_diagnosis(body)
    assert err.value.status_code == 422
    with pytest.raises(ApiError) as err:
        api.get_gap_diagnosis(999999)
    assert err.value.status_code == 404


def test_rest_refuses_conditions_a_bench_test_does_not_take(api):
    """An unknown condition, a number where the test takes a name or one outside its range is a
    422 naming it (it reached the bench test as a keyword and crashed the diagnosis: a 500 with
    a traceback)."""
    for observable, conditions in (("drop.restitution", {"x": 1e7}),
                                   ("slide.tan_tilt", {"n": 3}),
                                   ("slide.tan_tilt", {"load": 80.0}),
                                   ("roll.tan_tilt", {"plate": 1.0}),
                                   ("bulk.density", {"plate": "steel"})):
        body = {"observations": [{"observable": observable, "conditions": conditions,
                                  "mean": 0.5, "sd": 0.1, "n": 10}]}
        with pytest.raises(ApiError) as err:
            api.create_gap_diagnosis(body)
        assert err.value.status_code == 422, observable
        assert next(iter(conditions)) in json.dumps(err.value.detail), observable


def test_rest_diagnosis_names_the_flattening_of_an_edge_rolled_nut(api, settings):
    # lab data of a nut flattened 0.8 of the way to 12.8 mm (mu_r 0.40, simulated): laid flat
    # it rolls at tan 0.546, on its edge at 0.400; the axisymmetric model matches one only
    body = {
        "observations": [
            {"observable": "roll.tan_tilt", "conditions": {"plate": "steel",
                                                           "laid": "thickness"},
             "mean": 0.546, "sd": 0.045, "n": 20, "role": "calibration"},
            {"observable": "roll.tan_tilt", "conditions": {"plate": "steel", "laid": "width"},
             "mean": 0.400, "sd": 0.045, "n": 20, "role": "held_out"}],
        "parameter_set": "study-measured",
        "effects": ["flattened", "lever"],
    }
    out = api.create_gap_diagnosis(body)
    _work(settings)
    done = api.get_gap_diagnosis(out.id)
    assert done.state == "done" and done.report is not None
    report = done.report
    assert report["which"]["best"] == "flattened"
    assert 0.5 < report["which"]["magnitude"] < 1.2
    assert report["how_far"]["held_out_rms_after"] < 0.5 * report["how_far"][
        "held_out_rms_before"]
    lever = next(c for c in report["which"]["candidates"] if c["effect"] == "lever")
    assert lever["identifiable"] is False  # the waist sphere sits on the centre of mass
    again = api.create_gap_diagnosis(body)  # the same request: the stored report
    assert again.state == "done" and again.report == report


def test_a_measurement_outside_its_range_is_refused_before_any_simulation(api):
    """A restitution above 1, a negative tilt, a density of zero, an sd wider than the range:
    not measurements of the test, so a 422 naming the field (at the edge, and in the engine's
    own parse for the CLI), not a half-minute diagnosis of nonsense."""
    from engine.gap.report import parse_request
    from engine.params import ParameterError

    for observable, key, value in (("drop.restitution", "mean", 1.2),
                                   ("roll.tan_tilt", "mean", -7.4e280),
                                   ("bulk.density", "mean", 0.0),
                                   ("slide.tan_tilt", "sd", 50.0)):
        obs = {"observable": observable, "mean": 0.5, "sd": 0.1, "n": 10, key: value}
        with pytest.raises(ApiError) as err:
            api.create_gap_diagnosis({"observations": [obs]})
        assert err.value.status_code == 422, observable
        assert key in json.dumps(err.value.detail), observable
        with pytest.raises(ParameterError) as perr:
            parse_request({"observations": [obs]})
        assert perr.value.field == f"observations.0.{key}"


def test_a_diagnosis_is_queued_at_once(api):
    """The answer comes before any simulation: 202, state queued, nothing to show yet."""
    t0 = time.perf_counter()
    r = api.request("POST", "/gap-diagnoses", json=TINY)
    assert time.perf_counter() - t0 < 5.0
    assert r.status_code == 202
    d = r.json()
    assert d["state"] == "queued" and d["progress"] is None and d["report"] is None
    assert api.get_gap_diagnosis(d["id"]).state == "queued"
    job = api.get_job(d["id"])  # the diagnosis is its job
    assert (job.kind, job.status) == ("gap_diagnosis", "queued")


def test_a_worker_runs_a_diagnosis_to_done_with_progress_on_the_way(api, settings, monkeypatch):
    """Each step the diagnosis finishes is stored as the job's progress, so a read while it
    runs shows it; once done the report is there, written once."""
    seen = []
    store = queue.save_progress

    def save_and_read(db, job, progress, lease_seconds):  # type: ignore[no-untyped-def]
        ok = store(db, job, progress, lease_seconds)
        seen.append(api.get_gap_diagnosis(job.id))
        return ok

    monkeypatch.setattr(runner.queue, "save_progress", save_and_read)
    d = api.create_gap_diagnosis(TINY)
    _work(settings)
    assert seen and all(s.state == "running" for s in seen)
    stages = [s.progress.stage for s in seen if s.progress is not None]
    assert stages[:2] == ["started", "model as given"]
    fractions = [s.progress.fraction for s in seen if s.progress is not None]
    assert fractions == sorted(fractions) and fractions[0] == 0 and 0 < fractions[1] < 1
    done = api.get_gap_diagnosis(d.id)
    assert done.state == "done" and done.error is None and done.attempts == 1
    assert done.progress is not None and done.progress.fraction == 1.0
    assert done.report is not None and done.report["calibration"] == ["slide.tan_tilt[plate=steel]"]
    assert api.wait_gap_diagnosis(d.id, progress=False).report == done.report
    db = Database(settings.db_path)
    with db.read_session() as s:
        assert s.scalar(select(func.count()).select_from(Result)) == 1
    db.dispose()


def test_what_the_api_can_check_is_refused_at_submission(api):
    """An unknown parameter set, a parameter out of range, an unknown contact model, the same
    observation twice: a 422 naming the field, and nothing queued."""
    obs = TINY["observations"][0]
    for change, field in (({"parameter_set": "nosuch"}, "parameter_set"),
                          ({"parameters": {"nut.density": -1.0}}, "nut.density"),
                          ({"model": {"rolling": "nosuch"}}, "rolling"),
                          ({"observations": [obs, obs]}, "observations")):
        with pytest.raises(ApiError) as err:
            api.create_gap_diagnosis({**TINY, **change})
        assert err.value.status_code == 422, field
        assert field in err.value.detail[0]["loc"], field
    assert api.list_jobs().count == 0


def test_a_request_the_engine_refuses_fails_naming_the_field(api, settings):
    """Only the engine knows its effects and its calibration split: it refuses such a request
    before any simulation, the diagnosis fails at once (not retried) and says why."""
    unknown = api.create_gap_diagnosis({**TINY, "effects": ["nosuch"]})
    no_calibration = api.create_gap_diagnosis(
        {**TINY, "observations": [{**TINY["observations"][0], "role": "held_out"}]})
    _work(settings)
    failed = api.get_gap_diagnosis(unknown.id)
    assert failed.state == "failed" and failed.report is None and failed.attempts == 1
    assert failed.error is not None and failed.error.startswith("effects: unknown effect")
    failed = api.get_gap_diagnosis(no_calibration.id)
    assert failed.state == "failed" and failed.error is not None
    assert failed.error.startswith("calibrate: no calibration observables")


def test_a_diagnosis_whose_worker_died_is_run_again(api, settings):
    """A worker that took the diagnosis and died (its lease runs out) does not lose it: the
    next worker takes it over, and the report is written once."""
    d = api.create_gap_diagnosis(TINY)
    db = Database(settings.db_path)
    lost = queue.claim(db, "w-killed", lease_seconds=0.2)
    assert lost is not None and lost.id == d.id
    assert api.get_gap_diagnosis(d.id).state == "running"
    time.sleep(0.3)
    _work(settings)
    done = api.get_gap_diagnosis(d.id)
    assert done.state == "done" and done.attempts == 2
    with pytest.raises(queue.LeaseLost):  # the lost worker, back, writes nothing
        queue.complete(db, lost, {"late": True})
    with db.read_session() as s:
        assert s.scalar(select(func.count()).select_from(Result)) == 1
        events = list(s.scalars(select(JobEvent.event).where(JobEvent.job_id == d.id)))
    db.dispose()
    assert events == ["queued", "claimed", "lease_expired_requeued", "claimed", "succeeded"]


def test_a_queued_diagnosis_survives_a_restart(settings):
    with TestClient(create_app(settings, coordinator=False)) as tc:
        with Client("http://testserver", token="tok", transport=tc._transport) as c:
            ident = c.create_gap_diagnosis(TINY).id
    _work(settings)  # the server is gone; the queue is in the database
    with TestClient(create_app(settings, coordinator=False)) as tc:
        with Client("http://testserver", token="tok", transport=tc._transport) as c:
            assert c.get_gap_diagnosis(ident).state == "done"


def test_cli_diagnose_with_url_queues_it_on_the_server(api, settings, tmp_path, monkeypatch,
                                                       capsys):
    """`demcal gap diagnose OBS.json --url URL`: the server's queue runs it, progress on stderr,
    the report as without a server."""
    import service.client

    transport = api._http._transport
    monkeypatch.setattr(service.client, "Client",
                        lambda url, token=None, timeout=60.0: Client(url, token, timeout,
                                                                       transport=transport))
    request = tmp_path / "obs.json"
    request.write_text(json.dumps(TINY))
    worker = runner.Worker(settings, worker_id="w-cli")
    thread = threading.Thread(target=worker.run, daemon=True)
    thread.start()
    try:
        assert main(["gap", "diagnose", str(request), "--url", "http://testserver",
                     "--token", "tok", "--out", str(tmp_path / "report.json")]) == 0
    finally:
        worker.stop()
        thread.join(timeout=30)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["calibration"] == ["slide.tan_tilt[plate=steel]"]
    err = capsys.readouterr().err
    assert "gap diagnosis 1 on http://testserver" in err and "] done" in err

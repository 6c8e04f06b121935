"""`demcal gap` and /v1/gap-diagnoses: the request path, bounds and a small real diagnosis."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.cli import main
from service.client import ApiError, Client
from service.config import Settings
from service.http.app import create_app


@pytest.fixture
def api(tmp_path: Path) -> Iterator[Client]:
    settings = Settings(db_path=tmp_path / "g.sqlite", api_token="tok")
    with TestClient(create_app(settings, coordinator=False)) as tc:
        client = Client("http://testserver", token="tok", transport=tc._transport)
        yield client
        client.close()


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


def test_rest_refuses_stacking_observables_synchronously(api):
    body = {"observations": [{"observable": "stacking.angle", "conditions": {},
                              "mean": 39.59, "sd": 0.535, "n": 20}]}
    with pytest.raises(ApiError) as err:
        api.create_gap_diagnosis(body)
    assert err.value.status_code == 422
    with pytest.raises(ApiError) as err:
        api.get_gap_diagnosis("nosuchid")
    assert err.value.status_code == 404


def test_rest_refuses_conditions_a_bench_test_does_not_take(api):
    """An unknown condition, or a number where the test takes a name, is a 422 naming it (it
    reached the bench test as a keyword and crashed the diagnosis: a 500 with a traceback)."""
    for observable, conditions in (("drop.restitution", {"x": 1e7}),
                                   ("slide.tan_tilt", {"n": 3}),
                                   ("roll.tan_tilt", {"plate": 1.0}),
                                   ("bulk.density", {"plate": "steel"})):
        body = {"observations": [{"observable": observable, "conditions": conditions,
                                  "mean": 0.5, "sd": 0.1, "n": 10}]}
        with pytest.raises(ApiError) as err:
            api.create_gap_diagnosis(body)
        assert err.value.status_code == 422, observable
        assert next(iter(conditions)) in json.dumps(err.value.detail), observable


def test_rest_diagnosis_names_the_flattening_of_an_edge_rolled_nut(api):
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
    report = out["report"]
    assert report["which"]["best"] == "flattened"
    assert 0.5 < report["which"]["magnitude"] < 1.2
    assert report["how_far"]["held_out_rms_after"] < 0.5 * report["how_far"][
        "held_out_rms_before"]
    lever = next(c for c in report["which"]["candidates"] if c["effect"] == "lever")
    assert lever["identifiable"] is False  # the waist sphere sits on the centre of mass
    assert api.get_gap_diagnosis(out["id"])["report"]["which"]["best"] == "flattened"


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

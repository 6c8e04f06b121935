"""The API probed with generated inputs (schemathesis over the app's own OpenAPI).

Every operation gets requests generated from its schema, valid and invalid, with the token; each
answer must be documented (status, content type, body schema) and never a server error. After
the run the database must hold no non-finite number. The default run is bounded (a few examples
per operation, about a minute); ``-m slow`` runs many more (``DEMCAL_FUZZ_EXAMPLES`` sets it).

The acceptance run is schemathesis's CLI against a running ``demcal serve`` with every check
and phase (``DEMCAL_API_TOKEN=tok demcal serve --workers 0``, then ``st run
http://127.0.0.1:8000/openapi.json --checks all --phases examples,coverage,fuzzing,stateful
--max-time 600 -H "Authorization: Bearer tok" --baseline tests/schemathesis-baseline.json``).
The baseline holds its one known limitation: rules across fields (a factor's low below its
high, a design needs factors, max_replicates only with target_se_deg, a diagnosis takes each
observation once) that JSON Schema cannot carry, so a schema-valid request can get a
422 naming the rule (``positive_data_acceptance``, status 422, on those five operations only).
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

schemathesis = pytest.importorskip("schemathesis")

from db_scan import non_finite_cells  # noqa: E402
from fastapi.testclient import TestClient  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis.errors import Unsatisfiable  # noqa: E402
from schemathesis import GenerationMode, checks  # noqa: E402

from service.config import Settings  # noqa: E402
from service.http.app import create_app  # noqa: E402

TOKEN = {"Authorization": "Bearer fuzz-token"}
CHECKS = [checks.not_a_server_error, checks.status_code_conformance,
          checks.content_type_conformance, checks.response_schema_conformance,
          checks.response_headers_conformance]


def _app(tmp: Path):  # type: ignore[no-untyped-def]
    return create_app(Settings(db_path=tmp / "fuzz.sqlite", api_token="fuzz-token"),
                      coordinator=False)




@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def app(fuzz_dir: Path) -> Iterator[object]:
    application = _app(fuzz_dir)
    with TestClient(application):  # runs the lifespan: tables, seeded sets
        yield application


def _schema(app):  # type: ignore[no-untyped-def]
    return schemathesis.openapi.from_asgi("/openapi.json", app)


# A valid-looking diagnosis is queued, not run (no worker here), so its positive cases answer at
# once like any other operation's. They once ran a diagnosis each (34 s: one went past the
# transport's 10 s default read timeout), hence the generous ``REQUEST_TIMEOUT_S``.
REQUEST_TIMEOUT_S = 600.0


def _describe(exc: BaseException, depth: int = 0) -> str:
    """An exception with its sub-exceptions (a hypothesis flaky report hides the cause)."""
    text = f"{type(exc).__name__}: {str(exc)[:1500]}"
    for sub in getattr(exc, "exceptions", ())[:3] if depth < 3 else ():
        text += "\n  " + _describe(sub, depth + 1).replace("\n", "\n  ")
    return text


def _run(app, examples: int) -> tuple[int, list[str]]:  # type: ignore[no-untyped-def]
    """Run every operation with ``examples`` generated cases; (cases run, failures)."""
    schema = _schema(app)
    failures: list[str] = []
    n = 0
    operations = [result.ok() for result in schema.get_all_operations()]
    for operation, mode in itertools.product(operations, GenerationMode):
        strategy = operation.as_strategy(generation_mode=mode)
        label = f"{operation.label} ({mode.value})"

        @settings(max_examples=examples, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(strategy)
        def one(case) -> None:  # type: ignore[no-untyped-def]
            nonlocal n
            n += 1
            case.call_and_validate(headers=TOKEN, checks=CHECKS, timeout=REQUEST_TIMEOUT_S)

        try:
            one()
        except Unsatisfiable:  # nothing to make invalid (an operation without parameters)
            continue
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # noqa: BLE001 - a failure group; reported together
            failures.append(f"{label}: {_describe(exc)}")
    return n, failures


def _check(app, fuzz_dir: Path, examples: int) -> None:  # type: ignore[no-untyped-def]
    t0 = time.perf_counter()
    n, failures = _run(app, examples)
    print(f"schemathesis: {n} cases, {time.perf_counter() - t0:.0f} s, "
          f"{len(failures)} failing operation(s)")
    assert n > 0
    assert not failures, f"{len(failures)} failing operation(s):\n" + "\n\n".join(failures)
    assert non_finite_cells(fuzz_dir / "fuzz.sqlite") == []


def test_generated_requests_get_documented_answers_and_no_server_error(app, fuzz_dir) -> None:  # type: ignore[no-untyped-def]
    _check(app, fuzz_dir, int(os.environ.get("DEMCAL_FUZZ_EXAMPLES", "30")))


@pytest.mark.slow
def test_generated_requests_long_run(app, fuzz_dir) -> None:  # type: ignore[no-untyped-def]
    _check(app, fuzz_dir, int(os.environ.get("DEMCAL_FUZZ_EXAMPLES_SLOW", "300")))


def test_the_schema_carries_every_rule_json_schema_can(app) -> None:  # type: ignore[no-untyped-def]
    """What a request must hold is in the OpenAPI where JSON Schema can say it (a generated
    valid request is then accepted): each parameter's range, the served observables, a
    screening's factors, the replicate cap; the rules across fields are in the descriptions."""
    from engine.params import PARAMETER_SPECS

    schemas = app.openapi()["components"]["schemas"]
    for model, field in (("ParameterSetCreate", "values"), ("SimulationCreate", "parameters"),
                         ("StudyCreate", "fixed"), ("CalibrationCreate", "fixed")):
        ranges = schemas[model]["properties"][field]["properties"]
        assert set(ranges) == set(PARAMETER_SPECS), model
        spec = PARAMETER_SPECS["nut.poisson_ratio"]
        assert (ranges[spec.name]["minimum"], ranges[spec.name]["maximum"]) == (spec.low,
                                                                                spec.high)
    from engine.gap.observables import BENCH_OBSERVABLES, OBSERVABLES

    for name in BENCH_OBSERVABLES:  # each bench observable: its mean's range and conditions
        spec = OBSERVABLES[name]
        title = "".join(p.capitalize() for p in name.replace(".", "_").split("_"))
        obs = schemas[f"{title}Observation"]["properties"]
        assert obs["observable"]["const"] == name
        assert (obs["mean"]["minimum"], obs["mean"]["maximum"]) == (spec.low, spec.high)
        conditions = schemas[f"{title}Conditions"]
        assert set(conditions.get("properties", {})) == {c.name for c in spec.conditions}
        assert conditions["additionalProperties"] is False
    assert schemas["ScreeningSettings"]["properties"]["factors"]["minItems"] == 1
    cap = schemas["SimulationCreate"]["properties"]["max_replicates"]["anyOf"][0]
    assert cap["minimum"] == 3
    assert "low must be" in schemas["FactorIn"]["description"]
    assert "needs at least one" in schemas["StudyCreate"]["properties"]["factors"]["description"]
    from engine.dem.materials import MODEL_CHOICES
    from engine.scenes.presets import SETTING_RANGES

    overrides = schemas["StackingOverrides"]["properties"]  # the engine's ranges, each shown
    for name, allowed in SETTING_RANGES.items():
        shown = next(s for s in overrides[name]["anyOf"] if s.get("type") != "null")
        assert shown["maximum"] == allowed.high, name
        assert shown["exclusiveMinimum" if allowed.low_open else "minimum"] == allowed.low, name
    slots = schemas["SimulationCreate"]["properties"]["model"]["anyOf"][0]["properties"]
    assert {s: tuple(slots[s]["enum"]) for s in MODEL_CHOICES} == MODEL_CHOICES

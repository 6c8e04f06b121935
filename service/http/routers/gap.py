"""Sim-to-real gap diagnoses (docs/gap.md).

``POST /v1/gap-diagnoses`` runs a diagnosis synchronously, in a child process
(``python -m engine.gap.report``: the API process never loads the simulator), bounded in size
so that it returns within minutes: at most 12 observations, bench-test observables only (the
stacking angle needs many minutes per model evaluation: use ``demcal gap diagnose`` for it).
The report is kept under the files folder and can be read again by id.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import uuid
from typing import Annotated, Any, Literal, Union

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, ConfigDict, Field, create_model

from engine.gap.observables import (
    BENCH_OBSERVABLES,
    MAX_REPEATS,
    OBSERVABLES,
    ConditionSpec,
    ObservableSpec,
)
from service.http.deps import Auth, CurrentSettings

router = APIRouter(tags=["gap"])

log = logging.getLogger(__name__)
SYNC_OBSERVABLES = set(BENCH_OBSERVABLES)
MAX_SYNC_OBSERVATIONS = 12
TIMEOUT_S = 1800.0


def _condition_type(cond: ConditionSpec) -> Any:
    if cond.choices:
        return Literal[cond.choices]  # type: ignore[valid-type]
    return Annotated[float, Field(ge=cond.low, le=cond.high,
                                  description=f"{cond.description} ({cond.unit})")]


def _observation_model(spec: ObservableSpec) -> type[BaseModel]:
    """The request model of one observable, built from its spec (engine.gap.observables):
    the mean's range, the test's conditions (names, choices and ranges) in the JSON Schema."""
    title = "".join(part.capitalize() for part in spec.name.replace(".", "_").split("_"))
    conditions = create_model(  # type: ignore[call-overload]
        f"{title}Conditions", __config__=ConfigDict(extra="forbid"),
        **{c.name: (_condition_type(c) | None, Field(default=None, description=c.description))
           for c in spec.conditions})
    unit = f" ({spec.unit})" if spec.unit else ""
    return create_model(  # type: ignore[call-overload, no-any-return]
        f"{title}Observation",
        __doc__=f"One lab measurement of {spec.name}: {spec.description}.",
        observable=(Literal[spec.name], ...),  # type: ignore[valid-type]
        conditions=(conditions, Field(default_factory=conditions,
                                      description="the test's settings (others are refused)")),
        mean=(float, Field(ge=spec.low, le=spec.high, description=f"the mean{unit}")),
        sd=(float, Field(ge=0, le=spec.high - spec.low,
                         description=f"the sd over the repeats{unit}")),
        n=(int, Field(ge=1, le=MAX_REPEATS, description="the number of repeats")),
        role=(Literal["", "calibration", "held_out"], ""),
    )


OBSERVATION_MODELS = tuple(_observation_model(OBSERVABLES[n]) for n in BENCH_OBSERVABLES)
GapObservation = Annotated[Union[OBSERVATION_MODELS],  # type: ignore[valid-type]  # noqa: UP007
                           Field(discriminator="observable")]
"""A bench-test observation; ``observable`` picks its model (the stacking angle is not served
synchronously: ``demcal gap diagnose``)."""


class GapDiagnosisCreate(BaseModel):
    observations: list[GapObservation] = Field(
        min_length=1, max_length=MAX_SYNC_OBSERVATIONS,
        description="at least one with role calibration: a rule across items, so not in the "
                    "JSON Schema (a 422 names it)")
    parameter_set: str | None = "study-calibrated"
    parameters: dict[str, float] = Field(default_factory=dict)
    model: dict[str, str] = Field(default_factory=dict)
    calibrate: list[str] | None = None
    effects: list[str] | None = Field(default=None, max_length=32)
    seed: int = Field(default=0, ge=0, le=2**31 - 1)


class GapDiagnosisPublic(BaseModel):
    id: str
    report: dict[str, Any]


def _folder(settings: CurrentSettings):
    folder = settings.files_dir / "gap"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@router.post("/gap-diagnoses", response_model=GapDiagnosisPublic,
             status_code=status.HTTP_201_CREATED, dependencies=Auth)
def create_gap_diagnosis(body: GapDiagnosisCreate,
                         settings: CurrentSettings) -> GapDiagnosisPublic:
    """Diagnose the observations against the model: where the gap lies, which effect explains
    it, how far it shrinks. Synchronous (minutes), bench-test observables only."""
    request = body.model_dump()
    for o in request["observations"]:  # a condition not given takes the test's default
        o["conditions"] = {k: v for k, v in o["conditions"].items() if v is not None}
    try:
        proc = subprocess.run([sys.executable, "-m", "engine.gap.report"],
                              input=json.dumps(request), capture_output=True, text=True,
                              timeout=TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        raise HTTPException(status.HTTP_504_GATEWAY_TIMEOUT,
                            detail=f"diagnosis took over {TIMEOUT_S:g} s") from None
    try:
        out = json.loads(proc.stdout)
    except json.JSONDecodeError:
        log.error("gap diagnosis failed:\n%s", proc.stderr[-8000:])
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise HTTPException(status.HTTP_500_INTERNAL_SERVER_ERROR,
                            detail=f"diagnosis failed: {last[-300:]}") from None
    if proc.returncode == 2 and "error" in out:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, detail=[{
            "loc": ["body", *str(out.get("field", "")).split(".")], "msg": out["error"],
            "type": "value_error"}])
    if proc.returncode != 0:  # the traceback to the log, its last line to the client
        log.error("gap diagnosis failed:\n%s", proc.stderr[-8000:])
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise HTTPException(status.HTTP_500_INTERNAL_SERVER_ERROR,
                            detail=f"diagnosis failed: {last[-300:]}")
    ident = uuid.uuid4().hex[:12]
    (_folder(settings) / f"{ident}.json").write_text(json.dumps(out))
    return GapDiagnosisPublic(id=ident, report=out)


@router.get("/gap-diagnoses/{diagnosis_id}", response_model=GapDiagnosisPublic)
def get_gap_diagnosis(diagnosis_id: str, settings: CurrentSettings) -> GapDiagnosisPublic:
    """A stored diagnosis report."""
    if not diagnosis_id.isalnum() or len(diagnosis_id) > 32:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail="no such diagnosis")
    path = _folder(settings) / f"{diagnosis_id}.json"
    if not path.exists():
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail="no such diagnosis")
    return GapDiagnosisPublic(id=diagnosis_id, report=json.loads(path.read_text()))

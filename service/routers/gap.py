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
from typing import Any

from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, Field

from service.deps import Auth, CurrentSettings

router = APIRouter(tags=["gap"])

log = logging.getLogger(__name__)
SYNC_OBSERVABLES = {"drop.restitution", "slide.tan_tilt", "roll.tan_tilt", "bulk.density"}
MAX_SYNC_OBSERVATIONS = 12
SYNC_CONDITIONS: dict[str, dict[str, type]] = {
    "drop.restitution": {"plate": str, "height_m": float},
    "slide.tan_tilt": {"plate": str},
    "roll.tan_tilt": {"plate": str, "laid": str},
    "bulk.density": {},
}
"""The conditions each bench test takes (``engine.scenes.bench``: its keyword settings; the
run's n and seed are the diagnosis's own) and their type; the test checks the values."""
TIMEOUT_S = 1800.0


class GapObservation(BaseModel):
    observable: str = Field(description="drop.restitution, slide.tan_tilt, roll.tan_tilt, "
                                        "bulk.density",
                            json_schema_extra={"enum": list[Any](sorted(SYNC_OBSERVABLES))})
    conditions: dict[str, str | float] = Field(
        default_factory=dict,
        description="the test's settings: drop.restitution plate ('steel', 'nut'), height_m; "
                    "slide.tan_tilt plate; roll.tan_tilt plate, laid ('thickness', 'width'); "
                    "bulk.density none (a rule across fields: a 422 names an unknown one)")
    mean: float
    sd: float = Field(ge=0)
    n: int = Field(ge=1, le=100000)
    role: str = Field(default="", pattern="^(|calibration|held_out)$")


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
    for i, o in enumerate(body.observations):
        if o.observable not in SYNC_OBSERVABLES:
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, detail=[{
                "loc": ["body", "observations", i, "observable"],
                "msg": f"{o.observable!r} not served synchronously; allowed: "
                       + ", ".join(sorted(SYNC_OBSERVABLES)) + " (the stacking angle: "
                       "demcal gap diagnose)", "type": "value_error"}])
        known = SYNC_CONDITIONS[o.observable]
        for name, value in o.conditions.items():
            kind = known.get(name)
            if kind is None or isinstance(value, str) != (kind is str):
                raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, detail=[{
                    "loc": ["body", "observations", i, "conditions", name],
                    "msg": (f"{o.observable} takes " + (", ".join(
                        f"{k} ({'text' if t is str else 'a number'})" for k, t in known.items())
                        or "no conditions")),
                    "type": "value_error"}])
    try:
        proc = subprocess.run([sys.executable, "-m", "engine.gap.report"],
                              input=body.model_dump_json(), capture_output=True, text=True,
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

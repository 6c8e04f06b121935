"""Sim-to-real gap diagnoses (docs/gap.md).

``POST /v1/gap-diagnoses`` runs a diagnosis synchronously, in a child process
(``python -m engine.gap.report``: the API process never loads the simulator), bounded in size
so that it returns within minutes: at most 12 observations, bench-test observables only (the
stacking angle needs many minutes per model evaluation: use ``demcal gap diagnose`` for it).
The report is kept under the files folder and can be read again by id.
"""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, status

from service.domain import gap
from service.http.deps import Auth, CurrentSettings
from service.schemas.gap import GapDiagnosisCreate, GapDiagnosisPublic

router = APIRouter(tags=["gap"])


@router.post("/gap-diagnoses", response_model=GapDiagnosisPublic,
             status_code=status.HTTP_201_CREATED, dependencies=Auth)
def create_gap_diagnosis(body: GapDiagnosisCreate,
                         settings: CurrentSettings) -> GapDiagnosisPublic:
    """Diagnose the observations against the model: where the gap lies, which effect explains
    it, how far it shrinks. Synchronous (minutes), bench-test observables only."""
    try:
        out = gap.run_diagnosis(body)
    except gap.DiagnosisTimeout as exc:
        raise HTTPException(status.HTTP_504_GATEWAY_TIMEOUT, detail=str(exc)) from None
    except gap.DiagnosisFailed as exc:
        raise HTTPException(status.HTTP_500_INTERNAL_SERVER_ERROR, detail=str(exc)) from None
    except gap.DiagnosisRefused as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_ENTITY, detail=[{
            "loc": ["body", *exc.field.split(".")], "msg": exc.message,
            "type": "value_error"}]) from None
    return GapDiagnosisPublic(id=gap.store_report(settings.files_dir, out), report=out)


@router.get("/gap-diagnoses/{diagnosis_id}", response_model=GapDiagnosisPublic)
def get_gap_diagnosis(diagnosis_id: str, settings: CurrentSettings) -> GapDiagnosisPublic:
    """A stored diagnosis report."""
    report = gap.load_report(settings.files_dir, diagnosis_id)
    if report is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail="no such diagnosis")
    return GapDiagnosisPublic(id=diagnosis_id, report=report)

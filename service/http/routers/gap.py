"""Sim-to-real gap diagnoses (docs/gap.md).

``POST /v1/gap-diagnoses`` checks a request and queues its diagnosis as a job (a worker runs
it: half a minute for a few bench observations); it answers at once, 202 with the diagnosis's
id and state. ``GET /v1/gap-diagnoses/{id}`` shows its state (queued, running, done, failed),
its progress while it runs, the report once done and the reason once failed. Bounded in size:
at most 12 observations, bench-test observables only (the stacking angle needs many minutes
per model evaluation: use ``demcal gap diagnose`` for it).
"""

from __future__ import annotations

from fastapi import APIRouter, status

from service.domain import gap
from service.http.deps import DB, Auth, CurrentSettings, ReadSession
from service.http.edge import Id
from service.schemas.gap import GapDiagnosisCreate, GapDiagnosisPublic

router = APIRouter(tags=["gap"])


@router.post("/gap-diagnoses", response_model=GapDiagnosisPublic,
             status_code=status.HTTP_202_ACCEPTED, dependencies=Auth)
def create_gap_diagnosis(body: GapDiagnosisCreate, db: DB,
                         settings: CurrentSettings) -> GapDiagnosisPublic:
    """Queue a diagnosis of the observations against the model: where the gap lies, which
    effect explains it, how far it shrinks. Answers at once (state ``queued``, or ``done``
    when the same request's report is stored already); poll ``GET`` for the report."""
    with db.write_session() as session:
        return gap.create_diagnosis(session, settings, body)


@router.get("/gap-diagnoses/{diagnosis_id}", response_model=GapDiagnosisPublic)
def get_gap_diagnosis(diagnosis_id: Id, session: ReadSession) -> GapDiagnosisPublic:
    """A diagnosis: its state, progress (the step it finished last, the fraction done), the
    report once done, the error once failed."""
    return gap.get_diagnosis(session, diagnosis_id)

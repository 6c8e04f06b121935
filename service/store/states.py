"""The states of the store's rows, one source each (pure Python, no SQLAlchemy): the tables and
the queue use these names, and the API's records show them as enums in the OpenAPI."""

from __future__ import annotations

from typing import Literal

JobStatusName = Literal["queued", "running", "succeeded", "failed", "cancelled"]
"""Life of a job: queued -> running -> succeeded | failed | cancelled (running -> queued again
when its lease expires or an attempt fails with attempts left)."""

JobKindName = Literal["stacking_angle", "probe", "gap_diagnosis"]
"""What a job computes. ``probe`` runs no physics: it checks the queue end to end;
``gap_diagnosis`` is one sim-to-real gap diagnosis (docs/gap.md), its report the result."""

GapDiagnosisState = Literal["queued", "running", "done", "failed"]
"""A gap diagnosis as the API shows it, read off its job: queued, running, then done
(succeeded) or failed (failed or cancelled; the reason in its error)."""

WorkerState = Literal["starting", "warming", "idle", "busy", "stopped", "lost"]
"""A worker's state as its heartbeat reports it (``lost``: no heartbeat for three intervals)."""

CalibrationStatus = Literal["running", "paused", "succeeded", "failed", "cancelled"]

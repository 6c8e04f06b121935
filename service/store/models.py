"""Database tables (SQLAlchemy 2 declarative). Times are Unix seconds (float, UTC).

A *job* is one simulation (or one probe) in the queue; a *result* is what one job computed and is
written once, in the transaction that marks its job succeeded. Simulations, studies and
calibrations own jobs; a job whose result was reused points at another job's result row.
"""

from __future__ import annotations

import enum
import time
from typing import Any, get_args

from sqlalchemy import (
    JSON,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from service.store.states import JobKindName, JobStatusName


def now() -> float:
    """Current Unix time in seconds."""
    return time.time()


class Base(DeclarativeBase):
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


JobStatus = enum.StrEnum("JobStatus", [(s, s) for s in get_args(JobStatusName)])
"""A job's status (the names and their life: ``service.store.states.JobStatusName``)."""

FINISHED = (JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled)

JobKind = enum.StrEnum("JobKind", [(k, k) for k in get_args(JobKindName)])
"""What a job computes (``service.store.states.JobKindName``)."""


class ParameterSet(Base):
    __tablename__ = "parameter_sets"
    __table_args__ = (UniqueConstraint("name", "version"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(100), index=True)
    version: Mapped[int] = mapped_column(Integer)
    description: Mapped[str] = mapped_column(Text, default="")
    values: Mapped[dict[str, Any]] = mapped_column(JSON)  # full, validated, SI
    builtin: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[float] = mapped_column(Float, default=now)


class Job(Base):
    __tablename__ = "jobs"
    __table_args__ = (Index("ix_jobs_claim", "status", "priority", "available_at"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    kind: Mapped[str] = mapped_column(String(32), default=JobKind.stacking_angle.value)
    status: Mapped[str] = mapped_column(String(16), default=JobStatus.queued.value, index=True)
    priority: Mapped[int] = mapped_column(Integer, default=0)
    payload: Mapped[dict[str, Any]] = mapped_column(JSON)  # parameters, preset, seed, ...
    cache_key: Mapped[str] = mapped_column(String(64), index=True)
    force: Mapped[bool] = mapped_column(Boolean, default=False)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=3)
    available_at: Mapped[float] = mapped_column(Float, default=now)
    lease_owner: Mapped[str | None] = mapped_column(String(100), nullable=True)
    lease_expires_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    heartbeat_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    progress: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    result_id: Mapped[int | None] = mapped_column(ForeignKey("results.id"), nullable=True)
    reused: Mapped[bool] = mapped_column(Boolean, default=False)
    worker_id: Mapped[str | None] = mapped_column(String(100), nullable=True)  # last runner
    simulation_id: Mapped[int | None] = mapped_column(
        ForeignKey("simulations.id"), nullable=True, index=True
    )
    created_at: Mapped[float] = mapped_column(Float, default=now)
    started_at: Mapped[float | None] = mapped_column(Float, nullable=True)
    finished_at: Mapped[float | None] = mapped_column(Float, nullable=True)


class Result(Base):
    """What one job computed. ``job_id`` is unique: a job's result is stored exactly once."""

    __tablename__ = "results"

    id: Mapped[int] = mapped_column(primary_key=True)
    job_id: Mapped[int] = mapped_column(Integer, unique=True)  # the job that computed it
    kind: Mapped[str] = mapped_column(String(32))
    cache_key: Mapped[str] = mapped_column(String(64), index=True)
    angle_deg: Mapped[float | None] = mapped_column(Float, nullable=True)
    payload: Mapped[dict[str, Any]] = mapped_column(JSON)
    files_dir: Mapped[str | None] = mapped_column(Text, nullable=True)
    wall_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    created_at: Mapped[float] = mapped_column(Float, default=now)


class Simulation(Base):
    """One parameter set on one preset, run as ``replicates`` jobs with seeds seed, seed+1, ..."""

    __tablename__ = "simulations"

    id: Mapped[int] = mapped_column(primary_key=True)
    parameter_set: Mapped[str | None] = mapped_column(String(120), nullable=True)
    parameters: Mapped[dict[str, Any]] = mapped_column(JSON)
    preset: Mapped[str] = mapped_column(String(16))
    replicates: Mapped[int] = mapped_column(Integer)
    seed: Mapped[int] = mapped_column(Integer)
    force: Mapped[bool] = mapped_column(Boolean, default=False)
    idempotency_key: Mapped[str | None] = mapped_column(String(200), unique=True, nullable=True)
    request_hash: Mapped[str] = mapped_column(String(64))
    created_at: Mapped[float] = mapped_column(Float, default=now)


class Study(Base):
    """A design request over factors, expanded into runs (one job each)."""

    __tablename__ = "studies"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), default="")
    design: Mapped[str] = mapped_column(String(32))
    request: Mapped[dict[str, Any]] = mapped_column(JSON)  # the validated create body
    design_info: Mapped[dict[str, Any]] = mapped_column(JSON)  # what the design module returned
    base_parameters: Mapped[dict[str, Any]] = mapped_column(JSON)
    preset: Mapped[str] = mapped_column(String(16))
    calibration_id: Mapped[int | None] = mapped_column(
        ForeignKey("calibrations.id"), nullable=True, index=True
    )
    stage: Mapped[str | None] = mapped_column(String(32), nullable=True)
    superseded: Mapped[bool] = mapped_column(Boolean, default=False)
    cancelled: Mapped[bool] = mapped_column(Boolean, default=False)
    idempotency_key: Mapped[str | None] = mapped_column(String(200), unique=True, nullable=True)
    request_hash: Mapped[str] = mapped_column(String(64), default="")
    created_at: Mapped[float] = mapped_column(Float, default=now)


class Confirmation(Base):
    """Replicate runs at one point of a study's fitted model, checked against its prediction."""

    __tablename__ = "confirmations"

    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"), index=True)
    point: Mapped[dict[str, Any]] = mapped_column(JSON)  # natural units, factor name -> value
    target: Mapped[float | None] = mapped_column(Float, nullable=True)
    request: Mapped[dict[str, Any]] = mapped_column(JSON)  # model / terms / alpha used
    superseded: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[float] = mapped_column(Float, default=now)


class StudyRun(Base):
    """One row of a study's design (``confirmation_id`` None) or one confirmation replicate."""

    __tablename__ = "study_runs"
    __table_args__ = (Index("ix_study_runs_study", "study_id", "run_order"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("studies.id"))
    confirmation_id: Mapped[int | None] = mapped_column(
        ForeignKey("confirmations.id"), nullable=True
    )
    run_order: Mapped[int] = mapped_column(Integer)  # 1-based order the runs were queued in
    std_order: Mapped[int] = mapped_column(Integer)  # 1-based row of the design matrix
    coded: Mapped[dict[str, Any]] = mapped_column(JSON)  # factor name -> coded level
    parameters: Mapped[dict[str, Any]] = mapped_column(JSON)  # full set, SI
    seed: Mapped[int] = mapped_column(Integer)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id"))


class Calibration(Base):
    """The study's whole workflow as one resource: screening -> steepest ascent -> Box-Behnken
    -> optimum -> confirmation, each step's decision recorded in ``calibration_decisions``."""

    __tablename__ = "calibrations"

    id: Mapped[int] = mapped_column(primary_key=True)
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), default="running")
    stage: Mapped[str] = mapped_column(String(32), default="screening")
    revision: Mapped[int] = mapped_column(Integer, default=0)  # bumps on every transition
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    idempotency_key: Mapped[str | None] = mapped_column(String(200), unique=True, nullable=True)
    request_hash: Mapped[str] = mapped_column(String(64), default="")
    created_at: Mapped[float] = mapped_column(Float, default=now)
    updated_at: Mapped[float] = mapped_column(Float, default=now)


class CalibrationDecision(Base):
    __tablename__ = "calibration_decisions"

    id: Mapped[int] = mapped_column(primary_key=True)
    calibration_id: Mapped[int] = mapped_column(ForeignKey("calibrations.id"), index=True)
    stage: Mapped[str] = mapped_column(String(32))
    source: Mapped[str] = mapped_column(String(8))  # "auto" or "user"
    value: Mapped[dict[str, Any]] = mapped_column(JSON)  # what was decided
    evidence: Mapped[dict[str, Any]] = mapped_column(JSON)  # the table it was decided on
    superseded: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[float] = mapped_column(Float, default=now)


class WorkerRecord(Base):
    """A worker process as it last reported itself (its heartbeat)."""

    __tablename__ = "workers"

    id: Mapped[str] = mapped_column(String(100), primary_key=True)
    hostname: Mapped[str] = mapped_column(String(200))
    pid: Mapped[int] = mapped_column(Integer)
    state: Mapped[str] = mapped_column(String(16), default="starting")
    current_job_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    jobs_succeeded: Mapped[int] = mapped_column(Integer, default=0)
    jobs_failed: Mapped[int] = mapped_column(Integer, default=0)
    engine_version: Mapped[str] = mapped_column(String(32), default="")
    started_at: Mapped[float] = mapped_column(Float, default=now)
    heartbeat_at: Mapped[float] = mapped_column(Float, default=now)


class JobEvent(Base):
    """Append-only history of a job: claimed, lease expired, retried, succeeded, ..."""

    __tablename__ = "job_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    job_id: Mapped[int] = mapped_column(Integer, index=True)
    at: Mapped[float] = mapped_column(Float, default=now)
    event: Mapped[str] = mapped_column(String(32))
    worker_id: Mapped[str | None] = mapped_column(String(100), nullable=True)
    attempt: Mapped[int] = mapped_column(Integer, default=0)
    detail: Mapped[str | None] = mapped_column(Text, nullable=True)

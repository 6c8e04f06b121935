"""Request and response records of the HTTP API (layered: ``*Create`` in, ``*Public`` out, lists
as ``{"data": [...], "count": n}``). The Python client parses responses into these same classes."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from engine.scenes.presets import PresetName

Preset = PresetName
JobStatusName = Literal["queued", "running", "succeeded", "failed", "cancelled"]
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$"


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


# -- parameter sets --------------------------------------------------------------------------
class ParameterSpecPublic(_Out):
    name: str
    unit: str
    low: float
    high: float
    description: str
    display_unit: str
    display_scale: float


class ParameterSpecsPublic(_Out):
    data: list[ParameterSpecPublic]
    count: int


class ParameterSetCreate(BaseModel):
    """A new version of a named set: ``values`` on top of ``base`` (a set reference) or the
    engine defaults. Names and ranges are the engine's (SI units)."""

    name: str = Field(pattern=NAME_PATTERN, description="set name; a new version if it exists")
    description: str = Field("", max_length=2000)
    values: dict[str, float] = Field(default_factory=dict)
    base: str | None = Field(None, description="start from this set ('name' or 'name@version')")


class ParameterSetPublic(_Out):
    id: int
    name: str
    version: int
    description: str
    values: dict[str, float]
    builtin: bool
    created_at: datetime


class ParameterSetsPublic(_Out):
    data: list[ParameterSetPublic]
    count: int


# -- jobs ------------------------------------------------------------------------------------
class ProgressPublic(BaseModel):
    """A run's latest progress report (stage, simulated time of its expected total)."""

    model_config = ConfigDict(extra="allow")
    stage: str = ""
    stage_index: int = 0
    n_stages: int = 0
    sim_time_s: float = 0.0
    sim_time_estimate_s: float = 0.0
    n_particles: int = 0
    fraction: float = 0.0
    updated_at: datetime | None = None


class JobPublic(_Out):
    id: int
    kind: str
    status: JobStatusName
    attempts: int
    max_attempts: int
    seed: int | None = None
    lease_owner: str | None
    lease_expires_at: datetime | None
    progress: ProgressPublic | None
    error: str | None
    result_id: int | None
    reused: bool
    worker_id: str | None
    simulation_id: int | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None


class JobsPublic(_Out):
    data: list[JobPublic]
    count: int


class JobEventPublic(_Out):
    job_id: int
    at: datetime
    event: str
    worker_id: str | None
    attempt: int
    detail: str | None


class JobEventsPublic(_Out):
    data: list[JobEventPublic]
    count: int


class ResultPublic(_Out):
    """One stored result: ``payload`` is the engine's record (``StackingResult`` as JSON)."""

    id: int
    job_id: int
    kind: str
    angle_deg: float | None
    payload: dict[str, Any]
    files: list[str] = Field(default_factory=list)
    wall_s: float | None
    created_at: datetime


class ProbeCreate(BaseModel):
    """A queue probe: no physics; a worker waits ``duration_s`` and reports progress."""

    duration_s: float = Field(0.0, ge=0, le=3600)
    fail_attempts: int = Field(0, ge=0, le=20, description="fail this many first attempts")
    label: str = Field("", max_length=200)
    max_attempts: int | None = Field(None, ge=1, le=20)
    priority: int = Field(0, ge=-100, le=100)


# -- simulations -----------------------------------------------------------------------------
class SimulationCreate(BaseModel):
    """One parameter set on one preset, ``replicates`` runs with seeds seed, seed+1, ..."""

    parameter_set: str | None = Field(
        "study-calibrated", description="stored set 'name' or 'name@version'; None: defaults"
    )
    parameters: dict[str, float] = Field(default_factory=dict, description="values on top, SI")
    preset: Preset = "quick"
    replicates: int = Field(1, ge=1, le=100)
    seed: int = Field(0, ge=0, le=2**31 - 1000)
    force: bool = Field(False, description="run even if an identical result is stored")
    model: dict[str, str] | None = Field(None, description="contact sub-model names")
    overrides: dict[str, Any] | None = Field(None, description="preset settings to change")
    target_se_deg: float | None = Field(
        None, ge=0.05, le=10.0, allow_inf_nan=False,
        description="instead of a fixed count: one job adds seeds (at least 3) until the standard "
                    "error of the mean angle is at most this (deg), or max_replicates ran")
    max_replicates: int | None = Field(None, ge=2, le=50,
                                       description="cap of target_se_deg (default 10)")


class SimulationSummary(BaseModel):
    n_succeeded: int
    n_failed: int
    angles_deg: list[float]  # one per replicate (an adaptive job contributes all of its seeds)
    mean_angle_deg: float | None
    sd_angle_deg: float | None
    se_angle_deg: float | None = None  # sd / sqrt(n)


class SimulationPublic(_Out):
    id: int
    parameter_set: str | None
    parameters: dict[str, float]
    preset: str
    replicates: int
    seed: int
    force: bool
    status: JobStatusName
    created_at: datetime
    jobs: list[JobPublic]
    summary: SimulationSummary


class SimulationsPublic(_Out):
    data: list[SimulationPublic]
    count: int


class ResultsPublic(_Out):
    data: list[ResultPublic]
    count: int


# -- system ----------------------------------------------------------------------------------
class HealthPublic(BaseModel):
    status: Literal["ok"]
    version: str
    engine_version: str
    database: str
    auth: bool
    workers_alive: int


class QueuePublic(BaseModel):
    depth: dict[str, int]
    queued: int
    running: int
    oldest_queued_at: datetime | None


class WorkerPublic(_Out):
    id: str
    hostname: str
    pid: int
    state: str
    alive: bool
    current_job_id: int | None
    jobs_succeeded: int
    jobs_failed: int
    engine_version: str
    started_at: datetime
    heartbeat_at: datetime


class WorkersPublic(_Out):
    data: list[WorkerPublic]
    count: int


class ThroughputPublic(BaseModel):
    window_s: float
    jobs_finished: int
    jobs_succeeded: int
    jobs_failed: int
    jobs_per_hour: float
    mean_wall_s: float | None
    mean_queue_wait_s: float | None

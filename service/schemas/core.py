"""Request and response records of the HTTP API (layered: ``*Create`` in, ``*Public`` out, lists
as ``{"data": [...], "count": n}``). The Python client parses responses into these same classes."""

from __future__ import annotations

import re
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, field_validator

from engine.api import MAX_REPLICATES, TARGET_SE_RANGE_DEG
from engine.dem.materials import MODEL_CHOICES, MODEL_DEFAULTS, MODEL_OPTIONS_DEFAULTS
from engine.params import PARAMETER_SPECS
from engine.scenes.presets import (
    SETTING_RANGES,
    AngleMethod,
    FillProtocol,
    FlankReference,
    PresetName,
    SleepRule,
)
from service.schemas.types import JsonInt, json_int
from service.store.states import JobKindName, JobStatusName, WorkerState

Preset = PresetName
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$"
MAX_MAP_ENTRIES = 64
"""Most entries of a name -> value map in a request (parameters, fixed values, a point)."""

SET_REFERENCE_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}(@[1-9][0-9]{0,17})?$"
SetReference = Annotated[str, StringConstraints(max_length=120, pattern=SET_REFERENCE_PATTERN)]
"""A stored parameter set: 'name' (its newest version) or 'name@version'."""
ParameterName = Annotated[str, StringConstraints(min_length=1, max_length=100)]
ParameterKey = Literal[tuple(PARAMETER_SPECS)]  # type: ignore[valid-type]
"""An engine parameter's name (``engine.params.PARAMETER_SPECS``, so the OpenAPI lists them)."""
Values = Annotated[dict[ParameterKey, float], Field(max_length=MAX_MAP_ENTRIES)]
"""Engine parameter values by name (SI units); finite, as every number in a request; each
value's range is checked against ``/v1/parameter-specs``."""
NamedValues = Annotated[dict[ParameterName, float], Field(max_length=MAX_MAP_ENTRIES)]
"""Values by a column name of a user's table (any name)."""
RangedValues = Annotated[dict[ParameterKey, float], Field(
    max_length=MAX_MAP_ENTRIES,
    json_schema_extra={"properties": {
        spec.name: {"type": "number", "minimum": spec.low, "maximum": spec.high,
                    "description": f"{spec.description}" + (f" ({spec.unit})" if spec.unit
                                                             else "")}
        for spec in PARAMETER_SPECS.values()}})]
"""Engine parameter values that are checked against the parameters' ranges (a set's values,
values on top of a set): the OpenAPI gives each name its inclusive range."""


class _In(BaseModel):
    """A request body: unknown fields, NaN and infinities are refused (422 naming the field)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class _Out(BaseModel):
    model_config = ConfigDict(from_attributes=True)


# -- contact model and scene settings ------------------------------------------------------
ModelOptions = Annotated[dict[ParameterName, float], Field(max_length=16)]
ModelIn = Annotated[dict[ParameterName, str | ModelOptions], Field(
    max_length=16, description="contact sub-model names by slot (normal, tangential, rolling, "
                               "...); 'options': numeric model options",
    json_schema_extra={"properties": {
        **{slot: {"type": "string", "enum": list(names), "default": MODEL_DEFAULTS[slot]}
           for slot, names in MODEL_CHOICES.items()},
        "options": {"type": "object", "properties": {
            name: {"type": "number", "default": value}
            for name, value in MODEL_OPTIONS_DEFAULTS.items()}}}})]
"""The contact model by slot: the OpenAPI lists each slot's variants (``engine.dem.materials``'
table, the one source; pure Python, no kernels); the engine checks the mapping."""

_TEMPLATE = re.compile(r"^(nut|sphere:([0-9]+(\.[0-9]*)?))$")
TEMPLATE_RADIUS_MM = (0.5, 50.0)


def _ranged(name: str, **kw: Any) -> Any:
    """An optional override's field with the engine's range of setting ``name``."""
    allowed = SETTING_RANGES[name]
    low = {"gt": allowed.low} if allowed.low_open else {"ge": allowed.low}
    return Field(None, **low, le=allowed.high, **kw)


def _ranged_int(name: str) -> Any:
    """An integer setting's type within the engine's range (shown as minimum / maximum)."""
    allowed = SETTING_RANGES[name]
    return json_int(ge=int(allowed.low), le=int(allowed.high))


class StackingOverrides(_In):
    """Scene settings to change from the preset's (lengths in mm, times in s, speeds in m/s).

    Each has the engine's allowed range (``engine.scenes.presets.SETTING_RANGES``, the one
    source), so a request is refused before anything is stored; the engine's rules across
    fields (plate radius not below the cylinder's diameter) run on top.
    """

    fill_protocol: FillProtocol | None = Field(
        None, description="overflow: generate exactly n_particles, the surplus spills round the "
                          "tube (the study's simulation); flush: fill to the rim (the lab)")
    cylinder_diameter_mm: float | None = _ranged("cylinder_diameter_mm")
    cylinder_height_mm: float | None = _ranged("cylinder_height_mm")
    plate_radius_mm: float | None = _ranged(
        "plate_radius_mm", description="not below the cylinder's diameter (a rule across "
                                       "fields, checked by the engine: a 422 names it)")
    lift_speed: float | None = _ranged("lift_speed")
    factory_rate: float | None = _ranged("factory_rate")
    factory_interval: float | None = _ranged("factory_interval")
    factory_speed: float | None = _ranged("factory_speed")
    factory_gap_mm: float | None = _ranged("factory_gap_mm")
    factory_depth_mm: float | None = _ranged("factory_depth_mm")
    factory_radius_mm: float | None = _ranged("factory_radius_mm")
    size_sd: float | None = _ranged("size_sd")
    n_particles: _ranged_int("n_particles") | None = Field(  # type: ignore[valid-type]
        None, description="overflow: exactly this many (>= 1); flush: at most this many "
                          "(0: no cap)")
    max_particles: _ranged_int("max_particles") | None = Field(None)  # type: ignore[valid-type]
    fill_margin_mm: float | None = _ranged("fill_margin_mm")
    time_step_fraction: float | None = _ranged("time_step_fraction")
    settle_speed: float | None = _ranged("settle_speed")
    landed_speed: float | None = _ranged("landed_speed")
    fill_cap: float | None = _ranged("fill_cap")
    settle_cap: float | None = _ranged("settle_cap")
    lift_clearance_mm: float | None = _ranged("lift_clearance_mm")
    final_settle_cap: float | None = _ranged("final_settle_cap")
    min_stage_time: float | None = _ranged("min_stage_time")
    final_settle_min: float | None = _ranged("final_settle_min")
    template: str | None = Field(
        None, max_length=32, pattern=_TEMPLATE.pattern,
        description="'nut' (the study's clump) or 'sphere:R_mm' (one sphere, R in "
                    f"[{TEMPLATE_RADIUS_MM[0]:g}, {TEMPLATE_RADIUS_MM[1]:g}] mm)")
    angle_method: AngleMethod | None = None
    flank_from: FlankReference | None = Field(
        None, description="where a silhouette flank starts: the pile's axis or its crest")
    cohesion_nut_nut: float | None = _ranged(
        "cohesion_nut_nut", description="J/m3, simplified JKR energy density; read only with "
                                        "the contact model's cohesion = sjkr")
    cohesion_nut_steel: float | None = _ranged(
        "cohesion_nut_steel", description="J/m3, simplified JKR energy density; read only "
                                          "with the contact model's cohesion = sjkr")
    sleep_speed: float | None = _ranged("sleep_speed",
                                        description="m/s; 0: no sleeping bodies (the "
                                                    "default; paper: 0.002 with the speed "
                                                    "rule; docs/stacking.md)")
    sleep_time: float | None = _ranged("sleep_time")
    sleep_rule: SleepRule | None = Field(
        None, description="what wakes a sleeping nut: exact (the default) or speed "
                          "(thresholds, not exact; paper's; docs/stacking.md)")
    n_sectors: _ranged_int("n_sectors") | None = Field(None)  # type: ignore[valid-type]
    n_views: _ranged_int("n_views") | None = Field(None)  # type: ignore[valid-type]

    @field_validator("template")
    @classmethod
    def _template(cls, v: str | None) -> str | None:
        if v is None:
            return v
        m = _TEMPLATE.match(v.strip().lower())
        lo, hi = TEMPLATE_RADIUS_MM
        if m is None or (m.group(2) is not None and not lo <= float(m.group(2)) <= hi):
            raise ValueError(f"'nut' or 'sphere:R_mm' with R in [{lo:g}, {hi:g}] mm")
        return m.group(0)

    def given(self) -> dict[str, Any]:
        """The settings the request changed (what the job's payload records)."""
        return self.model_dump(exclude_none=True)


#: Adaptive replication (engine.api.run_replicates): the target standard error of a run's mean
#: angle, deg, and the most seeds one run may take (default 10).
TargetSeDeg = Annotated[float | None, Field(ge=TARGET_SE_RANGE_DEG[0], le=TARGET_SE_RANGE_DEG[1],
                                            allow_inf_nan=False)]
MaxReplicates = Annotated[json_int(ge=3, le=MAX_REPLICATES) | None, Field(
    description="cap of target_se_deg (default 10; at least the 3 seeds it starts with); only "
                "with target_se_deg (a rule across fields: a 422 names it)")]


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


class ParameterSetCreate(_In):
    """A new version of a named set: ``values`` on top of ``base`` (a set reference) or the
    engine defaults. Names and ranges are the engine's (SI units)."""

    name: str = Field(pattern=NAME_PATTERN, description="set name; a new version if it exists")
    description: str = Field("", max_length=2000)
    values: RangedValues = Field(default_factory=dict)
    base: SetReference | None = Field(
        None, description="start from this set ('name' or 'name@version')")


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
    kind: JobKindName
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
    kind: JobKindName
    angle_deg: float | None
    payload: dict[str, Any]
    files: list[str] = Field(default_factory=list)
    wall_s: float | None
    created_at: datetime


class ProbeCreate(_In):
    """A queue probe: no physics; a worker waits ``duration_s`` and reports progress."""

    duration_s: float = Field(0.0, ge=0, le=3600)
    fail_attempts: JsonInt = Field(0, ge=0, le=20,
                               description="fail this many first attempts")
    label: str = Field("", max_length=200)
    max_attempts: json_int(ge=1, le=20) | None = Field(None)
    priority: JsonInt = Field(0, ge=-100, le=100)


# -- simulations -----------------------------------------------------------------------------
class SimulationCreate(_In):
    """One parameter set on one preset, ``replicates`` runs with seeds seed, seed+1, ..."""

    parameter_set: SetReference | None = Field(
        "study-calibrated", description="stored set 'name' or 'name@version'; None: defaults"
    )
    parameters: RangedValues = Field(default_factory=dict, description="values on top, SI")
    preset: Preset = "quick"
    replicates: JsonInt = Field(1, ge=1, le=100)
    seed: JsonInt = Field(0, ge=0, le=2**31 - 1000)
    force: bool = Field(False, description="run even if an identical result is stored")
    model: ModelIn | None = None
    overrides: StackingOverrides | None = Field(None, description="preset settings to change")
    target_se_deg: TargetSeDeg = Field(
        None, description="instead of a fixed count: one job adds seeds (at least 3) until the "
                          "standard error of the mean angle is at most this (deg), or "
                          "max_replicates ran")
    max_replicates: MaxReplicates = None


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
    preset: Preset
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
    status: Literal["ok", "degraded"] = Field(
        description="degraded: the database does not take writes (see database_error)")
    version: str
    engine_version: str
    database: str = Field(description="the database file's name")
    database_writable: bool = True
    database_error: str | None = None
    auth: bool
    workers_alive: int


class QueuePublic(BaseModel):
    depth: dict[str, int]
    queued: int
    running: int
    oldest_queued_at: datetime | None


class WorkerPublic(_Out):
    id: str = Field(description="opaque (names neither host nor process)")
    hostname: str | None = Field(
        description="null unless the request carries the token (when the server sets one)")
    pid: int | None = Field(
        description="null unless the request carries the token (when the server sets one)")
    state: WorkerState = Field(description="lost: no heartbeat for three intervals")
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

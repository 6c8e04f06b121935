"""Request and response records of studies, confirmations, calibrations and table analysis."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from service.bayes_schemas import BayesMethodSettings
from service.schemas import JobStatusName, Preset

DesignKind = Literal["plackett-burman", "box-behnken", "central-composite", "full-factorial",
                     "fractional-factorial", "latin-hypercube", "steepest-ascent", "table"]
ResponseName = Literal["angle_deg", "silhouette_deg", "height_ratio_angle_deg"]


class FactorIn(BaseModel):
    """A factor: an engine parameter name and its low/high levels in SI units."""

    name: str
    low: float
    high: float


class PathSpec(BaseModel):
    """A steepest-ascent path: explicit steps, or the direction of a screening study's model."""

    factors: list[str] | None = Field(
        None, description="path factors; default: the significant factors of from_study")
    from_study: int | None = Field(None, description="screening study giving the direction")
    alpha: float = Field(0.05, gt=0, lt=1, description="significance level for from_study")
    start: dict[str, float] | None = Field(None, description="natural values at step 1")
    step_sizes: dict[str, float] | None = Field(None, description="natural step per factor")
    base_step: float = Field(1.0, gt=0, le=10, description="coded step of the largest effect")
    n_steps: int = Field(6, ge=1, le=50)
    direction: Literal["ascent", "descent"] = "ascent"


class StudyCreate(BaseModel):
    """A design request. It expands into runs, each queued as one simulation job."""

    name: str = Field("", max_length=200)
    design: DesignKind
    factors: list[FactorIn] = Field(default_factory=list)
    parameter_set: str | None = Field(
        "study-measured", description="values of everything that is not a factor")
    fixed: dict[str, float] = Field(default_factory=dict, description="on top of the set, SI")
    preset: Preset = "quick"
    seed: int = Field(0, ge=0, le=2**31 - 10000, description="seed of run 1; run i: seed+i-1")
    design_seed: int | None = Field(None, ge=0, description="randomise the run order (None: std)")
    replicates: int = Field(1, ge=1, le=20)
    center: int | None = Field(None, ge=0, le=50, description="centre points")
    n_runs: int | None = Field(None, ge=2, le=500, description="Plackett-Burman / LHS runs")
    variant: Literal["face", "rotatable", "inscribed"] = "face"
    fraction: int = Field(1, ge=1, le=10)
    generators: list[str] | None = None
    levels: int = Field(2, ge=2, le=5, description="levels of a full factorial")
    path: PathSpec | None = None
    table: list[dict[str, float]] | None = Field(
        None, description="custom design: natural factor values per run")
    force: bool = Field(False, description="re-run even if identical results are stored")
    model: dict[str, Any] | None = None
    overrides: dict[str, Any] | None = None
    target_se_deg: float | None = Field(
        None, ge=0.05, le=10.0, allow_inf_nan=False,
        description="each run adds seeds (at least 3) until the standard error of its mean angle "
                    "is at most this (deg) or max_replicates ran; the analysis fits the means and "
                    "takes the replicate scatter as pure error")
    max_replicates: int | None = Field(None, ge=2, le=50,
                                       description="cap of target_se_deg (default 10)")


class StudyRunPublic(BaseModel):
    run_order: int
    std_order: int
    coded: dict[str, float]
    factors: dict[str, float]
    seed: int
    job_id: int
    status: JobStatusName
    angle_deg: float | None
    response: float | None = None


class StudyPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    name: str
    design: str
    preset: str
    status: JobStatusName
    calibration_id: int | None
    stage: str | None
    superseded: bool
    n_runs: int
    counts: dict[str, int]
    factors: list[FactorIn]
    fixed: dict[str, float]
    design_info: dict[str, Any]
    created_at: datetime


class StudiesPublic(BaseModel):
    data: list[StudyPublic]
    count: int


class StudyRunsPublic(BaseModel):
    data: list[StudyRunPublic]
    count: int
    text: str = ""


class ModelChoice(BaseModel):
    """Which model to fit: a named order or explicit terms; optional backward reduction."""

    model: str = Field("quadratic", description="mean, linear, 2fi, quadratic, cubic or terms")
    reduce: Literal["none", "backward"] = "none"
    alpha: float = Field(0.05, gt=0, lt=1)
    hierarchy: bool = True
    ss_type: Literal["partial", "sequential"] = "partial"
    response: ResponseName = "angle_deg"


class AnalysisPublic(BaseModel):
    """A fitted model (``engine.doe`` record) with its text report."""

    kind: str
    result: dict[str, Any]
    text: str
    full: dict[str, Any] | None = None
    full_text: str | None = None


class OptimumRequest(ModelChoice):
    target: float = 39.59
    reference: str | dict[str, float] | None = Field(
        None, description="tie-break point: a parameter-set reference or natural values")
    n_samples: int = Field(400, ge=10, le=20000)


class ConfirmationCreate(ModelChoice):
    """Replicate runs at ``point`` (default: the optimum for ``target``)."""

    point: dict[str, float] | None = None
    target: float | None = 39.59
    replicates: int = Field(5, ge=1, le=100)
    seed: int = Field(10000, ge=0, le=2**31 - 1000)
    reference: str | dict[str, float] | None = None


class ConfirmationPublic(BaseModel):
    id: int
    study_id: int
    point: dict[str, float]
    target: float | None
    status: JobStatusName
    jobs: list[int]
    angles_deg: list[float]
    result: dict[str, Any] | None
    text: str


# -- calibrations --------------------------------------------------------------------------


def _study_screening_factors() -> list[FactorIn]:
    from engine.doe.study_data import STUDY_SCREENING_FACTORS

    return [FactorIn(**f.to_dict()) for f in STUDY_SCREENING_FACTORS]


class ScreeningSettings(BaseModel):
    factors: list[FactorIn] = Field(default_factory=_study_screening_factors,
                                    description="default: the study's eight factors")
    n_runs: Literal[12, 20, 24] = 12
    alpha: float = Field(0.05, gt=0, lt=1)
    replicates: int = Field(1, ge=1, le=10)
    min_factors: int = Field(3, ge=1, le=7, description="pad by |effect| up to this many")
    max_factors: int = Field(3, ge=1, le=7, description="keep at most this many (by |effect|)")


class AscentSettings(BaseModel):
    n_steps: int = Field(6, ge=2, le=20)
    step_sizes: dict[str, float] | None = Field(
        None, description="natural step per path factor; default: from the screening model")
    start: dict[str, float] | None = Field(
        None, description="natural values at step 1; default: the low end of the path")
    direction: Literal["ascent", "descent"] = "ascent"


class BoxBehnkenSettings(BaseModel):
    center: int = Field(5, ge=1, le=20)
    replicates: int = Field(1, ge=1, le=5)
    model: str = "quadratic"
    reduce: Literal["none", "backward"] = "backward"
    alpha: float = Field(0.05, gt=0, lt=1)
    hierarchy: bool = True


class OptimumSettings(BaseModel):
    reference: str | None = Field(
        None, description="tie-break towards this parameter set (e.g. study-measured); "
                          "default: the design centre")
    n_samples: int = Field(400, ge=10, le=20000)


class ConfirmationSettings(BaseModel):
    replicates: int = Field(5, ge=1, le=50)
    alpha: float = Field(0.05, gt=0, lt=1)


class CalibrationCreate(BaseModel):
    """The study's workflow, end to end, for one target angle."""

    name: str = Field("", max_length=200)
    target: float = Field(39.59, gt=0, lt=90, description="measured stacking angle, degrees")
    method: Literal["rsm", "bayes"] = Field(
        "rsm", description="rsm: the study's recipe; bayes: GP sequential design (bayes: {...})")
    bayes: BayesMethodSettings | None = Field(None, description="method bayes; default settings")
    preset: Preset = "quick"
    parameter_set: str | None = Field("study-measured", description="non-factor values")
    fixed: dict[str, float] = Field(default_factory=dict)
    seed: int = Field(0, ge=0, le=2**31 - 100000)
    screening: ScreeningSettings = Field(default_factory=lambda: ScreeningSettings())
    ascent: AscentSettings = Field(default_factory=lambda: AscentSettings())
    box_behnken: BoxBehnkenSettings = Field(default_factory=lambda: BoxBehnkenSettings())
    optimum: OptimumSettings = Field(default_factory=lambda: OptimumSettings())
    confirmation: ConfirmationSettings = Field(default_factory=lambda: ConfirmationSettings())
    pause_after: list[Literal["screening", "steepest_ascent", "box_behnken", "optimum"]] = Field(
        default_factory=list, description="stop for review after these decisions")
    force: bool = False
    model: dict[str, Any] | None = None
    overrides: dict[str, Any] | None = None
    target_se_deg: float | None = Field(
        None, ge=0.05, le=10.0, allow_inf_nan=False,
        description="every design run of every stage replicates itself until the standard error "
                    "of its mean angle is at most this (deg); confirmations keep their count")
    max_replicates: int | None = Field(None, ge=2, le=50,
                                       description="cap of target_se_deg (default 10)")


class DecisionPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    stage: str
    source: str
    value: dict[str, Any]
    evidence: dict[str, Any]
    superseded: bool
    created_at: datetime


class DecisionOverride(BaseModel):
    """A user's decision for one stage; later stages are redone from it.

    screening: ``{"factors": [names]}``; steepest_ascent: ``{"step": n}`` or
    ``{"levels": [{name, low, high}]}``; box_behnken: ``{"terms": ["A", "B", "A^2"]}``;
    optimum: ``{"point": {name: value}}``.
    """

    value: dict[str, Any]
    note: str = Field("", max_length=2000)


class CalibrationPublic(BaseModel):
    id: int
    name: str
    status: Literal["running", "paused", "succeeded", "failed", "cancelled"]
    stage: str
    target: float
    preset: str
    error: str | None
    studies: dict[str, int]
    decisions: list[DecisionPublic]
    progress: dict[str, Any]
    summary: dict[str, Any]
    request: dict[str, Any]
    created_at: datetime
    updated_at: datetime


class CalibrationsPublic(BaseModel):
    data: list[CalibrationPublic]
    count: int


class CalibrationReport(BaseModel):
    """Everything the study's report shows, as data and as text tables."""

    calibration: CalibrationPublic
    sections: dict[str, dict[str, Any]]
    text: str


# -- stateless analysis --------------------------------------------------------------------
class TableAnalysisRequest(BaseModel):
    """Analyse a table a user brings (designs run elsewhere, e.g. in EDEM).

    ``rows``: per run, factor values (natural units, or coded with ``coded``) and the response.
    """

    factors: list[FactorIn]
    rows: list[dict[str, float]] = Field(min_length=2, max_length=10000)
    response: str = "angle"
    coded: bool = False
    analysis: Literal["model", "screening"] = "model"
    model: str = "quadratic"
    reduce: Literal["none", "backward"] = "none"
    alpha: float = Field(0.05, gt=0, lt=1)
    hierarchy: bool = True
    ss_type: Literal["partial", "sequential"] = "partial"
    target: float | None = None
    reference: dict[str, float] | None = None


class TableAnalysisPublic(BaseModel):
    analysis: AnalysisPublic
    optimum: dict[str, Any] | None = None
    optimum_text: str | None = None

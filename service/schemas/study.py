"""Request and response records of studies, confirmations, calibrations and table analysis."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from service.schemas.bayes import BayesMethodSettings
from service.schemas.core import (
    MAX_MAP_ENTRIES,
    MaxReplicates,
    ModelIn,
    NamedValues,
    ParameterName,
    Preset,
    RangedValues,
    SetReference,
    StackingOverrides,
    TargetSeDeg,
    Values,
    _In,
)
from service.schemas.types import INT64_MAX, JsonInt, json_int
from service.store.states import CalibrationStatus, JobStatusName

DesignKind = Literal["plackett-burman", "box-behnken", "central-composite", "full-factorial",
                     "fractional-factorial", "latin-hypercube", "steepest-ascent", "table"]
ResponseName = Literal["angle_deg", "silhouette_deg", "height_ratio_angle_deg"]
StageName = Literal["screening", "steepest_ascent", "box_behnken", "optimum", "confirmation",
                    "done", "bayes"]
DecidedStage = Literal["screening", "steepest_ascent", "box_behnken", "optimum"]
PlotKind = Literal["pareto", "half-normal", "predicted-vs-actual", "residuals-normal",
                   "residuals-vs-predicted", "residuals-vs-run", "contour", "surface", "path"]
"""The plots of ``engine.doe.plots`` (its ``PLOT_KINDS``; a test ties the two)."""
MAX_FACTORS = 12
"""Most factors of a design or an analysed table."""
MAX_TABLE_ROWS = 2000
"""Most rows of a table (a custom design, or a table brought for analysis)."""


class FactorIn(_In):
    """A factor: an engine parameter name and its low/high levels in SI units. low must be
    below high: a rule across the two fields, so not in the JSON Schema (a 422 names it)."""

    name: ParameterName
    low: float
    high: float

    @model_validator(mode="after")
    def _ordered(self) -> FactorIn:
        if not self.low < self.high:
            raise ValueError(f"factor {self.name!r}: low ({self.low:g}) must be below high "
                             f"({self.high:g})")
        return self


def _distinct(factors: list[FactorIn]) -> list[FactorIn]:
    names = [f.name for f in factors]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"factor {twice[0]!r} given more than once")
    return factors


def _distinct_names(names: list[str] | None) -> list[str] | None:
    if names is not None and len(set(names)) != len(names):
        raise ValueError("a name is given more than once")
    return names


def _nonzero_steps(steps: dict[str, float] | None) -> dict[str, float] | None:
    for name, step in (steps or {}).items():
        if step == 0:
            raise ValueError(f"step of {name!r} is zero; a path needs a non-zero step")
    return steps


Factors = Annotated[list[FactorIn], Field(max_length=MAX_FACTORS), AfterValidator(_distinct)]
FactorNames = Annotated[list[ParameterName], Field(max_length=MAX_FACTORS),
                        AfterValidator(_distinct_names)]
StepSizes = Annotated[Values, AfterValidator(_nonzero_steps)]
TableRow = Annotated[dict[ParameterName, float], Field(max_length=MAX_MAP_ENTRIES)]


class PathSpec(_In):
    """A steepest-ascent path: explicit steps, or the direction of a screening study's model."""

    factors: FactorNames | None = Field(
        None, description="path factors; default: the significant factors of from_study")
    from_study: json_int(ge=1, le=INT64_MAX) | None = Field(
        None, description="screening study giving the direction")
    alpha: float = Field(0.05, gt=0, lt=1, description="significance level for from_study")
    start: Values | None = Field(None, description="natural values at step 1")
    step_sizes: StepSizes | None = Field(None, description="natural step per factor, not zero")
    base_step: float = Field(1.0, gt=0, le=10, description="coded step of the largest effect")
    n_steps: JsonInt = Field(6, ge=1, le=50)
    direction: Literal["ascent", "descent"] = "ascent"


class StudyCreate(_In):
    """A design request. It expands into runs, each queued as one simulation job."""

    name: str = Field("", max_length=200)
    design: DesignKind
    factors: Factors = Field(
        default_factory=list,
        description="the design's factors, each with low < high, names distinct; every design "
                    "but steepest-ascent (which takes path.factors) needs at least one (a rule "
                    "across fields that the JSON Schema does not carry: a 422 names it)")
    parameter_set: SetReference | None = Field(
        "study-measured", description="values of everything that is not a factor")
    fixed: RangedValues = Field(default_factory=dict, description="on top of the set, SI")
    preset: Preset = "quick"
    seed: JsonInt = Field(0, ge=0, le=2**31 - 10000,
                      description="seed of run 1; run i: seed+i-1")
    design_seed: json_int(ge=0, le=2**32 - 1) | None = Field(
        None, description="randomise the run order (None: std)")
    replicates: JsonInt = Field(1, ge=1, le=20)
    center: json_int(ge=0, le=50) | None = Field(None, description="centre points")
    n_runs: json_int(ge=2, le=500) | None = Field(
        None, description="Plackett-Burman / LHS runs")
    variant: Literal["face", "rotatable", "inscribed"] = "face"
    fraction: json_int(ge=1, le=10) | None = Field(
        None, description="p of a 2^(k-p) core: fractional factorial (default 1), central "
                          "composite (default: the full factorial core)")
    generators: list[Annotated[str, Field(max_length=40)]] | None = Field(None, max_length=20)
    levels: JsonInt = Field(2, ge=2, le=5, description="levels of a full factorial")
    path: PathSpec | None = None
    table: list[TableRow] | None = Field(
        None, max_length=MAX_TABLE_ROWS, description="custom design: natural factor values "
                                                     "per run")
    force: bool = Field(False, description="re-run even if identical results are stored")
    model: ModelIn | None = None
    overrides: StackingOverrides | None = None
    target_se_deg: TargetSeDeg = Field(
        None, description="each run adds seeds (at least 3) until the standard error of its mean "
                          "angle is at most this (deg) or max_replicates ran; the analysis fits "
                          "the means and takes the replicate scatter as pure error")
    max_replicates: MaxReplicates = None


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
    design: DesignKind
    preset: Preset
    status: JobStatusName
    calibration_id: int | None
    stage: StageName | None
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

    model_config = ConfigDict(allow_inf_nan=False)
    model: str = Field("quadratic", max_length=2000,
                       description="mean, linear, 2fi, quadratic, cubic or terms")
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
    reference: SetReference | None = Field(
        None, description="tie-break point: a parameter-set reference")
    n_samples: int = Field(400, ge=10, le=20000)


class ConfirmationCreate(ModelChoice):
    """Replicate runs at ``point`` (default: the optimum for ``target``)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    point: Values | None = None
    target: float | None = 39.59
    replicates: JsonInt = Field(5, ge=1, le=100)
    seed: JsonInt = Field(10000, ge=0, le=2**31 - 1000)
    reference: SetReference | Values | None = None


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


class ScreeningSettings(_In):
    factors: Factors = Field(default_factory=_study_screening_factors, min_length=1,
                             description="default: the study's eight factors")
    n_runs: Literal[12, 20, 24] = 12
    alpha: float = Field(0.05, gt=0, lt=1)
    replicates: JsonInt = Field(1, ge=1, le=10)
    min_factors: JsonInt = Field(3, ge=1, le=7,
                             description="pad by |effect| up to this many")
    max_factors: JsonInt = Field(3, ge=1, le=7,
                             description="keep at most this many (by |effect|); >= min_factors")

    @model_validator(mode="after")
    def _bounds(self) -> ScreeningSettings:
        if self.min_factors > self.max_factors:
            raise ValueError(f"min_factors ({self.min_factors}) is above max_factors "
                             f"({self.max_factors})")
        return self


class AscentSettings(_In):
    n_steps: JsonInt = Field(6, ge=2, le=20)
    step_sizes: StepSizes | None = Field(
        None, description="natural step per path factor, not zero; default: from the "
                          "screening model")
    start: Values | None = Field(
        None, description="natural values at step 1; default: the low end of the path")
    direction: Literal["ascent", "descent"] = "ascent"


class BoxBehnkenSettings(_In):
    center: JsonInt = Field(5, ge=1, le=20)
    replicates: JsonInt = Field(1, ge=1, le=5)
    model: str = Field("quadratic", max_length=2000)
    reduce: Literal["none", "backward"] = "backward"
    alpha: float = Field(0.05, gt=0, lt=1)
    hierarchy: bool = True


class OptimumSettings(_In):
    reference: SetReference | None = Field(
        None, description="tie-break towards this parameter set (e.g. study-measured); "
                          "default: the design centre")
    n_samples: JsonInt = Field(400, ge=10, le=20000)


class ConfirmationSettings(_In):
    replicates: JsonInt = Field(5, ge=1, le=50)
    alpha: float = Field(0.05, gt=0, lt=1)


class CalibrationCreate(_In):
    """The study's workflow, end to end, for one target angle."""

    name: str = Field("", max_length=200)
    target: float = Field(39.59, gt=0, lt=90, description="measured stacking angle, degrees")
    method: Literal["rsm", "bayes"] = Field(
        "rsm", description="rsm: the study's recipe; bayes: GP sequential design (bayes: {...})")
    bayes: BayesMethodSettings | None = Field(None, description="method bayes; default settings")
    preset: Preset = "quick"
    parameter_set: SetReference | None = Field("study-measured",
                                               description="non-factor values")
    fixed: RangedValues = Field(default_factory=dict)
    seed: JsonInt = Field(0, ge=0, le=2**31 - 100000)
    screening: ScreeningSettings = Field(default_factory=lambda: ScreeningSettings())
    ascent: AscentSettings = Field(default_factory=lambda: AscentSettings())
    box_behnken: BoxBehnkenSettings = Field(default_factory=lambda: BoxBehnkenSettings())
    optimum: OptimumSettings = Field(default_factory=lambda: OptimumSettings())
    confirmation: ConfirmationSettings = Field(default_factory=lambda: ConfirmationSettings())
    pause_after: list[DecidedStage] = Field(
        default_factory=list, max_length=4, description="stop for review after these decisions")
    force: bool = False
    model: ModelIn | None = None
    overrides: StackingOverrides | None = None
    target_se_deg: TargetSeDeg = Field(
        None, description="every design run of every stage replicates itself until the standard "
                          "error of its mean angle is at most this (deg); confirmations keep "
                          "their count")
    max_replicates: MaxReplicates = None


class DecisionPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)
    id: int
    stage: StageName
    source: Literal["auto", "user"]
    value: dict[str, Any]
    evidence: dict[str, Any]
    superseded: bool
    created_at: datetime


class DecisionOverride(_In):
    """A user's decision for one stage; later stages are redone from it.

    screening: ``{"factors": [names]}``; steepest_ascent: ``{"step": n}`` or
    ``{"levels": [{name, low, high}]}``; box_behnken: ``{"terms": ["A", "B", "A^2"]}``;
    optimum: ``{"point": {name: value}}``.
    """

    value: dict[str, Any] = Field(max_length=8)
    note: str = Field("", max_length=2000)


class CalibrationPublic(BaseModel):
    id: int
    name: str
    status: CalibrationStatus
    stage: StageName
    target: float
    preset: Preset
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
class TableAnalysisRequest(_In):
    """Analyse a table a user brings (designs run elsewhere, e.g. in EDEM).

    ``rows``: per run, factor values (natural units, or coded with ``coded``) and the response.
    The cost is bounded: at most ``MAX_TABLE_ROWS`` rows, ``MAX_FACTORS`` factors and
    ``MAX_MODEL_TERMS`` model terms.
    """

    factors: Factors = Field(min_length=1, description="each with low < high (checked across "
                                                       "the two fields: a 422 names the factor)")
    rows: list[TableRow] = Field(min_length=2, max_length=MAX_TABLE_ROWS)
    response: ParameterName = "angle"
    coded: bool = False
    analysis: Literal["model", "screening"] = "model"
    model: str = Field("quadratic", max_length=2000)
    reduce: Literal["none", "backward"] = "none"
    alpha: float = Field(0.05, gt=0, lt=1)
    hierarchy: bool = True
    ss_type: Literal["partial", "sequential"] = "partial"
    target: float | None = None
    reference: NamedValues | None = None


class TableAnalysisPublic(BaseModel):
    analysis: AnalysisPublic
    optimum: dict[str, Any] | None = None
    optimum_text: str | None = None

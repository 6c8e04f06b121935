"""The records of ``/v1/gap-diagnoses``: one request model per bench observable, built from
its spec (``engine.gap.observables``, the one source: the mean's range and the test's
conditions are in the JSON Schema)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, create_model

from engine.gap.observables import (
    BENCH_OBSERVABLES,
    MAX_REPEATS,
    OBSERVABLES,
    ConditionSpec,
    ObservableSpec,
)
from engine.params import BUILTIN_PARAMETER_SETS
from service.schemas.core import RangedValues
from service.store.states import GapDiagnosisState

MAX_SYNC_OBSERVATIONS = 12
BuiltinSet = Literal[tuple(BUILTIN_PARAMETER_SETS)]  # type: ignore[valid-type]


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
"""A bench-test observation; ``observable`` picks its model (the stacking angle, minutes per
model evaluation, is not served: ``demcal gap diagnose``)."""


class GapDiagnosisCreate(BaseModel):
    observations: list[GapObservation] = Field(
        min_length=1, max_length=MAX_SYNC_OBSERVATIONS,
        description="each observable and set of conditions once (a 422 names a repeat) and at "
                    "least one to calibrate on (a diagnosis without one fails, its error "
                    "naming the rule): rules across items, so not in the JSON Schema")
    parameter_set: BuiltinSet | None = Field(
        default="study-calibrated", description="the built-in parameter set the model starts "
                                                "from (none: the defaults)")
    parameters: RangedValues = Field(default_factory=dict,
                                     description="values on top of the set")
    model: dict[str, str] = Field(default_factory=dict)
    calibrate: list[str] | None = None
    effects: list[str] | None = Field(default=None, max_length=32)
    seed: int = Field(default=0, ge=0, le=2**31 - 1)


class GapProgressPublic(BaseModel):
    """How far a diagnosis is: the step it finished last and the fraction of its steps done."""

    stage: str = ""
    fraction: float = Field(0.0, ge=0, le=1)
    updated_at: datetime | None = None


class GapDiagnosisPublic(BaseModel):
    """A queued diagnosis (docs/gap.md): its state, progress while it runs, the report once
    done, the reason once failed. ``id`` is also its job's id (``/v1/jobs/{id}/events``)."""

    id: int
    state: GapDiagnosisState
    progress: GapProgressPublic | None = None
    report: dict[str, Any] | None = None
    error: str | None = None
    attempts: int = 0
    created_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None

"""Request settings of a ``method: bayes`` calibration (``engine.calib``; docs/calibration.md).

Kept apart from ``service.schemas.study`` so that the recipe's schemas and these evolve
separately; ``CalibrationCreate.bayes`` holds one :class:`BayesMethodSettings`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from service.schemas.core import ParameterName, SetReference, _In

ResponseName = Literal["angle_deg", "silhouette_deg", "height_ratio_angle_deg"]


class FactorRange(_In):
    """A factor: an engine parameter name and the range searched, SI units (low < high)."""

    name: ParameterName
    low: float
    high: float

    @model_validator(mode="after")
    def _ordered(self) -> FactorRange:
        if not self.low < self.high:
            raise ValueError("low must be below high")
        return self


def _default_factors() -> list[FactorRange]:
    # the three factors the study's screening found significant, over the ranges its screening
    # and steepest ascent explored for them (X4 0.4-0.9, X5 0.3-0.8, X6 0.2-0.4 then 0.40-0.70)
    return [FactorRange(name="nut-nut.static_friction", low=0.4, high=0.9),
            FactorRange(name="nut-nut.rolling_friction", low=0.3, high=0.8),
            FactorRange(name="nut-steel.restitution", low=0.2, high=0.7)]


class ExtraTarget(_In):
    """Another observable of the same runs to match at the same time."""

    response: ResponseName
    target: float
    tolerance: float = Field(gt=0)


class BayesMethodSettings(_In):
    factors: list[FactorRange] = Field(default_factory=_default_factors, min_length=1,
                                       max_length=8)
    tolerance: float = Field(0.535, gt=0, le=20, description=(
        "half-width (deg) within which a mean angle matches the target; default the lab's "
        "repeat sd of the measured angle (20 repeats)"))
    extra_targets: list[ExtraTarget] = Field(default_factory=list, max_length=4)
    n_start: int | None = Field(None, ge=3, le=50, description="default: factors + 3")
    batch_size: int = Field(2, ge=1, le=8, description="runs per batch (one per worker)")
    max_simulations: int = Field(24, ge=6, le=200, description="confirmations included")
    confirmation_runs: int = Field(3, ge=2, le=20, description="the fewest a confirmation has")
    max_confirmation_runs: int = Field(5, ge=2, le=20, description=(
        "up to this many when the fitted noise needs them to resolve the tolerance"))
    p_stop: float = Field(0.9, gt=0, lt=1)
    sd_stop: float = Field(0.5, gt=0, le=2)
    alpha: float = Field(0.05, gt=0, lt=1, description="confirmation interval 100(1-alpha) %")
    reference: SetReference | None = Field(
        None, description="recommend the matching setting nearest this parameter set "
                          "(e.g. study-measured); default: the most probable")

    @model_validator(mode="after")
    def _distinct(self) -> BayesMethodSettings:
        names = [f.name for f in self.factors]
        if len(set(names)) != len(names):
            raise ValueError("factors must have distinct names")
        responses = ["angle_deg", *(t.response for t in self.extra_targets)]
        if len(set(responses)) != len(responses):
            raise ValueError("each response may have one target (angle_deg is the main one)")
        return self

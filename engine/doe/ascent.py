"""Steepest ascent / descent towards a target (Montgomery section 11.2; Myers et al. ch. 5).

From a first-order model ``y = b0 + sum b_j c_j`` the path of steepest ascent moves each factor
in proportion to its coefficient: choosing a step ``D_base`` (coded) for the factor with the
largest |b|, the others move ``D_j = b_j / (|b_base| / D_base)`` coded units per step
(Montgomery eq. 11.3 procedure); natural steps are ``D_j * half_range_j``. Descent reverses the
signs. Users may instead give the natural step of every factor, as the study did
(X4 +0.1, X5 +0.1, X6 +0.06 from 0.4, 0.3, 0.40).

After the runs, :func:`nearest_step` picks the step with the smallest relative error to the
target and proposes the next design's levels: that step as centre, its neighbours as low/high.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from engine.doe.errors import DoeError
from engine.doe.factors import Factor
from engine.doe.jsonsafe import tidy as _clean
from engine.doe.model import FittedModel
from engine.doe.screening import ScreeningResult
from engine.params import DEFAULT_PARAMETERS, PARAMETER_SPECS, ParameterError, validate_parameters


@dataclass(eq=False)
class AscentPlan:
    """A path: ``points[i]`` holds the path factors' natural values at step i+1."""

    factor_names: list[str]
    start: dict[str, float]
    step: dict[str, float]
    n_steps: int
    direction: str
    fixed: dict[str, float]
    points: list[dict[str, float]]
    base_factor: str | None = None
    coded_step: dict[str, float] | None = None
    source: str = "user step sizes"

    def parameter_sets(self) -> list[dict[str, float]]:
        """Full engine parameter sets, one per step (path values override ``fixed``)."""
        for name in self.factor_names:
            if name not in PARAMETER_SPECS:
                raise ParameterError(name, "unknown parameter; cannot build engine runs")
        return [validate_parameters({**self.fixed, **pt}) for pt in self.points]

    def to_dict(self) -> dict[str, Any]:
        return {
            "factor_names": list(self.factor_names),
            "start": dict(self.start),
            "step": dict(self.step),
            "n_steps": self.n_steps,
            "direction": self.direction,
            "fixed": dict(self.fixed),
            "points": [dict(p) for p in self.points],
            "base_factor": self.base_factor,
            "coded_step": None if self.coded_step is None else dict(self.coded_step),
            "source": self.source,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> AscentPlan:
        try:
            return cls(
                factor_names=list(d["factor_names"]),
                start={k: float(v) for k, v in d["start"].items()},
                step={k: float(v) for k, v in d["step"].items()},
                n_steps=int(d["n_steps"]),
                direction=str(d["direction"]),
                fixed={k: float(v) for k, v in (d.get("fixed") or {}).items()},
                points=[{k: float(v) for k, v in p.items()} for p in d["points"]],
                base_factor=d.get("base_factor"),
                coded_step=d.get("coded_step"),
                source=str(d.get("source", "")),
            )
        except KeyError as exc:
            raise DoeError("plan", f"record lacks {exc.args[0]!r}") from None

    def to_text(self, responses: Sequence[float] | None = None) -> str:
        from engine.doe.render import table

        headers = ["Step", *self.factor_names] + (["response"] if responses is not None else [])
        rows = []
        for i, pt in enumerate(self.points):
            r: list[Any] = [i + 1, *[f"{pt[n]:.6g}" for n in self.factor_names]]
            if responses is not None:
                r.append(f"{responses[i]:.4g}" if i < len(responses) else "")
            rows.append(r)
        return f"Steepest {self.direction} path ({self.source})\n" + table(headers, rows)


@dataclass(eq=False)
class AscentChoice:
    """The step nearest the target and the next design's factors around it."""

    step: int
    target: float
    responses: list[float]
    relative_errors_percent: list[float]
    centre: dict[str, float]
    next_factors: list[Factor]
    at_end: bool
    fixed: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "target": self.target,
            "responses": list(self.responses),
            "relative_errors_percent": list(self.relative_errors_percent),
            "centre": dict(self.centre),
            "next_factors": [f.to_dict() for f in self.next_factors],
            "at_end": self.at_end,
            "fixed": dict(self.fixed),
        }

    def to_text(self) -> str:
        from engine.doe.render import table

        rows = [
            [f.name, f"{f.low:.6g}", f"{self.centre[f.name]:.6g}", f"{f.high:.6g}"]
            for f in self.next_factors
        ]
        note = (
            "\n(the chosen step is at an end of the path: the target may lie beyond it)"
            if self.at_end
            else ""
        )
        return (
            f"Step {self.step} is nearest the target {self.target:g} "
            f"(relative error {self.relative_errors_percent[self.step - 1]:.2f} %)\n"
            + table(["Factor", "low (-1)", "centre (0)", "high (+1)"], rows)
            + note
        )


def _coefficients(model: Any) -> dict[str, float]:
    if model is None:
        return {}
    if isinstance(model, ScreeningResult):
        return model.coefficient_map()
    if isinstance(model, FittedModel):
        out = {}
        for j, name in enumerate(model.factor_names):
            t = tuple(int(i == j) for i in range(model.k))
            if t in model.terms:
                out[name] = float(model.beta[model.terms.index(t)])
        return out
    if isinstance(model, Mapping):
        return {str(k): float(v) for k, v in model.items()}
    raise DoeError("model", "expected a ScreeningResult, FittedModel or name -> coefficient map")


def steepest_ascent(
    factors: Sequence[Factor | str] | None = None,
    model: ScreeningResult | FittedModel | Mapping[str, float] | None = None,
    *,
    start: Mapping[str, float] | None = None,
    step_sizes: Mapping[str, float] | None = None,
    base_step: float = 1.0,
    n_steps: int = 6,
    direction: str = "ascent",
    fixed: Mapping[str, float] | None = None,
) -> AscentPlan:
    """Build a steepest ascent (or descent) path along ``factors``.

    ``factors``: the path factors (:class:`Factor`, or names when ``step_sizes`` and ``start``
    are given); default: the significant factors of a :class:`ScreeningResult` ``model``.
    ``step_sizes``: natural step per factor (signed); otherwise steps follow the model's coded
    coefficients with ``base_step`` coded units for the largest one. ``start``: natural values
    at step 1 (default the factors' centres). ``fixed``: values held for every other parameter;
    default, with a screening result, the centres of its non-path factors (the study's "rest at
    mid values") and then the engine defaults.
    """
    if direction not in ("ascent", "descent"):
        raise DoeError("direction", f"use ascent or descent, not {direction!r}")
    if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 1:
        raise DoeError("n_steps", f"must be a positive integer, got {n_steps!r}")
    if factors is None:
        if not isinstance(model, ScreeningResult) or model.factors is None:
            raise DoeError("factors", "give the path factors (or a screening result of a design)")
        factors = model.significant_factors
        if not factors:
            raise DoeError("factors", "the screening found no significant factor")
    path_names = [f.name if isinstance(f, Factor) else str(f) for f in factors]
    if not path_names:
        raise DoeError("factors", "at least one path factor is needed")
    by_name = {f.name: f for f in factors if isinstance(f, Factor)}
    coefs = _coefficients(model)

    coded_step: dict[str, float] | None = None
    base: str | None = None
    if step_sizes is not None:
        step = {}
        for name in path_names:
            if name not in step_sizes:
                raise DoeError(name, "no step size given for this path factor")
            step[name] = float(step_sizes[name])
        source = "user step sizes"
    else:
        for name in path_names:
            if name not in coefs:
                raise DoeError(name, "no first-order coefficient for this factor in the model")
            if name not in by_name:
                raise DoeError(name, "give a Factor (low/high) to convert coded steps")
        base = max(path_names, key=lambda n: abs(coefs[n]))
        if coefs[base] == 0.0:
            raise DoeError("model", "all path coefficients are zero: no direction")
        sign = 1.0 if direction == "ascent" else -1.0
        # Montgomery 11.2: D_j = b_j / (b_base / D_base), the base factor moving D_base units.
        coded_step = {n: sign * base_step * coefs[n] / abs(coefs[base]) for n in path_names}
        step = {n: coded_step[n] * by_name[n].half_range for n in path_names}
        source = f"model coefficients, {base_step:g} coded unit(s) of {base} per step"
    if start is None:
        missing = [n for n in path_names if n not in by_name]
        if missing:
            raise DoeError(missing[0], "give a start value (or a Factor) for this path factor")
        start_values = {n: by_name[n].center for n in path_names}
    else:
        start_values = {}
        for n in path_names:
            if n not in start:
                raise DoeError(n, "no start value for this path factor")
            start_values[n] = float(start[n])

    held: dict[str, float] = {}
    if all(n in PARAMETER_SPECS for n in path_names):
        held = {n: v for n, v in DEFAULT_PARAMETERS.items() if n not in path_names}
    if isinstance(model, ScreeningResult):
        held.update({k: v for k, v in model.fixed.items() if k not in path_names})
        for f in model.factors or []:
            if f.name not in path_names:
                held[f.name] = _clean(f.center)
    for k, v in (fixed or {}).items():
        if k in path_names:
            raise DoeError(k, "is a path factor and cannot also be fixed")
        held[k] = float(v)
    known = {k: v for k, v in held.items() if k in PARAMETER_SPECS}
    validate_parameters(known, complete=False)

    points = []
    for i in range(n_steps):
        pt = {n: _clean(start_values[n] + i * step[n]) for n in path_names}
        for n, v in pt.items():
            if n in PARAMETER_SPECS:
                try:
                    PARAMETER_SPECS[n].check(v)
                except ParameterError as exc:
                    raise ParameterError(n, f"step {i + 1}: {exc.message}") from None
        points.append(pt)
    return AscentPlan(
        factor_names=path_names,
        start=start_values,
        step={n: _clean(v) for n, v in step.items()},
        n_steps=n_steps,
        direction=direction,
        fixed=held,
        points=points,
        base_factor=base,
        coded_step=coded_step,
        source=source,
    )


def nearest_step(plan: AscentPlan, responses: Sequence[float], target: float) -> AscentChoice:
    """The step whose response has the smallest relative error |y - target| / |target| and the
    next design's factors: that step as centre (coded 0), its neighbours as low/high.

    ``responses`` are the measured responses of steps 1..m (m <= n_steps; a path may stop
    early). At an end of the path the missing neighbour is one step beyond, symmetric.
    """
    y = np.asarray(responses, dtype=float).reshape(-1)
    if y.size == 0 or y.size > plan.n_steps:
        raise DoeError("responses", f"give 1 to {plan.n_steps} step responses, got {y.size}")
    if not np.all(np.isfinite(y)):
        raise DoeError("responses", "responses must be finite numbers")
    target = float(target)
    if not math.isfinite(target):
        raise DoeError("target", "must be a finite number")
    scale = abs(target) if target != 0 else 1.0
    rel = np.abs(y - target) / scale * 100.0
    i = int(np.argmin(rel))
    centre = dict(plan.points[i])
    nxt = []
    for n in plan.factor_names:
        d = plan.step[n]  # signed: a factor may fall along the path
        if d == 0:
            raise DoeError(n, "this factor does not move along the path; no levels to propose")
        # the path is linear: its neighbours (past an end, one step further the same way) lie
        # one step either side; the half-range shrinks, symmetrically, to stay in the
        # parameter's allowed range, so the chosen step stays the design's centre
        c = centre[n]
        half = abs(d)
        spec = PARAMETER_SPECS.get(n)
        if spec is not None:
            half = min(half, c - spec.low, spec.high - c)
            if half <= 0:
                raise DoeError(n, f"the chosen step {c:g} lies on the allowed range's edge; "
                               "no levels around it")
        nxt.append(Factor(n, _clean(c - half), _clean(c + half)))
    return AscentChoice(
        step=i + 1,
        target=target,
        responses=[float(v) for v in y],
        relative_errors_percent=[float(v) for v in rel],
        centre=centre,
        next_factors=nxt,
        at_end=(i == 0 or i == y.size - 1),
        fixed=dict(plan.fixed),
    )

"""The lab observables a gap diagnosis takes: name, unit, the range a measurement can lie in,
and the conditions of the test behind it (docs/gap.md).

Pure Python (no numpy, no numba), so the service validates a request at its edge from this
table and the JSON Schema lists every range; ``engine.gap.report`` validates with the same table
before any simulation runs. A mean outside its range is not a measurement of that test (a
restitution above 1, a negative tilt, a density of zero), so it is refused with the field named
instead of being diagnosed for half a minute.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from engine.params import ParameterError

MAX_REPEATS = 100_000


@dataclass(frozen=True)
class ConditionSpec:
    """One setting of a bench test: a name from ``choices``, or a number in [low, high]."""

    name: str
    choices: tuple[str, ...] = ()
    low: float = 0.0
    high: float = 0.0
    unit: str = ""
    description: str = ""

    def validate(self, field: str, value: object) -> str | float:
        if self.choices:
            if not isinstance(value, str) or value not in self.choices:
                raise ParameterError(field, "allowed: " + ", ".join(self.choices))
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(field, f"a number in [{self.low:g}, {self.high:g}] {self.unit}")
        v = float(value)
        if not (math.isfinite(v) and self.low <= v <= self.high):
            raise ParameterError(field, f"value {value!r} outside the allowed range "
                                        f"[{self.low:g}, {self.high:g}] {self.unit}")
        return v


PLATE = ConditionSpec("plate", choices=("steel", "nut"),
                      description="the plate the nut meets: steel, or a plate of glued nuts")


@dataclass(frozen=True)
class ObservableSpec:
    """A lab observable: the range its mean can lie in and the test's conditions."""

    name: str
    unit: str
    low: float
    high: float
    description: str
    conditions: tuple[ConditionSpec, ...] = ()
    open_conditions: bool = False
    """Other conditions pass through to the scene, which checks them (the stacking settings)."""

    def condition(self, name: str) -> ConditionSpec | None:
        return next((c for c in self.conditions if c.name == name), None)


OBSERVABLES: dict[str, ObservableSpec] = {s.name: s for s in (
    ObservableSpec("drop.restitution", "", 0.0, 1.0,
                   "coefficient of restitution from a drop onto a plate (a ratio of speeds)",
                   (PLATE, ConditionSpec("height_m", low=0.005, high=2.0, unit="m",
                                         description="drop height (default 0.2 m)"))),
    ObservableSpec("slide.tan_tilt", "", 0.0, math.tan(math.radians(80.0)),
                   "tangent of the plate tilt at which a glued group of nuts slides "
                   "(a tilt of 0 to 80 deg)",
                   (PLATE, ConditionSpec("load", low=0.0, high=50.0, unit="x the group's weight",
                                         description="a weight on the group, as a multiple of "
                                                     "its own weight (default 0)"))),
    ObservableSpec("roll.tan_tilt", "", 0.0, math.tan(math.radians(80.0)),
                   "tangent of the plate tilt at which a nut rolls (a tilt of 0 to 80 deg)",
                   (PLATE, ConditionSpec("laid", choices=("thickness", "width", "length"),
                                         description="how the nut lies: on its side, on its "
                                                     "edge, or stood on its end (tips over)"))),
    ObservableSpec("bulk.density", "kg/m3", 1.0, 20000.0,
                   "bulk density of poured nuts in a measuring cup"),
    ObservableSpec("stacking.angle", "deg", 0.0, 90.0,
                   "stacking (repose) angle of the lifted-cylinder test",
                   (ConditionSpec("preset", choices=("paper", "lab", "quick"),
                                  description="the stacking preset"),), open_conditions=True),
    ObservableSpec("stacking.height", "mm", 0.0, 1000.0,
                   "height of the pile's top above the plate in the lifted-cylinder test, read "
                   "off the same side photograph as the angle",
                   (ConditionSpec("preset", choices=("paper", "lab", "quick"),
                                  description="the stacking preset"),), open_conditions=True),
    ObservableSpec("stacking.base_diameter", "mm", 0.0, 1000.0,
                   "width of the pile at the plate in the lifted-cylinder test (its base "
                   "diameter), read off the same side photograph as the angle",
                   (ConditionSpec("preset", choices=("paper", "lab", "quick"),
                                  description="the stacking preset"),), open_conditions=True),
)}
BENCH_OBSERVABLES = tuple(n for n in OBSERVABLES if not n.startswith("stacking."))
"""The observables a bench test measures in seconds (the service diagnoses these)."""


def validate_observation(field: str, obs: Mapping[str, Any],
                         allowed: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Check one observation (a mapping) against its spec; the checked copy, or a
    ParameterError naming ``field.<key>`` and what is allowed."""
    names = tuple(OBSERVABLES) if allowed is None else allowed
    name = obs.get("observable")
    if name not in names:
        raise ParameterError(f"{field}.observable", "allowed: " + ", ".join(names))
    spec = OBSERVABLES[str(name)]
    out: dict[str, Any] = {"observable": spec.name}
    conditions = obs.get("conditions") or {}
    if not isinstance(conditions, Mapping):
        raise ParameterError(f"{field}.conditions", "an object of the test's settings")
    checked = {}
    for key, value in conditions.items():
        cond = spec.condition(str(key))
        if cond is None and spec.open_conditions:
            checked[str(key)] = value
            continue
        if cond is None:
            raise ParameterError(f"{field}.conditions.{key}", f"{spec.name} takes " + (
                ", ".join(c.name for c in spec.conditions) or "no conditions"))
        checked[cond.name] = cond.validate(f"{field}.conditions.{key}", value)
    out["conditions"] = checked
    width = spec.high - spec.low
    for key, low, high in (("mean", spec.low, spec.high), ("sd", 0.0, width)):
        value = obs.get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(float(value)) or not low <= float(value) <= high:
            raise ParameterError(f"{field}.{key}", f"a number in [{low:.6g}, {high:.6g}]"
                                 + (f" {spec.unit}" if spec.unit else ""))
        out[key] = float(value)
    n = obs.get("n")
    if isinstance(n, bool) or not isinstance(n, (int, float)) or not math.isfinite(n) \
            or n != int(n) or not 1 <= n <= MAX_REPEATS:
        raise ParameterError(f"{field}.n", f"a whole number in [1, {MAX_REPEATS}]")
    out["n"] = int(n)
    role = obs.get("role", "") or ""
    if role not in ("", "calibration", "held_out"):
        raise ParameterError(f"{field}.role", "allowed: calibration, held_out, or empty")
    out["role"] = role
    return out

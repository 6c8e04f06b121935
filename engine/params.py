"""Public parameter names of the stacking-angle calibration, their SI defaults and allowed ranges.

Every later layer (statistics, service, client) speaks these names. Values are SI: shear modulus in
Pa, density in kg/m3; friction and restitution coefficients are dimensionless. The user-facing
edges may show MPa (see ``ParameterSpec.display_unit``/``display_scale``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass


class ParameterError(ValueError):
    """A parameter name is unknown or its value lies outside the allowed range.

    ``field`` names the offending parameter so that the service can report it in a 422.
    """

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass(frozen=True)
class ParameterSpec:
    name: str
    unit: str  # SI unit ("" for dimensionless)
    low: float  # inclusive lower bound
    high: float  # inclusive upper bound
    description: str
    display_unit: str = ""
    display_scale: float = 1.0  # display value = SI value * display_scale

    def to_dict(self) -> dict:
        return asdict(self)

    def check(self, value: float) -> float:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParameterError(self.name, f"must be a number, got {value!r}") from None
        if not math.isfinite(v) or v < self.low or v > self.high:
            raise ParameterError(
                self.name,
                f"value {value!r} outside the allowed range [{self.low:g}, {self.high:g}]"
                + (f" {self.unit}" if self.unit else ""),
            )
        return v


def _material(prefix: str, what: str, g_lo: float, g_hi: float, rho_lo: float, rho_hi: float):
    return [
        ParameterSpec(f"{prefix}.poisson_ratio", "", 0.0, 0.5, f"Poisson's ratio of {what}"),
        ParameterSpec(
            f"{prefix}.shear_modulus", "Pa", g_lo, g_hi, f"shear modulus of {what}", "MPa", 1e-6
        ),
        ParameterSpec(f"{prefix}.density", "kg/m3", rho_lo, rho_hi, f"density of {what}"),
    ]


def _pair(pair: str, what: str):
    return [
        ParameterSpec(f"{pair}.restitution", "", 0.01, 1.0, f"coefficient of restitution, {what}"),
        ParameterSpec(f"{pair}.static_friction", "", 0.0, 2.0, f"static friction, {what}"),
        ParameterSpec(
            f"{pair}.rolling_friction", "", 0.0, 1.0, f"rolling friction (EDEM type A), {what}"
        ),
    ]


PARAMETER_SPECS: dict[str, ParameterSpec] = {
    s.name: s
    for s in (
        _material("nut", "the nut", 1e4, 1e10, 100.0, 5000.0)
        + _material("steel", "steel (plate, cylinder)", 1e8, 5e11, 1000.0, 20000.0)
        + _pair("nut-nut", "nut on nut")
        + _pair("nut-steel", "nut on steel")
    )
}

# The study's directly measured values (docs/study.md sections 1-2) and steel as section 1 says.
STUDY_MEASURED: dict[str, float] = {
    "nut.poisson_ratio": 0.34,
    "nut.shear_modulus": 7.09e6,
    "nut.density": 875.4,
    "steel.poisson_ratio": 0.3,
    "steel.shear_modulus": 7.0e10,
    "steel.density": 7850.0,
    "nut-nut.restitution": 0.38,
    "nut-nut.static_friction": 0.73,
    "nut-nut.rolling_friction": 0.53,
    "nut-steel.restitution": 0.32,
    "nut-steel.static_friction": 0.58,
    "nut-steel.rolling_friction": 0.46,
}

# The study's calibrated optimum (section 4.4) with the steepest-ascent hold values (section 4.2).
STUDY_CALIBRATED: dict[str, float] = {
    **STUDY_MEASURED,
    "nut.poisson_ratio": 0.3,
    "nut.shear_modulus": 7.5e6,
    "nut-nut.restitution": 0.35,
    "nut-nut.static_friction": 0.50,
    "nut-nut.rolling_friction": 0.36,
    "nut-steel.restitution": 0.42,
    "nut-steel.static_friction": 0.55,
    "nut-steel.rolling_friction": 0.50,
}

BUILTIN_PARAMETER_SETS: dict[str, dict[str, float]] = {
    "study-measured": STUDY_MEASURED,
    "study-calibrated": STUDY_CALIBRATED,
}

DEFAULT_PARAMETERS = STUDY_CALIBRATED


#: Allowed time step, as a fraction of the Rayleigh time step of the smallest sphere (the one
#: source: engine/dem/simulation.py checks it, the scene settings and scene JSON validate it).
TIME_STEP_FRACTION_RANGE = (0.005, 0.5)


def file_error_reason(exc: Exception) -> str:
    """The short reason of a failed file read: OSError's strerror, else the message
    (UnicodeDecodeError has no strerror)."""
    return getattr(exc, "strerror", None) or str(exc)


def validate_parameters(values: Mapping[str, object], *, complete: bool = True) -> dict[str, float]:
    """Check names and ranges; return a new dict of floats.

    With ``complete`` the defaults fill the names not given, so the result is a full set.
    Raises :class:`ParameterError` naming the first offending field.
    """
    out: dict[str, float] = dict(DEFAULT_PARAMETERS) if complete else {}
    for name, value in values.items():
        spec = PARAMETER_SPECS.get(name)
        if spec is None:
            raise ParameterError(
                name, "unknown parameter; known names: " + ", ".join(sorted(PARAMETER_SPECS))
            )
        out[name] = spec.check(value)  # type: ignore[arg-type]
    return out


def parse_assignment(text: str) -> tuple[str, float]:
    """Parse ``name=value`` as typed on a command line (SI units)."""
    if "=" not in text:
        raise ParameterError(text, "expected NAME=VALUE")
    name, _, raw = text.partition("=")
    name = name.strip()
    if name not in PARAMETER_SPECS:
        raise ParameterError(
            name, "unknown parameter; known names: " + ", ".join(sorted(PARAMETER_SPECS))
        )
    return name, PARAMETER_SPECS[name].check(raw.strip())  # type: ignore[arg-type]

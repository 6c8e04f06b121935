"""The stacking test's settings and its named presets: one source for the service, the CLI and
the scene (pure Python, no numba, so the API process can validate without the kernels).

Three presets, each a different test (docs/stacking.md says why each setting is what it is):

``paper``
    the study's *simulated* protocol (docs/study.md section 3): a factory plane above the tube
    generates 500 nuts at 200/s over 2.5 s, 0.5 m/s downward; the tube (80 x 150 mm) holds about
    135 of them and the rest overflow round it onto the plate, where they stay; settle, lift at
    0.05 m/s, settle, measure. Every EDEM angle of the study was made this way.
``lab``
    the laboratory's protocol: the tube filled flush to its rim, then lifted.
``quick``
    a cheaper version of ``paper``'s protocol for demos and CI: the same tube and factory, 300
    nuts generated (1.5 s at 200/s), so the tube still overflows and the pile keeps its foot,
    lifted at 0.1 m/s. Its offset from ``paper`` over the study's Box-Behnken points is in
    docs/stacking.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from functools import lru_cache
from typing import Literal, get_args

from engine.params import TIME_STEP_FRACTION_RANGE, ParameterError

#: The preset names, in the order users see them (the single source; Literal for schemas).
PresetName = Literal["paper", "lab", "quick"]
PRESET_NAMES: tuple[str, ...] = get_args(PresetName)

#: How the tube is filled: ``overflow`` generates ``n_particles`` at the factory rate and lets the
#: surplus spill round the tube (the study's simulation); ``flush`` fills to the rim (the lab).
FillProtocol = Literal["overflow", "flush"]
FILL_PROTOCOLS: tuple[str, ...] = get_args(FillProtocol)

#: Where a silhouette flank starts (engine.measure.repose.FLANK_REFERENCES, which owns the
#: measurement; that module loads scipy, which the API process need not: a test ties the two).
FlankReference = Literal["crest", "axis"]
FLANK_REFERENCES: tuple[str, ...] = get_args(FlankReference)

#: What wakes a sleeping nut (engine.dem.state.SLEEP_WAKE_RULES, which owns the rules; a test ties
#: the two): "exact" or the thresholds of "speed" (not exact: docs/stacking.md measured it)
SleepRule = Literal["exact", "speed"]
SLEEP_RULES: tuple[str, ...] = get_args(SleepRule)

AngleMethod = Literal["silhouette", "surface"]
ANGLE_METHODS: tuple[str, ...] = get_args(AngleMethod)

#: Largest template description accepted in settings (characters).
MAX_TEMPLATE_CHARS = 20_000


@dataclass
class StackingSettings:
    """The scene's geometry and protocol. Lengths in mm (user-facing), times in s."""

    fill_protocol: str = "overflow"
    cylinder_diameter_mm: float = 80.0
    cylinder_height_mm: float = 150.0
    plate_radius_mm: float = 250.0
    lift_speed: float = 0.05  # m/s
    factory_rate: float = 200.0  # clumps per second
    factory_interval: float = 0.05  # s between batches (rate * interval clumps each)
    factory_speed: float = 0.5  # m/s downward
    factory_gap_mm: float = 20.0  # region bottom above the rim
    factory_depth_mm: float = 80.0  # region height
    factory_radius_mm: float = 0.0  # region radius; 0 = the tube's radius less 1 mm
    size_sd: float = 0.025  # relative sd of the size scale (nut width sd / width, study 1)
    n_particles: int = 500  # overflow: generate exactly this many; flush: a cap (0 = none)
    max_particles: int = 600
    fill_margin_mm: float = 4.0  # flush: stop generating when the bed is this close to the rim
    time_step_fraction: float = 0.2  # of the Rayleigh time step of the smallest sphere
    settle_speed: float = 0.01  # m/s, rms speed below which the bed counts as at rest
    landed_speed: float = 0.1  # m/s, rms speed that ends the fill once generation has stopped
    fill_cap: float = 6.0  # s, time caps of the stages
    settle_cap: float = 1.5
    lift_clearance_mm: float = 3.0  # rim above the highest nut when the lift ends
    final_settle_cap: float = 2.0
    min_stage_time: float = 0.1  # s, a settle stage lasts at least this long
    # s, the final settle lasts at least this long (0: min_stage_time). The rms criterion is met
    # 0.1-0.2 s after the lift; with the explicit type A steps the heap was still slumping then
    # (docs/stacking.md, 2026-12-22)
    final_settle_min: float = 0.0
    # sleeping bodies (docs/engine.md): a nut calmer than sleep_speed for sleep_time is frozen
    # until something moving comes within reach; 0 turns it off (the default; `paper` sets the
    # speed rule: PAPER_SLEEP below, and the evidence for it in docs/stacking.md)
    sleep_speed: float = 0.0  # m/s
    sleep_time: float = 0.05  # s
    sleep_rule: str = "exact"  # or "speed" (thresholds, not exact)
    template: str = "nut"  # "nut", "sphere:R_mm" or the (x, y, z, r) mm rows as JSON text
    # cohesion energy density of the simplified JKR law (J/m3), read only when the contact
    # model's cohesion slot is not "off" (docs/engine.md); 0 = none
    cohesion_nut_nut: float = 0.0
    cohesion_nut_steel: float = 0.0
    # which measurement is the headline angle_deg: "silhouette" (default: the target 39.59 deg
    # was measured on a side photo, and the silhouette is what that photo shows) or "surface"
    angle_method: str = "silhouette"
    # where a silhouette flank starts: "axis" (the tube's axis; robust to a nut standing on end
    # at the top) or "crest" (the shoulder of the top); docs/stacking.md
    flank_from: str = "axis"
    n_sectors: int = 8
    n_views: int = 8

    def validate(self) -> StackingSettings:
        def need(name: str, ok: bool, allowed: str) -> None:
            if not ok:
                raise ParameterError(f"settings.{name}",
                                     f"value {getattr(self, name)!r} outside {allowed}")

        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ParameterError(f"settings.{f.name}", "must be a finite number")
        for name, choices in SETTING_CHOICES.items():
            need(name, getattr(self, name) in choices, "{" + ", ".join(choices) + "}")
        need("template", 1 <= len(self.template) <= MAX_TEMPLATE_CHARS,
             f"1 to {MAX_TEMPLATE_CHARS} characters")
        for name, allowed in SETTING_RANGES.items():
            low = getattr(self, allowed.low_setting) if allowed.low_setting else allowed.low
            need(name, allowed.holds(getattr(self, name), low), allowed.text())
        if self.fill_protocol == "overflow":
            need("n_particles", self.n_particles >= 1,
                 "[1, 5000] (the overflow protocol generates exactly n_particles)")
        need("final_settle_min", self.final_settle_min <= self.final_settle_cap,
             f"[0, final settle cap {self.final_settle_cap:g}] s")
        # the factory draws orientations uniformly and places a clump only where it lies wholly
        # inside its region, so the region must hold the largest clump in every orientation;
        # a thinner one places few or none (a 20 mm region made 201 of 500 nuts in the 6 s cap)
        across = 2.0 * clump_reach_mm(self.template) * (1.0 + 3.0 * self.size_sd)
        need("factory_depth_mm", self.factory_depth_mm >= across,
             f"[{across:.1f}, 1000] mm (the factory region must hold the clump in every "
             f"orientation: {across:.1f} mm across at its largest size)")
        if self.factory_radius_mm > 0.0:
            need("factory_radius_mm", 2.0 * self.factory_radius_mm >= across,
                 f"0 or [{across / 2:.1f}, 2500] mm (the factory region must hold the clump in "
                 f"every orientation: {across:.1f} mm across at its largest size)")
        else:
            need("cylinder_diameter_mm", self.cylinder_diameter_mm >= across + 2.0,
                 f"[{across + 2.0:.1f}, 1000] mm (the factory region, 1 mm inside the tube, "
                 f"must hold the clump in every orientation: {across:.1f} mm across at its "
                 "largest size)")
        return self

    def factory_radius_m(self) -> float:
        """The factory region's radius, m (the tube's radius less 1 mm unless set)."""
        if self.factory_radius_mm > 0.0:
            return self.factory_radius_mm / 1000.0
        return self.cylinder_diameter_mm / 2000.0 - 0.001


@lru_cache(maxsize=64)
def clump_reach_mm(template: str) -> float:
    """Radius (mm) of the sphere about its centre of mass that encloses the clump named by the
    ``template`` setting, at size scale 1; ParameterError for a spec that is not a clump."""
    from engine.dem.templates import template_from_spec  # NumPy only, no kernels

    try:
        return float(template_from_spec(template).bounding_radius) * 1e3
    except ValueError as exc:
        raise ParameterError("settings.template", str(exc)) from exc


@dataclass(frozen=True)
class Range:
    """The allowed values of a numeric setting: ``[low, high]`` (``(low, high]`` when
    ``low_open``); ``low_setting`` names a setting whose value is the low end instead (a rule
    across fields; ``low`` is then that setting's own lowest value)."""

    low: float
    high: float
    unit: str = ""
    low_open: bool = False
    low_setting: str = ""
    note: str = ""

    def holds(self, value: float, low: float | None = None) -> bool:
        low = self.low if low is None else low
        return (low < value if self.low_open else low <= value) and value <= self.high

    def text(self) -> str:
        low = self.low_setting.removesuffix("_mm").replace("_", " ") or _number(self.low)
        out = f"{'(' if self.low_open else '['}{low}, {_number(self.high)}]"
        return " ".join(p for p in (out, self.unit, self.note) if p)


def _number(x: float) -> str:
    return f"{x:g}".replace("e-0", "e-")


_SECONDS_CAP = Range(0, 60, "s", low_open=True)

#: The one table of the numeric settings' ranges: the engine checks them (``validate``) and the
#: service's request schema (``service.schemas.core.StackingOverrides``) is built from them, so
#: that the OpenAPI shows each as minimum / maximum.
SETTING_RANGES: dict[str, Range] = {
    "cylinder_diameter_mm": Range(30, 1000, "mm"),
    "cylinder_height_mm": Range(20, 1000, "mm"),
    "plate_radius_mm": Range(30, 5000, "mm", low_setting="cylinder_diameter_mm"),
    "lift_speed": Range(0.001, 1.0, "m/s"),
    "factory_rate": Range(1, 10000, "1/s"),
    "factory_interval": Range(0.001, 1.0, "s"),
    "factory_speed": Range(0, 10, "m/s"),
    "factory_gap_mm": Range(0, 500, "mm"),
    "factory_depth_mm": Range(5, 1000, "mm"),
    "factory_radius_mm": Range(0, 2500, "mm", note="(0: the tube's radius less 1 mm)"),
    "size_sd": Range(0, 0.2),
    "n_particles": Range(0, 5000),
    "max_particles": Range(1, 5000),
    "fill_margin_mm": Range(0, 100, "mm"),
    "settle_speed": Range(1e-5, 1.0, "m/s"),
    "landed_speed": Range(1e-5, 1.0, "m/s"),
    "lift_clearance_mm": Range(0, 100, "mm"),
    "min_stage_time": Range(0, 10, "s"),
    "final_settle_min": Range(0, 60, "s", note="(not above final_settle_cap; 0: min_stage_time)"),
    "cohesion_nut_nut": Range(0, 1e6, "J/m3", note="(read with cohesion model sjkr or sjkr_net)"),
    "cohesion_nut_steel": Range(0, 1e6, "J/m3", note="(read with cohesion model sjkr or sjkr_net)"),
    "sleep_speed": Range(0, 0.1, "m/s", note="(0: no sleeping)"),
    "sleep_time": Range(0.001, 10, "s"),
    "n_sectors": Range(8, 72),
    "n_views": Range(4, 72),
    "fill_cap": _SECONDS_CAP,
    "settle_cap": _SECONDS_CAP,
    "final_settle_cap": _SECONDS_CAP,
    "time_step_fraction": Range(*TIME_STEP_FRACTION_RANGE, "of the Rayleigh time step"),
}

#: The settings that take one of a few names (each a Literal above, for the schemas).
SETTING_CHOICES: dict[str, tuple[str, ...]] = {
    "fill_protocol": FILL_PROTOCOLS,
    "angle_method": ANGLE_METHODS,
    "flank_from": FLANK_REFERENCES,
    "sleep_rule": SLEEP_RULES,
}


#: `paper` puts calm nuts to sleep by the `speed` rule (2 mm/s for 0.05 s): with the heap held
#: at rest by the implicit type A step, 24 paired seeds at the Box-Behnken centre read the same
#: angle with and without it (docs/stacking.md, "Sleeping bodies"), and the lift runs 15 % faster.
#: `quick` stays awake: there the same rule moved the angle by -1.26 +- 0.69 deg for 7.5 % of CPU.
PAPER_SLEEP: dict[str, object] = {"sleep_speed": 0.002, "sleep_time": 0.05, "sleep_rule": "speed"}

PRESETS: dict[str, dict[str, object]] = {
    "paper": dict(PAPER_SLEEP),
    "lab": {"fill_protocol": "flush", "n_particles": 0},
    "quick": {"n_particles": 300, "lift_speed": 0.1},
}
assert tuple(PRESETS) == PRESET_NAMES


def _coerce(key: str, value: object, kind: type) -> object:
    """A setting's value as its declared type; bools, fractional ints and other types refused."""
    if isinstance(value, bool):
        expected = {int: "an integer", float: "a number", str: "a string"}[kind]
        raise ParameterError(f"settings.{key}", f"expected {expected}, not a boolean")
    if kind is int:
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if not isinstance(value, int):
            raise ParameterError(f"settings.{key}", "expected an integer")
        return value
    if kind is float:
        if not isinstance(value, int | float):
            raise ParameterError(f"settings.{key}", "expected a number")
        return float(value)
    if not isinstance(value, str):
        raise ParameterError(f"settings.{key}", "expected a string")
    return value


def resolve_settings(preset: str, overrides: Mapping[str, object] | None) -> StackingSettings:
    """The preset's settings with the overrides applied, validated (ParameterError names the
    field and the allowed range)."""
    if preset not in PRESETS:
        raise ParameterError("preset", f"unknown preset {preset!r}; allowed: "
                             + ", ".join(PRESETS))
    values: dict[str, object] = dict(PRESETS[preset])
    known = {f.name for f in fields(StackingSettings)}
    for key, value in (overrides or {}).items():
        if key not in known:
            raise ParameterError(f"settings.{key}", "unknown setting; known: "
                                 + ", ".join(sorted(known)))
        values[key] = value
    defaults = StackingSettings()
    typed = {k: _coerce(k, v, type(getattr(defaults, k))) for k, v in values.items()}
    return StackingSettings(**typed).validate()  # type: ignore[arg-type]


def protocol_of(settings: StackingSettings) -> str:
    """A one-line description of the test a setting makes, stored with every result."""
    s = settings
    if s.fill_protocol == "overflow":
        fill = (f"{s.n_particles} generated at {s.factory_rate:g}/s, {s.factory_speed:g} m/s "
                "down, overflow kept on the plate")
    else:
        fill = "filled flush to the rim"
    settle = (f"; measured after at least {s.final_settle_min:g} s of final settling"
              if s.final_settle_min > s.min_stage_time else "")
    sleep = (f"; nuts calmer than {s.sleep_speed * 1e3:g} mm/s for {s.sleep_time:g} s sleep "
             f"({s.sleep_rule} rule)" if s.sleep_speed > 0 else "")
    return (f"{s.fill_protocol}: {s.cylinder_diameter_mm:g} x {s.cylinder_height_mm:g} mm tube, "
            f"{fill}; lifted at {s.lift_speed:g} m/s{settle}{sleep}; angle by {s.angle_method}")

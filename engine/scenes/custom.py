"""A custom DEM scene from JSON: users' own bench tests (drop, impact, incline, rolling...).

    from engine.scenes.custom import load_scene, build_simulation, run_scene
    spec = load_scene("drop.json")        # validated SceneSpec (ParameterError on bad input)
    result = run_scene(spec)              # SceneResult: final state of every body
    sim, bodies = build_simulation(spec)  # the Simulation itself, to step by hand in tests

The format (``docs/scene-json.md`` has a worked example):

- ``materials``: list of {name, density kg/m3, poisson_ratio, shear_modulus Pa}
- ``pairs``: {"a-b": {restitution, static_friction, rolling_friction,
  cohesion_energy_density J/m3 (optional)}}; every pair a body can meet is required
- ``templates``: {name: "nut" | "sphere:R_mm" | [[x, y, z, r], ...] in mm}
- ``bodies``: list of {template, material, position m, quaternion [w, x, y, z],
  velocity m/s, angular_velocity rad/s, scale, fixed}
- ``walls``: list of {type: "plane", point, normal, material, extent m, velocity} or
  {type: "cylinder", base, axis, radius m, length m, material, velocity}
- ``gravity`` m/s2, ``model`` {slot: variant} (``MODEL_CHOICES``), ``duration`` s,
  ``dt`` s or ``time_step_fraction`` (of the Rayleigh time step of the smallest sphere),
  ``output_every`` s (optional trajectory)

Units are SI except template sphere tables (mm, as users type clump tables). Every validation
error is a ``ParameterError`` whose ``field`` is the JSON path (``bodies[2].velocity``) and
whose message says the allowed range.

Time integration note: the engine's leapfrog is kick-then-drift, v += a dt; x += v dt, so the
input velocity acts as v(-dt/2) and a body falling from rest is at z0 - g t^2/2 - g t dt/2 after
time t (the O(dt) offset is the half-step); reported velocities are the half-step velocities
v(t - dt/2).

Why this module is long: the scene schema (every field with its range) and the builder that
reads it are one contract; split, a field and its use would live apart.
"""

from __future__ import annotations

import functools
import json
import math
import time
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from engine import ENGINE_VERSION
from engine.dem.materials import (
    MODEL_CHOICES,
    PAIR_RANGES,
    Material,
    ModelSpec,
    PairProperties,
)
from engine.dem.simulation import (
    TIME_STEP_FRACTION_RANGE,
    Simulation,
    check_time_step_fraction,
    rayleigh_time_step,
)
from engine.dem.templates import ClumpTemplate, template_from_spec
from engine.params import ParameterError, file_error_reason
from engine.result import Progress

__all__ = [
    "SceneSpec",
    "SceneResult",
    "BodyState",
    "Frame",
    "load_scene",
    "parse_scene",
    "build_simulation",
    "resolve_time_step",
    "run_scene",
]

MAX_BODIES = 100_000
MAX_STEPS = 500_000_000
MAX_FRAMES = 100_000


def _num(lo: float | None, hi: float | None, unit: str = "", *, lo_open: bool = False,
         default: Any = ..., description: str = "") -> Any:
    """A numeric Field with bounds and its allowed range spelled out for error messages."""
    kwargs: dict[str, Any] = {}
    if lo is not None:
        kwargs["gt" if lo_open else "ge"] = lo
    if hi is not None:
        kwargs["le"] = hi
    left = "(" if lo_open or lo is None else "["
    allowed = f"{left}{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}"
    allowed += ")" if hi is None else "]"
    if unit:
        allowed += f" {unit}"
    return Field(default, description=description or allowed,
                 json_schema_extra={"allowed": allowed}, **kwargs)


def _vec(n: int, unit: str, default: Any = ...) -> Any:
    allowed = f"{n} finite numbers" + (f" ({unit})" if unit else "")
    return Field(default, description=allowed, json_schema_extra={"allowed": allowed})


Vec3 = tuple[float, float, float]
_NAME_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]*$"


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class MaterialSpec(_Spec):
    """Bulk properties of one material (SI)."""

    name: str = Field(pattern=_NAME_PATTERN, json_schema_extra={
        "allowed": "letters, digits and _ (no '-', it separates pair names)"})
    density: float = _num(1.0, 1e5, "kg/m3")
    poisson_ratio: float = _num(0.0, 0.5)
    shear_modulus: float = _num(1e3, 1e13, "Pa")


class PairSpec(_Spec):
    """Contact coefficients of one material pair (ranges as ``PairProperties.validate``)."""

    restitution: float = _num(*PAIR_RANGES["restitution"])
    static_friction: float = _num(*PAIR_RANGES["static_friction"])
    rolling_friction: float = _num(*PAIR_RANGES["rolling_friction"])
    cohesion_energy_density: float = _num(*PAIR_RANGES["cohesion_energy_density"], "J/m3",
                                          default=0.0)


class BodySpec(_Spec):
    """One rigid clump: pose in the template's principal frame, velocities in the space frame."""

    template: str = Field(json_schema_extra={
        "allowed": "a name in 'templates', or 'nut' / 'sphere:R_mm'"})
    material: str = Field(json_schema_extra={"allowed": "a name in 'materials'"})
    position: Vec3 = _vec(3, "m")
    quaternion: tuple[float, float, float, float] = _vec(4, "w, x, y, z; not all 0",
                                                          default=(1.0, 0.0, 0.0, 0.0))
    velocity: Vec3 = _vec(3, "m/s", default=(0.0, 0.0, 0.0))
    angular_velocity: Vec3 = _vec(3, "rad/s", default=(0.0, 0.0, 0.0))
    scale: float = _num(0.0, 100.0, lo_open=True, default=1.0,
                        description="length scale of the template, (0, 100]")
    fixed: bool = False

    @field_validator("quaternion")
    @classmethod
    def _unit_quaternion(cls, q: tuple[float, float, float, float]):
        if math.sqrt(sum(c * c for c in q)) == 0.0:
            raise ValueError("quaternion must not be all zeros")
        return q


class PlaneSpec(_Spec):
    """A flat wall through ``point`` facing ``normal``; ``extent`` (m) bounds it to a disc."""

    type: Literal["plane"]
    point: Vec3 = _vec(3, "m")
    normal: Vec3 = _vec(3, "non-zero")
    material: str = Field(json_schema_extra={"allowed": "a name in 'materials'"})
    extent: float | None = _num(0.0, None, "m (omit for an infinite plane)", lo_open=True,
                                default=None)
    velocity: Vec3 = _vec(3, "m/s", default=(0.0, 0.0, 0.0))

    @field_validator("normal")
    @classmethod
    def _nonzero(cls, v: Vec3):
        if math.sqrt(sum(c * c for c in v)) == 0.0:
            raise ValueError("normal must be a non-zero vector")
        return v


class CylinderSpec(_Spec):
    """An open tube of zero wall thickness from ``base`` along ``axis`` (both rims felt)."""

    type: Literal["cylinder"]
    base: Vec3 = _vec(3, "m")
    axis: Vec3 = _vec(3, "non-zero")
    radius: float = _num(0.0, 100.0, "m", lo_open=True)
    length: float = _num(0.0, 100.0, "m", lo_open=True)
    material: str = Field(json_schema_extra={"allowed": "a name in 'materials'"})
    velocity: Vec3 = _vec(3, "m/s", default=(0.0, 0.0, 0.0))

    @field_validator("axis")
    @classmethod
    def _nonzero(cls, v: Vec3):
        if math.sqrt(sum(c * c for c in v)) == 0.0:
            raise ValueError("axis must be a non-zero vector")
        return v


WallSpec = Annotated[PlaneSpec | CylinderSpec, Field(discriminator="type")]


class SceneSpec(_Spec):
    """A whole custom scene (see the module docstring for the format)."""

    name: str = ""
    description: str = ""
    materials: list[MaterialSpec] = Field(min_length=1, json_schema_extra={
        "allowed": "a non-empty list of {name, density, poisson_ratio, shear_modulus}"})
    pairs: dict[str, PairSpec] = Field(default_factory=dict, json_schema_extra={
        "allowed": "{'a-b': {restitution, static_friction, rolling_friction}}"})
    templates: dict[str, Any] = Field(default_factory=dict, json_schema_extra={
        "allowed": "{name: 'nut' | 'sphere:R_mm' | [[x, y, z, r], ...] mm}"})
    bodies: list[BodySpec] = Field(min_length=1, max_length=MAX_BODIES, json_schema_extra={
        "allowed": f"1 to {MAX_BODIES} bodies"})
    walls: list[WallSpec] = Field(default_factory=list)
    gravity: Vec3 = _vec(3, "m/s2", default=(0.0, 0.0, -9.81))
    model: dict[str, Any] = Field(default_factory=dict, json_schema_extra={
        "allowed": "{slot: variant}, slots " + ", ".join(MODEL_CHOICES)})
    duration: float = _num(0.0, 1e4, "s", lo_open=True)
    dt: float | None = _num(0.0, 1e-2, "s", lo_open=True, default=None)
    time_step_fraction: float | None = _num(*TIME_STEP_FRACTION_RANGE,
                                            "of the Rayleigh time step", default=None)
    output_every: float | None = _num(0.0, None, "s (at least dt, at most duration)",
                                      lo_open=True, default=None)

    @field_validator("gravity")
    @classmethod
    def _gravity_bound(cls, g: Vec3):
        if math.sqrt(sum(c * c for c in g)) > 1e4:
            raise ValueError("|gravity| must be at most 1e4 m/s2")
        return g


# ------------------------------------------------------------------------------- results


class BodyState(BaseModel):
    """State of one body: SI, space frame, quaternion (w, x, y, z) of the principal frame."""

    index: int
    template: str
    material: str
    position: list[float]
    quaternion: list[float]
    velocity: list[float]  # half-step (leapfrog) velocity v(t - dt/2), m/s
    angular_velocity: list[float]  # rad/s
    active: bool


class Frame(BaseModel):
    """One trajectory sample: time (s) and the state of every body."""

    time_s: float
    bodies: list[BodyState]


class SceneResult(BaseModel):
    """The outcome of a custom scene and how it was made (JSON-serialisable)."""

    kind: str = "custom_scene"
    name: str = ""
    time_s: float  # simulated time reached
    steps: int
    dt_s: float
    rayleigh_time_step_s: float  # of the smallest sphere
    time_step_fraction: float  # dt / rayleigh_time_step_s
    n_bodies: int
    n_spheres: int
    wall_s: float  # wall time of the stepping (excludes building the scene)
    build_wall_s: float  # wall time of validation, templates and setup
    sphere_steps_per_s: float
    kinetic_energy_J: dict[str, float]  # {"translational", "rotational"} of the free bodies
    bodies: list[BodyState]
    trajectory: list[Frame] = Field(default_factory=list)
    model_spec: dict
    engine_version: str
    scene: dict  # the validated input, as run


# ------------------------------------------------------------------------------- validation


def _path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _unwrap(annotation: Any) -> list[Any]:
    """The concrete types inside Optional / Annotated / unions."""
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _unwrap(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        out: list[Any] = []
        for a in typing.get_args(annotation):
            out += _unwrap(a)
        return out
    return [annotation]


def _describe(loc: tuple[Any, ...]) -> tuple[str, str, list[str]]:
    """Walk ``loc`` through the spec models; return (clean JSON path, allowed range, the
    fields known at the last model level)."""
    current: list[Any] = [SceneSpec]
    allowed = ""
    known: list[str] = []
    clean: list[Any] = []
    for part in loc:
        models = [c for c in current if isinstance(c, type) and issubclass(c, BaseModel)]
        if isinstance(part, str) and models:
            # a discriminated union puts the tag in the path: keep the real field names only
            tagged = [m for m in models if part not in m.model_fields
                      and m.model_fields.get("type") is not None
                      and typing.get_args(m.model_fields["type"].annotation) == (part,)]
            if tagged:
                current = tagged
                continue
            model = next((m for m in models if part in m.model_fields), None)
            clean.append(part)
            if model is None:
                known = sorted({f for m in models for f in m.model_fields})
                allowed = ""
                current = []
                continue
            info = model.model_fields[part]
            extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
            allowed = str(extra.get("allowed", info.description or ""))
            current = _unwrap(info.annotation)
            continue
        clean.append(part)
        nxt: list[Any] = []
        for c in current:
            origin = typing.get_origin(c)
            args = typing.get_args(c)
            if origin in (list, tuple) and args:
                nxt += _unwrap(args[0])
            elif origin is dict and len(args) == 2:
                nxt += _unwrap(args[1])
        current = nxt
    return _path(tuple(clean)), allowed, known


def _from_validation_error(exc: ValidationError) -> ParameterError:
    """The first pydantic error as a ParameterError naming the JSON path and allowed range."""
    err = exc.errors()[0]
    path, allowed, known = _describe(tuple(err["loc"]))
    kind = err["type"]
    got = err.get("input")
    if kind == "extra_forbidden":
        return ParameterError(path, "unknown field; allowed fields: " + ", ".join(known))
    if kind == "missing":
        return ParameterError(path, "required" + (f"; allowed: {allowed}" if allowed else ""))
    if kind == "union_tag_invalid":
        return ParameterError(path + ".type" if path else "type",
                              "unknown wall type; allowed: plane, cylinder")
    if kind == "union_tag_not_found":
        return ParameterError(path + ".type", "missing; allowed: plane, cylinder")
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal") \
            and allowed:
        return ParameterError(path, f"value {got!r} outside the allowed range {allowed}")
    msg = str(err["msg"])
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    shown = json.dumps(got) if isinstance(got, int | float | str | list | bool) else repr(got)
    if len(shown) > 60:
        shown = shown[:57] + "..."
    text = f"value {shown}: {msg}" if got is not None and kind != "model_type" else msg
    if allowed:
        text += f"; allowed: {allowed}"
    return ParameterError(path or "scene", text)


def parse_scene(data: Mapping[str, Any] | SceneSpec) -> SceneSpec:
    """Validate a scene given as a JSON-like mapping; cross-checks names, pairs, model, time
    step. Raises ``ParameterError`` whose ``field`` is the JSON path of the first problem."""
    if isinstance(data, SceneSpec):
        spec = data
    else:
        if not isinstance(data, Mapping):
            raise ParameterError("scene", "expected a JSON object at the top level")
        try:
            spec = SceneSpec.model_validate(dict(data))
        except ValidationError as exc:
            raise _from_validation_error(exc) from None
    names = [m.name for m in spec.materials]
    for k, name in enumerate(names):
        if names.index(name) != k:
            raise ParameterError(f"materials[{k}].name", f"duplicate material name {name!r}")
    known = set(names)

    def need_material(name: str, field: str) -> None:
        if name not in known:
            raise ParameterError(field, f"unknown material {name!r}; allowed: "
                                 + ", ".join(names))

    templates = _templates(spec)
    for i, b in enumerate(spec.bodies):
        need_material(b.material, f"bodies[{i}].material")
        if b.template not in templates:
            raise ParameterError(
                f"bodies[{i}].template",
                f"unknown template {b.template!r}; allowed: "
                + ", ".join([*spec.templates, "nut", "sphere:R_mm"]),
            )
    for i, w in enumerate(spec.walls):
        need_material(w.material, f"walls[{i}].material")
    for key in spec.pairs:
        parts = key.split("-")
        if len(parts) != 2 or not all(parts):
            raise ParameterError(f"pairs.{key}", "pair key must be 'a-b' with two material "
                                 "names")
        for p in parts:
            need_material(p, f"pairs.{key}")
    body_materials = {body.material for body in spec.bodies}
    contact_materials = body_materials | {w.material for w in spec.walls}
    for a in sorted(body_materials):
        for c in sorted(contact_materials):
            if f"{a}-{c}" not in spec.pairs and f"{c}-{a}" not in spec.pairs:
                raise ParameterError(f"pairs.{a}-{c}",
                                     f"missing: bodies of material {a!r} can touch {c!r}; give "
                                     + ", ".join(f"{k} [{lo:g}, {hi:g}]" for k, (lo, hi)
                                                 in list(PAIR_RANGES.items())[:3]))
    try:
        ModelSpec.from_mapping(spec.model)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ParameterError):
            raise
        raise ParameterError("model", f"{exc}; allowed: {{slot: variant}}") from None
    if spec.dt is not None and spec.time_step_fraction is not None:
        raise ParameterError("dt", "give either dt or time_step_fraction, not both")
    if spec.time_step_fraction is not None:
        check_time_step_fraction(spec.time_step_fraction)
    resolve_time_step(spec, templates)
    return spec


def load_scene(path: str | Path) -> SceneSpec:
    """Read and validate a scene JSON file. Raises ``ParameterError`` (field = the JSON path,
    or the file name for unreadable files and JSON syntax errors)."""
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError(
            str(p), f"cannot read the scene file: {file_error_reason(exc)}"
        ) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParameterError(str(p), f"not valid JSON: {exc.msg} at line {exc.lineno} "
                             f"column {exc.colno}") from None
    return parse_scene(data)


# ------------------------------------------------------------------------------- building


@functools.lru_cache(maxsize=64)
def _template_from_json(text: str) -> ClumpTemplate:
    """Templates are built once per distinct spec (a custom table takes ~0.1-1 s)."""
    return template_from_spec(json.loads(text))


def _templates(spec: SceneSpec) -> dict[str, ClumpTemplate]:
    """The scene's named templates plus the built-in ones its bodies name directly."""
    out: dict[str, ClumpTemplate] = {}
    for name, value in spec.templates.items():
        try:
            if not isinstance(value, str | list):
                raise ValueError(f"got {value!r}")
            out[name] = _template_from_json(json.dumps(value))
        except (ValueError, TypeError) as exc:
            raise ParameterError(f"templates.{name}", f"{exc}; allowed: 'nut', 'sphere:R_mm' "
                                 "(R > 0) or a list of [x, y, z, r] mm with r > 0") from None
    for b in spec.bodies:
        if b.template not in out:
            try:
                out[b.template] = _template_from_json(json.dumps(b.template))
            except ValueError:
                continue  # parse_scene names the body
    return out


def resolve_time_step(spec: SceneSpec, templates: Mapping[str, ClumpTemplate] | None = None):
    """(dt, Rayleigh time step of the smallest sphere), s.

    The Rayleigh step is the minimum over the bodies' element spheres of
    T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766) with each body's own material and scale;
    dt is ``spec.dt`` or ``time_step_fraction`` (default 0.2) times it.
    """
    templates = templates or _templates(spec)
    mats = {m.name: m for m in spec.materials}
    t_r = math.inf
    for b in spec.bodies:
        m = mats[b.material]
        r = float(templates[b.template].sphere_radius.min()) * b.scale
        t_r = min(t_r, rayleigh_time_step(r, m.density, m.shear_modulus, m.poisson_ratio))
    if spec.dt is not None:
        dt = spec.dt
        try:  # an explicit step must resolve the contacts as a fraction would
            check_time_step_fraction(dt / t_r)
        except ParameterError:
            raise ParameterError(
                "dt", f"{dt:.3g} s is {dt / t_r:.3g} of the Rayleigh time step {t_r:.3g} s of "
                "the smallest sphere; allowed [0.005, 0.5] of it "
                f"([{0.005 * t_r:.3g}, {0.5 * t_r:.3g}] s)") from None
    else:
        dt = check_time_step_fraction(spec.time_step_fraction or 0.2) * t_r
    n_steps = spec.duration / dt
    if n_steps > MAX_STEPS:
        raise ParameterError("duration", f"{spec.duration:g} s at dt = {dt:.3g} s is "
                             f"{n_steps:.3g} steps; allowed at most {MAX_STEPS:g} steps")
    if spec.output_every is not None:
        if not (dt <= spec.output_every <= spec.duration):
            raise ParameterError("output_every", f"value {spec.output_every:g} s; allowed "
                                 f"[dt = {dt:.3g}, duration = {spec.duration:g}] s")
        if spec.duration / spec.output_every > MAX_FRAMES:
            raise ParameterError("output_every", f"gives more than {MAX_FRAMES} frames; "
                                 f"allowed at least {spec.duration / MAX_FRAMES:.3g} s")
    return dt, t_r


def build_simulation(spec: Mapping[str, Any] | SceneSpec, body_capacity: int | None = None):
    """Build the ``Simulation`` of a scene (validated first). Returns ``(sim, bodies)``:
    ``bodies`` the body indices in the order of ``spec.bodies``. Nothing is stepped."""
    spec = parse_scene(spec)
    templates = _templates(spec)
    dt, _ = resolve_time_step(spec, templates)
    materials = [Material(m.name, m.density, m.poisson_ratio, m.shear_modulus)
                 for m in spec.materials]
    pairs: dict[tuple[str, str], PairProperties] = {}
    for key, p in spec.pairs.items():
        a, b = key.split("-")
        pairs[(a, b)] = PairProperties(p.restitution, p.static_friction, p.rolling_friction,
                                       p.cohesion_energy_density)
    # material pairs that never meet (wall on wall, unused materials) only complete the table
    filler = next(iter(pairs.values()))
    for ma in materials:
        for mb in materials:
            if (ma.name, mb.name) not in pairs and (mb.name, ma.name) not in pairs:
                pairs[(ma.name, mb.name)] = filler
    sim = Simulation(materials, pairs, dt=dt, model=spec.model, gravity=spec.gravity,
                     body_capacity=body_capacity or max(16, len(spec.bodies)))
    for i, w in enumerate(spec.walls):
        try:
            if isinstance(w, PlaneSpec):
                sim.add_plane(w.point, w.normal, w.material,
                              extent=math.inf if w.extent is None else w.extent,
                              velocity=w.velocity)
            else:
                sim.add_cylinder(w.base, w.axis, w.radius, w.length, w.material,
                                 velocity=w.velocity)
        except ParameterError as exc:
            raise ParameterError(f"walls[{i}].{exc.field.split('.')[-1]}", exc.message) from None
    bodies = []
    for i, body in enumerate(spec.bodies):
        try:
            bodies.append(sim.add_body(templates[body.template], body.material, body.position,
                                       body.quaternion, body.velocity, body.angular_velocity,
                                       scale=body.scale, fixed=body.fixed))
        except ParameterError as exc:
            raise ParameterError(f"bodies[{i}].{exc.field}", exc.message) from None
    return sim, bodies


# ------------------------------------------------------------------------------- running


def _states(sim: Simulation, spec: SceneSpec, bodies: list[int]) -> list[BodyState]:
    """The state of every body of the scene, in the order of ``spec.bodies``."""
    states = sim.body_states(bodies)
    return [BodyState(index=i, template=b.template, material=b.material, **st)
            for i, (b, st) in enumerate(zip(spec.bodies, states, strict=True))]


def run_scene(
    spec: Mapping[str, Any] | SceneSpec,
    progress: Callable[[Progress], None] | None = None,
) -> SceneResult:
    """Validate, build and run a custom scene for ``duration`` seconds.

    ``spec``: a JSON-like mapping or a ``SceneSpec``. ``progress``: called about twice a second
    with an ``engine.result.Progress`` (stage "run"). Returns a ``SceneResult`` with the final
    state of every body (and the trajectory when ``output_every`` is set). Raises
    ``ParameterError`` naming the JSON path before anything runs.
    """
    w0 = time.perf_counter()
    spec = parse_scene(spec)
    sim, bodies = build_simulation(spec)
    _, t_r = resolve_time_step(spec)
    n_total = max(1, int(round(spec.duration / sim.dt)))
    every = (max(1, int(round(spec.output_every / sim.dt))) if spec.output_every is not None
             else 0)
    model = sim.model
    t_build = time.perf_counter() - w0
    trajectory: list[Frame] = []
    if every:
        trajectory.append(Frame(time_s=sim.time, bodies=_states(sim, spec, bodies)))
    w1 = time.perf_counter()
    last_report = -1.0
    chunk = every or 2000
    while sim.steps < n_total:
        n = min(chunk - (sim.steps % chunk), n_total - sim.steps)
        sim.run(n)
        if every and sim.steps % every == 0:
            trajectory.append(Frame(time_s=sim.time, bodies=_states(sim, spec, bodies)))
        now = time.perf_counter()
        if progress is not None and (now - last_report >= 0.5 or sim.steps == n_total):
            last_report = now
            wall = now - w1
            progress(Progress(
                stage="run", stage_index=0, n_stages=1, sim_time_s=sim.time,
                sim_time_estimate_s=n_total * sim.dt, n_particles=int(sim.active().size),
                sphere_steps_per_s=sim.sphere_steps / wall if wall > 0 else 0.0,
                fraction=sim.steps / n_total,
            ))
    wall = time.perf_counter() - w1
    et, er = sim.kinetic_energy()
    return SceneResult(
        name=spec.name,
        time_s=sim.time,
        steps=sim.steps,
        dt_s=sim.dt,
        rayleigh_time_step_s=t_r,
        time_step_fraction=sim.dt / t_r,
        n_bodies=sim.nb,
        n_spheres=sim.ns,
        wall_s=wall,
        build_wall_s=t_build,
        sphere_steps_per_s=sim.sphere_steps / wall if wall > 0 else 0.0,
        kinetic_energy_J={"translational": float(et), "rotational": float(er)},
        bodies=_states(sim, spec, bodies),
        trajectory=trajectory,
        model_spec=model.to_dict(),
        engine_version=ENGINE_VERSION,
        scene=spec.model_dump(mode="json"),
    )

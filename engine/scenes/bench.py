"""Virtual bench tests: the lab's drop, tilting-plate and bulk-density tests (docs/gap.md).

Each test follows the lab protocol of the study (the nut falls from a hole 200 mm above a plate,
a camera at 800 frames/s, a slowly raised plate, glued specimens), not an idealisation of it,
so that what the virtual test returns can be compared with what the lab measured. Each returns
a ``BenchResult``: one observable under stated conditions, with every replicate's value
(replicates differ by seed: orientation, placement, size draw).

    model = BenchModel(parameters=STUDY_CALIBRATED)
    r = drop_test(model, plate="steel", n=20, seed=1)
    print(r.mean, r.sd, r.n, r.extra["kept_fraction"])

Tilting the plate is done by turning gravity in the plate's frame (the plate stays at z = 0 and
gravity g (sin theta, 0, -cos theta) tilts at the protocol's rate): the same mechanics as a
rotating plate for a body at rest on it, without moving walls. Downhill is +x.

SI inside; ``BenchModel.template_mm`` is in mm because clump tables are typed that way.

Why this module is long: three bench tests, each its lab protocol and its measurement, over
one shared scene builder; the protocols are short but many.
"""

from __future__ import annotations

import json
import math
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from typing import Any

import numpy as np

from engine.dem.factory import CylinderRegion, Factory
from engine.dem.materials import Material, ModelSpec, PairProperties, build_pair_tables
from engine.dem.simulation import (
    Simulation,
    check_time_step_fraction,
    hertz_contact_time,
    quat_to_matrix,
    random_quaternions,
    rayleigh_time_step,
)
from engine.dem.templates import NUT_SPHERES_MM, ClumpTemplate, make_template
from engine.params import ParameterError, validate_parameters

G = 9.81

__all__ = [
    "BenchModel",
    "BenchResult",
    "drop_test",
    "slide_test",
    "roll_test",
    "bulk_density_test",
    "rolling_onset_tan",
    "lab_drop_estimator_bias",
    "BENCH_TESTS",
]


# ------------------------------------------------------------------------------ the model


@dataclass(frozen=True)
class BenchModel:
    """The model description the bench tests (and the gap effects) act on.

    parameters : public parameter names (``engine.params``), SI; missing names take defaults
    template_mm : element spheres (x, y, z, r) in mm of the nut clump (principal frame is
        computed; body x = long axis, y = width, z = thickness)
    size_sd : relative sd of each test nut's size scale (0: every nut the nominal one)
    shape_sd : relative sd of each nut's cross-section (y and z stretched by a common factor
        drawn per nut, lengths kept: the aspect spread of study section 1)
    model : contact sub-model names by slot (``engine.dem.materials.MODEL_CHOICES``)
    cohesion : cohesion energy density (J/m3) per pair "nut-nut" / "nut-steel" (used when
        ``model["cohesion"]`` is not "off")
    protocol : bench protocol settings (``DEFAULT_PROTOCOL`` keys)
    stacking : stacking-test settings (``engine.api.run_stacking_angle`` preset, overrides)
    kernel : a kernel inside each dropped and rolled nut (``KERNEL_DEFAULTS`` keys; off while
        ``gap_mm`` is 0; engine/dem/cavity.py)
    """

    parameters: Mapping[str, float] = field(default_factory=dict)
    template_mm: tuple[tuple[float, float, float, float], ...] = NUT_SPHERES_MM
    template_name: str = "nut"
    size_sd: float = 0.0
    shape_sd: float = 0.0
    model: Mapping[str, str] = field(default_factory=dict)
    cohesion: Mapping[str, float] = field(default_factory=dict)
    protocol: Mapping[str, float | str] = field(default_factory=dict)
    stacking: Mapping[str, Any] = field(default_factory=dict)
    kernel: Mapping[str, float] = field(default_factory=dict)

    def with_parameters(self, **changes: float) -> BenchModel:
        """A copy with some public parameters changed (names with '-' and '.': use a dict)."""
        return replace(self, parameters={**self.parameters, **changes})

    def updated(self, parameters: Mapping[str, float] | None = None, **fields_) -> BenchModel:
        new = replace(self, **fields_) if fields_ else self
        if parameters:
            new = replace(new, parameters={**new.parameters, **parameters})
        return new

    def resolved_parameters(self) -> dict[str, float]:
        return validate_parameters(dict(self.parameters))

    def proto(self, key: str):
        if key not in DEFAULT_PROTOCOL:
            raise ParameterError(f"protocol.{key}", "unknown protocol setting; known: "
                                 + ", ".join(DEFAULT_PROTOCOL))
        return self.protocol.get(key, DEFAULT_PROTOCOL[key])

    def template(self) -> ClumpTemplate:
        return _template(tuple(tuple(map(float, s)) for s in self.template_mm),
                         self.template_name)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["template_mm"] = [list(s) for s in self.template_mm]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> BenchModel:
        d = dict(d)
        if "template_mm" in d:
            d["template_mm"] = tuple(tuple(float(v) for v in s) for s in d["template_mm"])
        return cls(**d)  # type: ignore[arg-type]


DEFAULT_PROTOCOL: dict[str, float | str] = {
    "drop_height_m": 0.2,  # the hole is 200 mm above the plate (lowest point of the nut)
    "frame_rate": 800.0,  # high-speed camera, frames/s
    "velocity_window_s": 0.005,  # velocities from the 5 ms before / after contact
    # "lab": mean velocity over each window (what "the fall over the last 5 ms" gives);
    # "corrected": parabola with known g fitted in each window, evaluated at contact
    "drop_estimator": "lab",
    "tip_turn_deg": 20.0,  # rebound more than this off the vertical = tip impact, discarded
    "tilt_rate_deg_s": 2.0,  # how fast the plate is raised
    "tilt_start_deg": 0.0,
    "tilt_max_deg": 60.0,
    "slip_speed": 0.001,  # m/s: the motion the observer sees start
    "slip_confirm_m": 0.002,  # ... and confirms once the specimen has moved 2 mm
    "time_step_fraction": 0.2,
    "settle_time_s": 0.15,
    "bulk_diameter_mm": 80.0,
    "bulk_height_mm": 150.0,
}


KERNEL_DEFAULTS: dict[str, float] = {
    "gap_mm": 0.0,  # cavity radius minus kernel radius; 0 = no kernel
    "radius_mm": 6.0,  # a sphere inside the 7.5 mm central element
    "density": 1100.0,  # kg/m3, a moist kernel (about 1.0 g of the nut's 2.08 g)
    "restitution": 0.2,  # kernel on shell: a soft, wet kernel
    "friction": 0.5,
}
"""The kernel's assumed properties (the study measured none of them); the shell's density is
lowered so that shell + kernel keep the nut's measured mass."""
KERNEL_STEPS_PER_CONTACT = 30
"""The time step resolves the kernel's contact with its socket (stiff: R* = r R_c/(R_c - r))
in at least this many steps at 2 m/s, the drop test's impact speed."""


def kernel_settings(model: BenchModel) -> dict[str, float] | None:
    """The kernel's settings, or None when the model has none."""
    unknown = set(model.kernel) - set(KERNEL_DEFAULTS)
    if unknown:
        raise ParameterError("kernel", "unknown setting(s) " + ", ".join(sorted(unknown))
                             + "; known: " + ", ".join(KERNEL_DEFAULTS))
    k = {**KERNEL_DEFAULTS, **{key: float(v) for key, v in model.kernel.items()}}
    if k["gap_mm"] <= 0.0:
        return None
    if not (0 < k["radius_mm"] and k["radius_mm"] + k["gap_mm"] <= 7.5):
        raise ParameterError("kernel.gap_mm", "the cavity (radius + gap) must fit inside the "
                             "7.5 mm central element")
    if not (100.0 <= k["density"] <= 3000.0 and 0.01 <= k["restitution"] <= 1.0
            and 0.0 <= k["friction"] <= 2.0):
        raise ParameterError("kernel", "density [100, 3000] kg/m3, restitution [0.01, 1], "
                             "friction [0, 2]")
    return k


def _kernel_mass(k: Mapping[str, float]) -> float:
    return k["density"] * 4.0 / 3.0 * math.pi * (k["radius_mm"] * 1e-3) ** 3


@lru_cache(maxsize=64)
def _template(spheres: tuple, name: str) -> ClumpTemplate:
    return make_template(spheres, name=name, units="mm")


@lru_cache(maxsize=64)
def _group_template(spheres: tuple, name: str) -> ClumpTemplate:
    """Four nuts glued side by side (across their width), lying flat: the lab's specimen."""
    tpl = _template(spheres, name)
    width_mm = _extent(tpl, 1) * 1e3
    body = [(p[0] * 1e3, p[1] * 1e3, p[2] * 1e3, r * 1e3)
            for p, r in zip(tpl.sphere_pos, tpl.sphere_radius, strict=True)]
    rows = [(x, y + (k - 1.5) * width_mm, z, r) for k in range(4) for x, y, z, r in body]
    return make_template(rows, name=f"{name}-glued-4", units="mm", n_grid=300)


def _extent(tpl: ClumpTemplate, axis: int) -> float:
    """Full extent (m) of a template along a body axis."""
    p, r = tpl.sphere_pos[:, axis], tpl.sphere_radius
    return float(np.max(p + r) - np.min(p - r))


def _shape_scaled(tpl: ClumpTemplate, size: float, cross: float) -> ClumpTemplate:
    """A nut drawn from the spread: all lengths x size, the cross-section (y, z) x cross.

    Sphere radii follow the cross-section (they make the width and thickness); centres along
    x keep the length: x-positions are scaled so that the overall length is size x nominal.
    """
    if size == 1.0 and cross == 1.0:
        return tpl
    p = tpl.sphere_pos * 1e3
    r = tpl.sphere_radius * 1e3
    length = float(np.max(p[:, 0] + r) - np.min(p[:, 0] - r))
    r_new = r * cross
    half_old = (length / 2 - r)  # so that x_end + r_end = length / 2 for the end sphere
    sx = np.where(np.abs(p[:, 0]) > 1e-9,
                  (length / 2 - r_new) / np.where(np.abs(half_old) > 1e-9, half_old, 1.0), 1.0)
    sx = np.clip(sx, 0.0, None)
    rows = [(size * x * s, size * y * cross, size * z * cross, size * rr)
            for (x, y, z), s, rr in zip(p, sx, r_new, strict=True)]
    return make_template(rows, name=tpl.name + "-drawn", units="mm", n_grid=200)


def _draw_nut(model: BenchModel, rng: np.random.Generator) -> ClumpTemplate:
    tpl = model.template()
    size = 1.0 + model.size_sd * float(np.clip(rng.standard_normal(), -3, 3)) \
        if model.size_sd > 0 else 1.0
    cross = 1.0 + model.shape_sd * float(np.clip(rng.standard_normal(), -3, 3)) \
        if model.shape_sd > 0 else 1.0
    if size == 1.0 and cross == 1.0:
        return tpl
    # quantise the draw so that repeated draws reuse cached templates (0.1 % steps)
    return _shape_cached(tpl, round(size, 3), round(cross, 3))


_SHAPE_CACHE: dict[tuple[int, float, float], ClumpTemplate] = {}


def _shape_cached(tpl: ClumpTemplate, size: float, cross: float) -> ClumpTemplate:
    key = (id(tpl), size, cross)
    if key not in _SHAPE_CACHE:
        if len(_SHAPE_CACHE) > 512:
            _SHAPE_CACHE.clear()
        _SHAPE_CACHE[key] = _shape_scaled(tpl, size, cross)
    return _SHAPE_CACHE[key]


# ------------------------------------------------------------------------------ results


@dataclass
class BenchResult:
    """One observable of one virtual bench test under stated conditions.

    values : the kept replicates (n of them); mean and sd over them (sd with ddof 1)
    extra : test-specific figures (kept fraction, motion modes, ...)
    """

    observable: str
    conditions: dict[str, str | float]
    values: list[float]
    unit: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def mean(self) -> float:
        return float(np.mean(self.values)) if self.values else math.nan

    @property
    def sd(self) -> float:
        return float(np.std(self.values, ddof=1)) if len(self.values) > 1 else math.nan

    @property
    def key(self) -> str:
        return observation_key(self.observable, self.conditions)

    def to_dict(self) -> dict:
        return {"observable": self.observable, "conditions": dict(self.conditions),
                "mean": self.mean, "sd": self.sd, "n": self.n, "unit": self.unit,
                "values": list(self.values), "extra": self.extra}


def observation_key(observable: str, conditions: Mapping[str, object]) -> str:
    """'observable[k=v,...]': one name per observable and condition set (sorted keys)."""
    if not conditions:
        return observable
    inner = ",".join(f"{k}={conditions[k]}" for k in sorted(conditions))
    return f"{observable}[{inner}]"


# ------------------------------------------------------------------------------ scene parts


def _materials(model: BenchModel):
    p = model.resolved_parameters()
    nut = Material("nut", p["nut.density"], p["nut.poisson_ratio"], p["nut.shear_modulus"])
    steel = Material("steel", p["steel.density"], p["steel.poisson_ratio"],
                     p["steel.shear_modulus"])
    coh = model.cohesion

    def pair(name: str) -> PairProperties:
        return PairProperties(p[f"{name}.restitution"], p[f"{name}.static_friction"],
                              p[f"{name}.rolling_friction"], float(coh.get(name, 0.0)))

    nn, ns = pair("nut-nut"), pair("nut-steel")
    mats = [nut, steel]
    pairs = {("nut", "nut"): nn, ("nut", "steel"): ns, ("steel", "steel"): ns}
    k = kernel_settings(model)
    if k is not None:
        # "shell": a nut with a kernel inside, its density lowered so the pair keeps the
        # nut's mass; "kernel": the inner sphere, the nut's elastic properties
        rho = p["nut.density"] - _kernel_mass(k) / model.template().volume
        if rho < 0.1 * p["nut.density"]:
            raise ParameterError("kernel.density", "the kernel outweighs the nut")
        mats += [Material("shell", rho, nut.poisson_ratio, nut.shear_modulus),
                 Material("kernel", k["density"], nut.poisson_ratio, nut.shear_modulus)]
        inner = PairProperties(k["restitution"], k["friction"], 0.0)
        pairs.update({("shell", "nut"): nn, ("shell", "steel"): ns, ("shell", "shell"): nn,
                      ("kernel", "shell"): inner, ("kernel", "nut"): inner,
                      ("kernel", "steel"): inner, ("kernel", "kernel"): inner})
    return p, mats, pairs


def _simulation(model: BenchModel, r_min: float, gravity=(0.0, 0.0, -G),
                frame_period: float | None = None) -> Simulation:
    """A bench scene: nut and steel, the model's contact law, dt a fraction of the Rayleigh
    step of the smallest element (rounded down so that camera frames fall on steps)."""
    p, mats, pairs = _materials(model)
    fraction = check_time_step_fraction(float(model.proto("time_step_fraction")))
    dt = fraction * rayleigh_time_step(r_min, p["nut.density"], p["nut.shear_modulus"],
                                       p["nut.poisson_ratio"])
    k = kernel_settings(model)
    if k is not None:
        names = [m.name for m in mats]
        shell, kernel = names.index("shell"), names.index("kernel")
        e_star = float(build_pair_tables(mats, pairs).e_star[kernel, shell])
        r, rc = k["radius_mm"] * 1e-3, (k["radius_mm"] + k["gap_mm"]) * 1e-3
        m_k = _kernel_mass(k)
        m_s = mats[shell].density * model.template().volume
        t_c = hertz_contact_time(m_k * m_s / (m_k + m_s), r * rc / (rc - r), e_star, 2.0)
        dt = min(dt, t_c / KERNEL_STEPS_PER_CONTACT)
    if frame_period is not None:
        dt = frame_period / math.ceil(frame_period / dt)
    spec = ModelSpec.from_mapping(dict(model.model))
    return Simulation(mats, pairs, dt=dt, model=spec, gravity=gravity)


def _add_nut_plate(sim: Simulation, tpl: ClumpTemplate, half_x: float, half_y: float) -> float:
    """A plate of glued (fixed) nuts lying flat, long axes along x, rows staggered by half a
    length (brick pattern), on a steel plate at z = 0; returns the height of its top, m."""
    length, width = _extent(tpl, 0), _extent(tpl, 1)
    sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "steel")
    z = -float(np.min(tpl.sphere_pos[:, 2] - tpl.sphere_radius))  # lowest point on the steel
    ny = int(math.ceil(half_y / width))
    nx = int(math.ceil(half_x / length)) + 1
    for iy in range(-ny, ny + 1):
        shift = 0.5 * length * (iy % 2)
        for ix in range(-nx, nx + 1):
            sim.add_body(tpl, "nut", (ix * length + shift, iy * width, z), fixed=True)
    return z + float(np.max(tpl.sphere_pos[:, 2] + tpl.sphere_radius))


def _yaw(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _lowest_offset(tpl: ClumpTemplate, q: np.ndarray) -> float:
    """Height of the body's centre above its lowest point at orientation q, m."""
    world = tpl.sphere_pos @ quat_to_matrix(q).T
    return float(np.max(tpl.sphere_radius - world[:, 2]))


def _settle(sim: Simulation, body: int, time_s: float, speed: float = 1e-3) -> None:
    """Let a specimen come to rest (at least 30 ms, at most time_s... x 4)."""
    t0 = sim.time
    chunk = max(1, int(0.005 / sim.dt))
    while sim.time - t0 < 4 * time_s:
        sim.run(chunk)
        if sim.time - t0 > min(time_s, 0.03) and \
                np.linalg.norm(sim.b_vel[body]) < speed and \
                np.linalg.norm(sim.b_omega[body]) * sim.b_bound[body] < speed:
            break


# ------------------------------------------------------------------------------ drop test


def lab_drop_estimator_bias(e: float, v0: float, window_s: float = 0.005,
                            gap_in_s: float = 0.0, gap_out_s: float = 0.0) -> float:
    """What the lab estimator (mean velocity over the 5 ms windows) returns for true e.

    A window's mean velocity is the velocity at its middle: g (window/2 + gap) slower than at
    contact, where gap is the time between the contact and the window's nearest frame (0 to
    one frame period, independently before and after), so
    e_lab = (e v0 - c_out) / (v0 - c_in) with c = g (window/2 + gap).
    """
    c_in = G * (window_s / 2.0 + gap_in_s)
    c_out = G * (window_s / 2.0 + gap_out_s)
    return (e * v0 - c_out) / (v0 - c_in)


def _window_velocity(t: np.ndarray, z: np.ndarray, t_ref: float, estimator: str) -> float:
    if estimator == "lab":
        return float(np.polyfit(t, z, 1)[0])
    # z + g t^2 / 2 is linear in t with slope = velocity at t = 0: shift time to t_ref
    tt = t - t_ref
    return float(np.polyfit(tt, z + 0.5 * G * tt * tt, 1)[0])


def drop_test(model: BenchModel, plate: str = "steel", n: int = 20, seed: int = 0,
              max_attempts: int | None = None, height_m: float | None = None) -> BenchResult:
    """The restitution drop test: a nut falls from 200 mm onto a steel plate or a plate of
    glued nuts, filmed at 800 frames/s.

    Each drop: a uniformly random orientation, no spin, lowest point ``drop_height_m`` above the
    plate top (over the nut plate: at a uniformly random spot of the central nut's cell). The
    normal velocity before impact is the vertical COM velocity over the frames of the last 5 ms
    before the first contact, the rebound velocity over the frames of the first 5 ms after the
    impact ends; e = v_after / v_before. A drop is discarded as a tip impact, as the lab did
    when the direction of motion changed markedly, when the rebound direction (COM velocity in
    the after window) is more than ``tip_turn_deg`` off the vertical, when the nut does not
    rise, or when it strikes again within the after window. Drops are repeated until n are
    kept or ``max_attempts`` (default 10 n) were made; ``extra`` gives the kept fraction.
    ``height_m`` (a condition) replaces the protocol's 200 mm.
    """
    if plate not in ("steel", "nut"):
        raise ParameterError("plate", "allowed: steel, nut")
    conditions: dict[str, str | float] = {"plate": plate}
    if height_m is not None:
        if not 0.005 <= float(height_m) <= 2.0:
            raise ParameterError("height_m", "allowed range [0.005, 2] m")
        model = model.updated(protocol={**model.protocol, "drop_height_m": float(height_m)})
        conditions["height_m"] = float(height_m)
    estimator = str(model.proto("drop_estimator"))
    if estimator not in ("lab", "corrected"):
        raise ParameterError("protocol.drop_estimator", "allowed: lab, corrected")
    rng = np.random.default_rng(seed)
    values: list[float] = []
    turns: list[float] = []
    attempts = 0
    reasons = {"tip": 0, "no_rise": 0, "second_impact": 0, "no_impact": 0}
    limit = max_attempts or 10 * n
    while len(values) < n and attempts < limit:
        attempts += 1
        status, e, turn = _one_drop(model, plate, rng, estimator)
        if status != "kept":
            reasons[status] += 1
            continue
        values.append(e)
        turns.append(turn)
    return BenchResult(
        observable="drop.restitution", conditions=conditions, values=values,
        extra={"attempts": attempts, "kept_fraction": len(values) / max(attempts, 1),
               "discarded": reasons, "estimator": estimator,
               "mean_turn_deg": float(np.mean(turns)) if turns else math.nan},
    )


def _one_drop(model: BenchModel, plate: str, rng: np.random.Generator,
              estimator: str) -> tuple[str, float, float]:
    """One filmed drop: (status, e, rebound angle off vertical in deg)."""
    frame = 1.0 / float(model.proto("frame_rate"))
    window = float(model.proto("velocity_window_s"))
    n_window = int(round(window / frame))
    turn_max = math.radians(float(model.proto("tip_turn_deg")))
    height = float(model.proto("drop_height_m"))
    base_tpl = model.template()
    tpl = _draw_nut(model, rng)
    q = random_quaternions(rng, 1)[0]
    r_min = min(float(tpl.sphere_radius.min()), float(base_tpl.sphere_radius.min()))
    sim = _simulation(model, r_min, frame_period=frame)
    if plate == "steel":
        sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "steel")
        top, xy = 0.0, (0.0, 0.0)
    else:
        top = _add_nut_plate(sim, base_tpl, 0.04, 0.035)
        xy = (float(rng.uniform(-0.5, 0.5) * _extent(base_tpl, 0)),
              float(rng.uniform(-0.5, 0.5) * _extent(base_tpl, 1)))
    z0 = top + height + _lowest_offset(tpl, q)
    body = _add_nut(sim, model, tpl, (xy[0], xy[1], z0), q)
    # the nut's own momentum (shell and kernel): the kernel's rattle is internal, so only
    # the plate changes it; the camera films the shell
    parts = np.flatnonzero(sim.b_state[: sim.nb] != 0)
    parts = parts[parts >= body]
    masses = sim.b_mass[parts]

    def vz_nut() -> float:
        if parts.size == 1:
            return float(sim.b_vel[body, 2])
        return float(masses @ sim.b_vel[parts, 2] / masses.sum())

    steps_per_frame = int(round(frame / sim.dt))
    # free fall to a few frames above the plate in one go (nothing but gravity acts)
    t_fall = math.sqrt(2.0 * height / G)
    n_free = int(max(0.0, t_fall - 3 * frame - window) / frame)
    track: list[tuple[float, ...]] = []  # (t, x, y, z) per camera frame
    sim.run(n_free * steps_per_frame)
    track.append((sim.time, *map(float, sim.b_pos[body])))
    periods: list[list[float]] = []  # [start, end] of each contact period, s
    t_stop = sim.time + 6 * frame + 4 * window  # the impact comes within 3-4 frames
    while sim.time < t_stop:
        # step through one frame, watching for contact forces: in free flight leapfrog
        # changes v_z by exactly -g dt, anything else is a contact
        for _ in range(steps_per_frame):
            vz = vz_nut()
            sim.run(1)
            touching = abs(vz_nut() - (vz - G * sim.dt)) > 1e-7
            if touching and (not periods or periods[-1][1] >= 0):
                periods.append([sim.time - sim.dt, -1.0])
            elif not touching and periods and periods[-1][1] < 0:
                periods[-1][1] = sim.time - sim.dt
        track.append((sim.time, *map(float, sim.b_pos[body])))
        if periods and periods[0][1] >= 0 and sim.time - periods[0][1] > window + 2 * frame:
            break
    # contacts closer than one frame apart are one impact (the camera cannot part them)
    merged: list[list[float]] = []
    for a, b in periods:
        if merged and merged[-1][1] >= 0 and a - merged[-1][1] < frame:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    if not merged or merged[0][1] < 0:
        return "no_impact", math.nan, math.nan
    t_in, t_out = merged[0]
    if len(merged) > 1 and merged[1][0] - t_out < window:
        return "second_impact", math.nan, math.nan
    t, x, y, z = np.array(track).T
    before = np.flatnonzero(t <= t_in)[-(n_window + 1):]
    after = np.flatnonzero(t >= t_out)[: n_window + 1]
    if before.size < 2 or after.size < 2:
        return "no_impact", math.nan, math.nan
    v_in = -_window_velocity(t[before], z[before], t_in, estimator)
    v_out = _window_velocity(t[after], z[after], t_out, estimator)
    if v_out <= 0:
        return "no_rise", math.nan, math.nan
    vx = float(np.polyfit(t[after], x[after], 1)[0])
    vy = float(np.polyfit(t[after], y[after], 1)[0])
    turn = math.atan2(math.hypot(vx, vy), v_out)
    if turn > turn_max:
        return "tip", math.nan, math.nan
    return "kept", v_out / v_in, math.degrees(turn)


# ------------------------------------------------------------------------------ tilting plate


def _tilt_until_motion(sim: Simulation, body: int, model: BenchModel) -> tuple[float, dict]:
    """Raise the plate (turn gravity) at the protocol's rate until the specimen moves.

    Motion starts, as an observer sees it, at the last time the specimen's downhill speed rose
    through ``slip_speed`` before it had moved ``slip_confirm_m``; returns (tilt angle at that
    time in rad, details). nan when it has not moved by ``tilt_max_deg``.

    Cost: below the onset nothing moves, so the tilt first runs 8 times faster with a copy of
    the scene kept every 1 deg; once motion is seen, the copy from at least 2 deg before it is
    taken up and raised at the protocol's rate from there. The onset reported is always that
    of the protocol-rate tilt (a specimen at rest carries no memory of how fast it was tilted
    beyond its contacts' elastic state, which the copy keeps).
    """
    import copy

    rate = math.radians(float(model.proto("tilt_rate_deg_s")))
    theta0 = math.radians(float(model.proto("tilt_start_deg")))
    theta_max = math.radians(float(model.proto("tilt_max_deg")))
    snapshots: list[tuple[float, Simulation]] = [(theta0, copy.deepcopy(sim))]
    fast, _ = _ramp(sim, body, model, theta0, theta_max, 8.0 * rate, snapshots)
    if not math.isfinite(fast):
        return math.nan, {"moved": False}
    start = max((s for s in snapshots if s[0] <= fast - math.radians(2.0)),
                key=lambda s: s[0], default=snapshots[0])
    slow_sim = start[1]
    onset, info = _ramp(slow_sim, body, model, start[0], theta_max, rate, None)
    sim.__dict__.update(slow_sim.__dict__)  # the caller's scene ends as the protocol left it
    return onset, info


def _ramp(sim: Simulation, body: int, model: BenchModel, theta: float, theta_max: float,
          rate: float, snapshots: list | None) -> tuple[float, dict]:
    import copy

    v_slip = float(model.proto("slip_speed"))
    d_confirm = float(model.proto("slip_confirm_m"))
    # gravity turned every 2 ms (0.004 deg at 2 deg/s; each run call has a fixed cost)
    chunk = max(1, int(round(0.002 / sim.dt)))
    x0 = float(sim.b_pos[body, 0])
    q0 = sim.b_quat[body].copy()
    onset = math.nan
    was_slow = True
    next_snap = theta + math.radians(1.0)
    while theta < theta_max:
        sim.gravity[:] = (G * math.sin(theta), 0.0, -G * math.cos(theta))
        sim.run(chunk)
        theta += rate * chunk * sim.dt
        v = float(sim.b_vel[body, 0])
        if v > v_slip and was_slow:
            onset = theta
        was_slow = v <= v_slip
        moved = float(sim.b_pos[body, 0]) - x0
        if moved > d_confirm:
            break
        if snapshots is not None and theta >= next_snap and was_slow:
            snapshots.append((theta, copy.deepcopy(sim)))
            next_snap = theta + math.radians(1.0)
    else:
        return math.nan, {"moved": False}
    sim.refresh()
    dq = _quat_mul(sim.b_quat[body], q0 * np.array([1, -1, -1, -1]))  # q q0^-1
    rot = 2.0 * math.acos(min(1.0, abs(float(dq[0]))))
    half = 0.5 * _extent_body(sim, body)
    # rolled if the rotation accounts for most of the displacement (s = phi r)
    mode = "rolled" if rot * half > 0.5 * moved else "slid"
    return onset, {"moved": True, "mode": mode, "rotation_deg": math.degrees(rot),
                   "displacement_mm": moved * 1e3}


def _extent_body(sim: Simulation, body: int) -> float:
    sp, sr, _ = sim.sphere_state(np.array([body]))
    return float(np.max(sp[:, 2] + sr) - np.min(sp[:, 2] - sr))


def _add_nut(sim: Simulation, model: BenchModel, tpl: ClumpTemplate, pos, q) -> int:
    """One free test nut; with the model's kernel inside it (at the cavity's centre, the
    clump's centre of mass) when it has one."""
    k = kernel_settings(model)
    if k is None:
        return sim.add_body(tpl, "nut", pos, q)
    body = sim.add_body(tpl, "shell", pos, q)
    r = k["radius_mm"] * 1e-3
    sim.add_kernel(body, r, "kernel", r + k["gap_mm"] * 1e-3)
    return body


def _place_on_plate(sim: Simulation, tpl: ClumpTemplate, q: np.ndarray, top: float,
                    xy=(0.0, 0.0), drop: float = 0.0, model: BenchModel | None = None) -> int:
    """Put a specimen on the plate (just touching, or ``drop`` m above) and let it settle."""
    z = top + _lowest_offset(tpl, q) + drop
    if drop == 0.0:
        # start at the static Hertz overlap of the lowest sphere, so it rests at once
        z -= 1e-6
    if model is not None:  # a single nut: with the model's kernel, if any
        return _add_nut(sim, model, tpl, (xy[0], xy[1], z), q)
    return sim.add_body(tpl, "nut", (xy[0], xy[1], z), q)


LOAD_MAX = 50.0  # the heaviest weight on a slide group, x the group's own weight


def slide_test(model: BenchModel, plate: str = "steel", n: int = 5, seed: int = 0,
               load: float | None = None) -> BenchResult:
    """Static friction: four nuts glued side by side lying flat on a plate that is raised
    slowly until the group slides; the observable is tan(tilt at sliding).

    Replicates: the group is put down at a uniformly random heading (and, on the nut plate, a
    random spot, dropped 1 mm and settled in the plate's hollows before the tilt starts).
    ``load`` (a condition; the lab's test has none): a weight on the group, as a multiple of the
    group's own weight, modelled as the group made 1 + load times as dense (mass and inertia
    scaled, the centre of mass where it was). Coulomb friction does not depend on the load; an
    adhesive contact's share of the cap does (docs/gap.md, "Cohesion"), so the loaded slide
    tells cohesion from friction.
    """
    if plate not in ("steel", "nut"):
        raise ParameterError("plate", "allowed: steel, nut")
    conditions: dict[str, object] = {"plate": plate}
    factor = 1.0
    if load is not None:
        if not (math.isfinite(float(load)) and 0.0 <= float(load) <= LOAD_MAX):
            raise ParameterError("load", f"allowed range [0, {LOAD_MAX:g}] x the group's weight")
        factor = 1.0 + float(load)
        conditions["load"] = float(load)
    rng = np.random.default_rng(seed)
    base = model.template()
    values, modes = [], []
    for _ in range(n):
        nut = _draw_nut(model, rng)
        spheres = tuple((float(p[0] * 1e3), float(p[1] * 1e3), float(p[2] * 1e3),
                         float(r * 1e3)) for p, r in zip(nut.sphere_pos, nut.sphere_radius,
                                                         strict=True))
        group = _group_template(spheres, model.template_name)
        sim = _simulation(model, min(float(group.sphere_radius.min()),
                                     float(base.sphere_radius.min())))
        q = _yaw(float(rng.uniform(0.0, math.pi)))
        if plate == "steel":
            sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "steel")
            body = _place_on_plate(sim, group, q, 0.0)
        else:
            top = _add_nut_plate(sim, base, 0.06, 0.05)
            xy = tuple(rng.uniform(-0.5, 0.5, 2) * (_extent(base, 0), _extent(base, 1)))
            body = _place_on_plate(sim, group, q, top, xy, drop=0.001)
        if factor != 1.0:  # before its first step, so its inverse inertia follows
            sim.b_mass[body] *= factor
            sim.b_invmass[body] /= factor
            sim.b_inertia[body] *= factor
        _settle(sim, body, float(model.proto("settle_time_s")))
        angle, info = _tilt_until_motion(sim, body, model)
        if math.isfinite(angle):
            values.append(math.tan(angle))
            modes.append(info["mode"])
    return BenchResult(observable="slide.tan_tilt", conditions=conditions, values=values,
                       extra={"modes": modes, "attempts": n})


ROLL_LAID = ("thickness", "width", "length")  # on its side, on its edge, stood on its end


def roll_test(model: BenchModel, plate: str = "steel", n: int = 5, seed: int = 0,
              laid: str = "thickness") -> BenchResult:
    """The lab's "dynamic friction": one nut laid on the tilting plate with its long axis across
    the slope, resting on its flat side (``laid="thickness"``: thickness vertical, it rolls
    over its thickness) or on its edge (``"width"``); or stood on one end, long axis along the
    plate's normal (``"length"``: a test the lab did not make); the plate is raised until the
    nut moves; the observable is tan(tilt at the start of motion), with the mode (rolled or
    slid; a standing nut that tips over reads "rolled").

    Laid on its side the nut rests on its waist sphere, which sits on the centre of mass, so
    every rolling lever reads the same tan = mu_r there. Stood on its end it rests on the tip
    sphere, whose contact lies the clump's half length from the centre of mass: it tips when
    tan(tilt) > mu_r L / (half length), with L the rolling model's lever (docs/gap.md,
    "A nut stood on its end"), so this test reads the lever arm itself.

    Replicates: heading misaligned uniformly within +-5 deg of across-the-slope (a hand-laid
    nut; a standing nut's heading uniform over a half turn), and on the nut plate a random
    spot, dropped 1 mm and settled first.
    """
    if plate not in ("steel", "nut"):
        raise ParameterError("plate", "allowed: steel, nut")
    if laid not in ROLL_LAID:
        raise ParameterError("laid", "allowed: " + ", ".join(ROLL_LAID))
    rng = np.random.default_rng(seed)
    base = model.template()
    values, modes = [], []
    # long axis (body x) across the slope = along y: yaw 90 deg; on its edge: roll 90 deg first;
    # stood on its end: body x turned onto the plate's normal (a quarter turn about y)
    q_base = _yaw(math.pi / 2)
    if laid == "width":
        q_base = _quat_mul(q_base, np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0]))
    elif laid == "length":
        q_base = np.array([math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4), 0.0])
    for _ in range(n):
        nut = _draw_nut(model, rng)
        sim = _simulation(model, min(float(nut.sphere_radius.min()),
                                     float(base.sphere_radius.min())))
        if laid == "length":
            q = _quat_mul(_yaw(float(rng.uniform(0.0, math.pi))), q_base)
        else:
            q = _quat_mul(_yaw(math.radians(float(rng.uniform(-5.0, 5.0)))), q_base)
        if plate == "steel":
            sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "steel")
            body = _place_on_plate(sim, nut, q, 0.0, model=model)
        else:
            top = _add_nut_plate(sim, base, 0.04, 0.035)
            xy = tuple(rng.uniform(-0.5, 0.5, 2) * (_extent(base, 0), _extent(base, 1)))
            body = _place_on_plate(sim, nut, q, top, xy, drop=0.001, model=model)
        _settle(sim, body, float(model.proto("settle_time_s")))
        angle, info = _tilt_until_motion(sim, body, model)
        if math.isfinite(angle):
            values.append(math.tan(angle))
            modes.append(info["mode"])
    return BenchResult(observable="roll.tan_tilt", conditions={"plate": plate, "laid": laid},
                       values=values, extra={"modes": modes, "attempts": n})


def rolling_onset_tan(mu_r: float, lever: float, radius: float) -> float:
    """tan(tilt) at which a sphere at rest on an incline starts to roll under type A rolling
    resistance with the limiter (docs/engine.md).

    At rest (no slip, no acceleration) the contact's friction force balances the downhill
    weight, F = m g sin(theta), and its moment about the centre, F R, must be held by the
    rolling moment, at most mu_r N L with N = m g cos(theta). Rolling starts when
    m g sin(theta) R > mu_r m g cos(theta) L, i.e. tan(theta) > mu_r L / R (sliding first if
    that exceeds mu_s). For a sphere on a plate L = R for every lever choice, so tan = mu_r.
    The same balance holds for any body whose contact lies ``radius`` straight below its
    centre of mass: a nut stood on its end (``radius`` its half length, L = the half length
    under the centre-of-mass lever and the tip sphere's radius under the element lever).
    """
    return mu_r * lever / radius


# ------------------------------------------------------------------------------ bulk density


def bulk_density_test(model: BenchModel, n: int = 1, seed: int = 0) -> BenchResult:
    """Bulk density of the filled cylinder: nuts poured from a factory above an open steel
    tube (``bulk_diameter_mm`` x ``bulk_height_mm``) on a steel plate until it overflows, left
    to rest, struck off level with the rim (the nuts whose centre lies above the rim are taken
    away) and weighed; the observable is the mass inside / the tube's volume, kg/m3.

    The factory pours like the stacking test's (uniformly random orientations, 0.5 m/s down,
    size scale ~ N(1, size_sd), batches every 0.05 s); it generates an estimated 1.15 times the
    tube's capacity at a 0.45 solid fraction.
    """
    p = model.resolved_parameters()
    values, counts = [], []
    tpl = model.template()
    rc = float(model.proto("bulk_diameter_mm")) / 2000.0
    hc = float(model.proto("bulk_height_mm")) / 1000.0
    for k in range(n):
        rng = np.random.default_rng([seed, k])
        factory = Factory(tpl, "nut", CylinderRegion(0.0, 0.0, rc - 0.001, hc + 0.01,
                                                     hc + 0.07), velocity=(0.0, 0.0, -0.5),
                          size_sd=model.size_sd)
        sim = _simulation(model, float(tpl.sphere_radius.min()) * factory.min_scale())
        sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "steel", extent=4 * rc)
        sim.add_cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), rc, hc, "steel")
        capacity = 0.45 * math.pi * rc * rc * hc / tpl.volume
        target = int(math.ceil(1.15 * capacity))
        generated = 0
        next_batch = 0.0
        chunk = max(1, int(0.005 / sim.dt))
        t_cap = 3.0 + target / 100.0
        while sim.time < t_cap:
            if generated < target and sim.time >= next_batch:
                generated += len(factory.insert(sim, min(10, target - generated), rng))
                next_batch += 0.05
            sim.run(chunk)
            act = sim.active()
            fell = act[sim.b_pos[act, 2] < -0.05]
            sim.remove_bodies(fell)
            if generated >= target and sim.time > next_batch + 0.3:
                et, er = sim.kinetic_energy()
                free = sim.free()
                m = float(sim.b_mass[free].sum())
                if m > 0 and math.sqrt(2 * (et + er) / m) < 0.01:
                    break
        act = sim.active()
        inside = act[(np.hypot(sim.b_pos[act, 0], sim.b_pos[act, 1]) < rc)
                     & (sim.b_pos[act, 2] < hc) & (sim.b_pos[act, 2] > 0.0)]
        mass = float(sim.b_mass[inside].sum())
        values.append(mass / (math.pi * rc * rc * hc))
        counts.append(int(inside.size))
    return BenchResult(observable="bulk.density", conditions={
        "diameter_mm": float(model.proto("bulk_diameter_mm")),
        "height_mm": float(model.proto("bulk_height_mm"))}, values=values, unit="kg/m3",
        extra={"n_inside": counts, "particle_density": p["nut.density"]})


BENCH_TESTS = {
    "drop.restitution": drop_test,
    "slide.tan_tilt": slide_test,
    "roll.tan_tilt": roll_test,
    "bulk.density": bulk_density_test,
}


def run_observable(model: BenchModel, observable: str, conditions: Mapping[str, Any],
                   n: int, seed: int) -> BenchResult:
    """Run the bench test behind one observable key (``BENCH_TESTS``) under its conditions."""
    if observable in STACKING_MEASURES:
        return stacking_observable(model, n=n, seed=seed, observable=observable,
                                   **dict(conditions))
    if observable not in BENCH_TESTS:
        raise ParameterError("observable", "unknown; known: "
                             + ", ".join([*BENCH_TESTS, *STACKING_MEASURES]))
    return BENCH_TESTS[observable](model, n=n, seed=seed, **dict(conditions))  # type: ignore


def stacking_overrides(model: BenchModel, preset: str = "quick",
                       **conditions: Any) -> dict[str, Any]:
    """The stacking settings that carry the model into the stacking scene on ``preset``: its
    stacking overrides, the conditions, increments to the preset's own values
    (``model.stacking["added"]``, e.g. a faster lift), the size spread, a clump other than the
    study's (as JSON rows) and the cohesion energy densities. What the scene cannot take (the
    cross-section spread, a kernel in the shell) stays with the bench tests."""
    from engine.scenes.presets import resolve_settings

    overrides = dict(model.stacking.get("overrides", {}) or {})
    overrides.update(conditions)
    added = dict(model.stacking.get("added", {}) or {})
    if added:
        base = resolve_settings(preset, overrides)
        for key, step in added.items():
            overrides[key] = getattr(base, key) + step
    if model.size_sd > 0:
        overrides.setdefault("size_sd", model.size_sd)
    rows = tuple(tuple(map(float, s)) for s in model.template_mm)
    if rows != tuple(tuple(map(float, s)) for s in NUT_SPHERES_MM):
        overrides.setdefault("template", json.dumps([list(r) for r in rows]))
    if model.model.get("cohesion", "off") != "off":
        for pair in ("nut-nut", "nut-steel"):
            key = "cohesion_" + pair.replace("-", "_")
            overrides.setdefault(key, float(model.cohesion.get(pair, 0.0)))
    return overrides


STACKING_MEASURES = {"stacking.angle": ("angle_deg", 1.0, "deg"),
                     "stacking.height": ("pile_height_mm", 1.0, "mm"),
                     "stacking.base_diameter": ("pile_base_radius_mm", 2.0, "mm")}
"""What one stacking run gives a diagnosis, from the same side view (result field, factor,
unit): the flank angle, the height of the pile's top above the plate, and the pile's width
at the plate (twice the base radius: the 98th percentile of the bottom layer's reach from the
axis, so a stray nut does not set it)."""


def stacking_measures(model: BenchModel, seed: int = 0, preset: str = "quick",
                      **conditions: Any) -> dict[str, Any]:
    """One stacking run (engine.api.run_stacking_angle) under the model's parameters, contact
    law, clump, size spread, cohesion and stacking settings (``stacking_overrides``): every
    observable of ``STACKING_MEASURES`` from it, and its pile profile under ``"profile"``
    (``r_mm``, ``h_mm``: the surface height over the radius, mean of 8 sectors)."""
    from engine.api import run_stacking_angle

    overrides = stacking_overrides(model, preset, **conditions)
    r = run_stacking_angle(dict(model.parameters), preset=preset, seed=seed,
                           model=dict(model.model) or None, overrides=overrides or None)
    out: dict[str, Any] = {name: float(getattr(r, field)) * factor
                           for name, (field, factor, _) in STACKING_MEASURES.items()}
    out["profile"] = {"r_mm": list(r.profile.r_mm), "h_mm": list(r.profile.h_mm)}
    return out


PROFILE_STEP_MM = 2.5


def mean_profile(profiles: Sequence[Mapping[str, Sequence[float]]]) -> dict[str, list[float]]:
    """The mean of several runs' pile profiles on one radial grid (every 2.5 mm from the axis
    to the farthest toe): each run's h(r) interpolated, the plate (h = 0) beyond its toe."""
    reach = max((p["r_mm"][-1] for p in profiles if p["r_mm"]), default=0.0)
    grid = np.arange(0.0, reach + PROFILE_STEP_MM, PROFILE_STEP_MM)
    hs = [np.interp(grid, p["r_mm"], p["h_mm"], right=0.0) for p in profiles if p["r_mm"]]
    h = np.mean(hs, axis=0) if hs else np.zeros_like(grid)
    return {"r_mm": [float(x) for x in grid], "h_mm": [float(x) for x in h], "n": len(hs)}


def stacking_observable(model: BenchModel, n: int = 3, seed: int = 0,
                        preset: str = "quick", observable: str = "stacking.angle",
                        **conditions: Any) -> BenchResult:
    """One observable of ``STACKING_MEASURES`` (the angle by default) over n seeds
    (``stacking_measures``)."""
    values = [stacking_measures(model, seed + k, preset, **conditions)[observable]
              for k in range(n)]
    return BenchResult(observable=observable, conditions={"preset": preset, **{
        k: v for k, v in conditions.items()}}, values=values,
        unit=STACKING_MEASURES[observable][2])


def seeded(seed: int, *names: object) -> int:
    """A reproducible sub-seed for a named sub-task."""
    h = np.random.SeedSequence([seed, *[zlib.crc32(str(s).encode()) for s in names]])
    return int(h.generate_state(1)[0])


def unit_vector(v: Sequence[float]) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    return a / np.linalg.norm(a)

"""Every contact sub-model variant against a physical expectation, and the id table's ties.

``VARIANT_TESTS`` names, for each (slot, variant) of ``MODEL_TABLE``, the test that checks it
(here or in another engine test file); a test fails when a variant has none.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from engine.dem import materials
from engine.dem.materials import (
    MODEL_CHOICES,
    MODEL_DEFAULTS,
    MODEL_TABLE,
    Material,
    ModelSpec,
    PairProperties,
)
from engine.dem.simulation import Simulation, rayleigh_time_step
from engine.dem.state import Model, model_record
from engine.dem.templates import NUT_SPHERES_MM, make_template, sphere_template

G = 9.81
NUT = Material("nut", 875.4, 0.3, 7.5e6)
STEEL = Material("steel", 7850.0, 0.3, 7.0e10)
DT_4MM = 0.2 * rayleigh_time_step(0.004, NUT.density, NUT.shear_modulus, NUT.poisson_ratio)

TESTS = Path(__file__).resolve().parent
VARIANT_TESTS = {
    ("normal", "hertz"): "test_engine_contact.py::test_realised_restitution_equals_input",
    ("normal", "hertz_clipped"): "test_hertz_clipped_has_no_tensile_force",
    ("tangential", "mindlin"): "test_engine_motion.py::"
                               "test_glued_group_slides_above_friction_angle_with_coulomb_acceleration",
    ("tangential", "off"): "test_tangential_off_slides_as_frictionless",
    ("coulomb", "total"): "test_engine_motion.py::test_glued_group_stays_below_friction_angle",
    ("coulomb", "spring"): "test_coulomb_spring_holds_below_and_slides_above_friction_angle",
    ("rolling", "type_a"): "test_engine_motion.py::"
                           "test_type_a_rolling_sphere_stops_at_analytic_distance",
    ("rolling", "relative"): "test_relative_rolling_sphere_stops_at_analytic_distance",
    ("rolling", "epsd"): "test_epsd_holds_a_sphere_below_its_limit_and_rolls_it_above",
    ("rolling", "off"): "test_rolling_off_keeps_a_sphere_rolling",
    ("rolling_lever", "com"): "test_type_a_lever_of_a_two_sphere_clump",
    ("rolling_lever", "element"): "test_type_a_lever_of_a_two_sphere_clump",
    ("rolling_lever", "reduced"): "test_type_a_lever_of_a_two_sphere_clump",
    ("cohesion", "off"): "test_sjkr_resting_sphere_sinks_to_the_cohesive_equilibrium",
    ("cohesion", "sjkr"): "test_sjkr_resting_sphere_sinks_to_the_cohesive_equilibrium",
    ("cohesion", "sjkr_net"): "test_sjkr_attraction_raises_the_friction_cap_and_sjkr_net_not",
    ("rolling_limit", "step"): "test_engine_motion.py::"
                               "test_raw_type_a_chatters_at_rest_and_the_limiter_removes_it",
    ("rolling_limit", "none"): "test_engine_motion.py::"
                               "test_raw_type_a_chatters_at_rest_and_the_limiter_removes_it",
    ("rolling_limit", "implicit"): "test_implicit_type_a_holds_a_sphere_where_the_explicit_"
                                   "steps_creep",
}


def _sim(pair: PairProperties, gravity, dt: float, model=None) -> Simulation:
    pairs = {("nut", "nut"): pair, ("nut", "steel"): pair, ("steel", "steel"): pair}
    return Simulation([NUT, STEEL], pairs, dt=dt, model=model, gravity=gravity)


def _tilted(angle_deg: float):
    """Gravity of a plate tilted by angle about y, in the plate's frame (down-slope = +x)."""
    a = math.radians(angle_deg)
    return (G * math.sin(a), 0.0, -G * math.cos(a))


def _e_star(a: Material, b: Material) -> float:
    return 1.0 / ((1 - a.poisson_ratio**2) / a.youngs_modulus
                  + (1 - b.poisson_ratio**2) / b.youngs_modulus)


# ----------------------------------------------------------------------------- the id table


def test_every_variant_has_its_id_constant_and_nothing_else_does():
    expected = {f"{slot.upper()}_{name.upper()}": k
                for slot, variants in MODEL_TABLE.items() for k, (name, _) in enumerate(variants)}
    prefixes = tuple(f"{slot.upper()}_" for slot in MODEL_TABLE)
    found = {name: getattr(materials, name) for name in dir(materials)
             if name.startswith(prefixes) and name.isupper()}
    assert found == expected
    for slot, variants in MODEL_TABLE.items():
        assert MODEL_CHOICES[slot] == tuple(name for name, _ in variants)
        assert all(doc for _, doc in variants)  # every variant says what it does


def test_spec_ids_and_the_kernel_record_follow_the_table():
    assert Model._fields[:-1] == tuple(MODEL_TABLE)
    default = ModelSpec()
    assert all(getattr(default, slot) == MODEL_DEFAULTS[slot] for slot in MODEL_TABLE)
    assert all(MODEL_DEFAULTS[slot] in MODEL_CHOICES[slot] for slot in MODEL_TABLE)
    for slot, names in MODEL_CHOICES.items():
        for k, name in enumerate(names):
            spec = ModelSpec.from_mapping({slot: name})
            rec = model_record(spec)
            assert getattr(rec, slot) == k == materials.model_id(slot, name)
            assert list(spec.ids()) == list(rec[:-1])


def test_model_ids_are_compared_in_contact_py_only():
    # the dispatch lives in one place: no other kernel module reads a model slot
    slot_read = re.compile(r"\bmodel\.(" + "|".join(MODEL_TABLE) + r")\b")
    engine_dem = TESTS.parent / "engine" / "dem"
    readers = {p.name for p in engine_dem.glob("*.py") if slot_read.search(p.read_text())}
    assert readers == {"contact.py"}


def test_every_variant_has_a_physical_test():
    assert set(VARIANT_TESTS) == {(s, n) for s, names in MODEL_CHOICES.items() for n in names}
    here = Path(__file__).read_text()
    for ref in VARIANT_TESTS.values():
        file, _, name = ref.rpartition("::") if "::" in ref else ("", "", ref)
        text = (TESTS / file).read_text() if file else here
        assert f"def {name}(" in text, ref


# ----------------------------------------------------------------------------- normal


def test_hertz_clipped_has_no_tensile_force():
    # a damped impact on a plate: "hertz" keeps a tensile tail at the end of the contact (the
    # damping term outweighs the vanishing spring), "hertz_clipped" never pulls
    radius, v = 0.005, 0.5
    pair = PairProperties(restitution=0.3, static_friction=0.0, rolling_friction=0.0)
    least = {}
    for normal in ("hertz", "hertz_clipped"):
        sim = _sim(pair, (0.0, 0.0, 0.0), DT_4MM / 10, model={"normal": normal,
                                                               "rolling": "off"})
        sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
        sim.add_body(sphere_template(radius), "nut", (0, 0, radius + 1e-7), velocity=(0, 0, -v))
        fz = []
        while sim.b_pos[0, 2] < radius + 1e-6 and sim.steps < 20000:
            sim.run(1)
            fz.append(float(sim.b_force[0, 2]))
        least[normal] = min(fz)
    assert least["hertz"] < 0.0
    assert least["hertz_clipped"] == 0.0


# ----------------------------------------------------------------------------- tangential


def _glued_group():
    """Four nuts glued side by side (the lab's static-friction specimen), flat in x-y."""
    spheres = [(x, y, 0.0, r) for y in (-22.5, -7.5, 7.5, 22.5) for x, _, _, r in NUT_SPHERES_MM]
    return make_template(spheres, name="four-nuts")


def _incline_slope(angle_deg: float, mu: float, model: dict, t_end: float = 0.4,
                   tpl=None, cohesion: float = 0.0):
    """The glued group (or ``tpl``) on a plate tilted by angle: (x drift over the second half,
    fitted down-slope acceleration after the 0.1 s landing transient)."""
    tpl = _glued_group() if tpl is None else tpl
    pair = PairProperties(restitution=0.3, static_friction=mu, rolling_friction=0.3,
                          cohesion_energy_density=cohesion)
    sim = _sim(pair, _tilted(angle_deg), DT_4MM, model=model)
    sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
    sim.add_body(tpl, "nut", (0.0, 0.0, float(tpl.sphere_radius.max()) - 2e-6))
    t, x, v = [], [], []
    while sim.time < t_end:
        sim.run(50)
        t.append(sim.time)
        x.append(sim.b_pos[0, 0])
        v.append(sim.b_vel[0, 0])
    t, x, v = map(np.array, (t, x, v))
    window = t > 0.1
    return x[-1] - x[len(x) // 2], np.polyfit(t[window], v[window], 1)[0]


def test_tangential_off_slides_as_frictionless():
    # no tangential force at all: down-slope a = g sin(theta) even at mu_s = 0.5 and 10 deg,
    # far below the friction angle (26.6 deg). Nothing else acts along x, so the fit is exact
    # to rounding; 1e-6 leaves room for the least-squares fit only.
    angle = 10.0
    _, slope = _incline_slope(angle, 0.5, {"tangential": "off", "rolling": "off"})
    assert slope == pytest.approx(G * math.sin(math.radians(angle)), rel=1e-6)


def test_coulomb_spring_holds_below_and_slides_above_friction_angle():
    # LIGGGHTS' cap (spring part only) keeps Coulomb's law: at rest below atan(mu) = 26.57 deg,
    # above it a = g (sin - mu cos). While sliding the spring carries exactly mu F_n and no
    # damping is added, so the fit matches to rounding (measured 3e-13); 1e-3 for the fit
    mu = 0.5
    drift, _ = _incline_slope(25.0, mu, {"coulomb": "spring"}, t_end=0.5)
    assert abs(drift) < 2e-6  # the elastic tangential spring deforms by micrometres only
    angle = 29.0
    _, slope = _incline_slope(angle, mu, {"coulomb": "spring"})
    a = math.radians(angle)
    assert slope == pytest.approx(G * (math.sin(a) - mu * math.cos(a)), rel=1e-3)


# ----------------------------------------------------------------------------- cohesion


def _cohesive_overlap(hertz: float, k_coh: float, radius: float, load: float) -> float:
    """The overlap d where hertz d^1.5 - k pi R d = load (sJKR at rest; the one root > 0:
    the left side is -load at d = 0 and rises past it within 1 mm)."""
    from scipy.optimize import brentq

    return float(brentq(lambda d: hertz * d**1.5 - k_coh * math.pi * radius * d - load,
                        0.0, 1e-3, xtol=1e-15, rtol=1e-12))


def test_sjkr_resting_sphere_sinks_to_the_cohesive_equilibrium():
    # at rest on a plate: 4/3 E* sqrt(R) d^1.5 - k pi R d = m g (sJKR), against m g alone
    # without cohesion. Heavy damping (e = 0.1) settles it in a few normal oscillations; the
    # static balance is exact in the model, so 1e-4 covers the residual oscillation only.
    radius, k = 0.005, 2e5
    tpl = sphere_template(radius)
    m = tpl.mass(NUT.density)
    e_star = _e_star(NUT, STEEL)
    hertz = 4.0 / 3.0 * e_star * math.sqrt(radius)

    def equilibrium(k_coh: float) -> float:
        return _cohesive_overlap(hertz, k_coh, radius, m * G)

    sunk = {}
    for cohesion in ("off", "sjkr"):
        pair = PairProperties(restitution=0.1, static_friction=0.5, rolling_friction=0.0,
                              cohesion_energy_density=k)
        sim = _sim(pair, (0.0, 0.0, -G), DT_4MM, model={"cohesion": cohesion,
                                                         "rolling": "off"})
        sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
        sim.add_body(tpl, "nut", (0.0, 0.0, radius - equilibrium(0.0)))
        sim.run(round(0.05 / sim.dt))
        sunk[cohesion] = radius - sim.b_pos[0, 2]
    assert sunk["off"] == pytest.approx(equilibrium(0.0), rel=1e-4)
    assert sunk["sjkr"] == pytest.approx(equilibrium(k), rel=1e-4)
    assert sunk["sjkr"] > 1.5 * sunk["off"]  # the test is not blind to cohesion


def test_sjkr_attraction_raises_the_friction_cap_and_sjkr_net_not():
    # Four 5 mm spheres glued in a square on a tilted plate, cohesion k on each contact. At rest
    # each contact's Hertz force carries its share of the weight plus the attraction
    # F_c = k pi R d. With sjkr the Coulomb cap sees the Hertz force (LIGGGHTS' default), so the
    # group holds up to tan = mu (1 + 4 F_c / (m g cos)) and slides with
    # a = g sin - mu (g cos + 4 F_c / m); with sjkr_net the cap sees the net force, which is
    # the weight's share, and Coulomb's tan = mu holds as without cohesion.
    radius, k, mu = 0.005, 3.0e4, 0.5
    tpl = make_template([(x, y, 0.0, 5.0) for x in (-8.0, 8.0) for y in (-8.0, 8.0)],
                        name="four-spheres")
    m = tpl.mass(NUT.density)
    hertz = 4.0 / 3.0 * _e_star(NUT, STEEL) * math.sqrt(radius)

    def attraction(angle_deg: float) -> float:
        load = m * G * math.cos(math.radians(angle_deg)) / 4.0
        return k * math.pi * radius * _cohesive_overlap(hertz, k, radius, load)

    boost = 4.0 * attraction(26.6) / (m * G * math.cos(math.radians(26.6)))
    assert 0.1 < boost < 0.3  # the attraction is a sizeable part of the load
    off = {"rolling": "off"}
    held = math.degrees(math.atan(mu * (1.0 + 0.5 * boost)))
    drift, _ = _incline_slope(held, mu, {**off, "cohesion": "sjkr"}, 0.5, tpl, k)
    assert abs(drift) < 2e-6  # held: the tangential spring deforms by micrometres only
    _, slope = _incline_slope(held, mu, {**off, "cohesion": "sjkr_net"}, 0.4, tpl, k)
    a = math.radians(held)
    assert slope == pytest.approx(G * (math.sin(a) - mu * math.cos(a)), rel=1e-3)
    steep = math.degrees(math.atan(mu * (1.0 + 1.6 * boost)))
    _, slope = _incline_slope(steep, mu, {**off, "cohesion": "sjkr"}, 0.4, tpl, k)
    a = math.radians(steep)
    cap_gain = mu * 4.0 * attraction(steep) / m
    # the unequal loads of the front and back contacts change the summed attraction at second
    # order (about 0.3 %); 3 % of the gain covers it and the fit
    assert abs(slope - G * (math.sin(a) - mu * math.cos(a)) + cap_gain) < 0.03 * cap_gain


# ----------------------------------------------------------------------------- rolling


def _rolling_sphere(model: dict, mu_r: float, v0: float, radius: float = 0.005):
    """A sphere set rolling without slip on a plate at the static Hertz overlap."""
    pair = PairProperties(restitution=0.5, static_friction=0.5, rolling_friction=mu_r)
    dt = 0.2 * rayleigh_time_step(radius, NUT.density, NUT.shear_modulus, NUT.poisson_ratio)
    sim = _sim(pair, (0.0, 0.0, -G), dt, model=model)
    sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
    tpl = sphere_template(radius)
    overlap = (tpl.mass(NUT.density) * G / (4.0 / 3.0 * _e_star(NUT, STEEL)
                                            * math.sqrt(radius))) ** (2.0 / 3.0)
    sim.add_body(tpl, "nut", (0.0, 0.0, radius - overlap), velocity=(v0, 0.0, 0.0),
                 angular_velocity=(0.0, v0 / radius, 0.0))
    return sim


def test_relative_rolling_sphere_stops_at_analytic_distance():
    # against a still plate the relative angular velocity is the sphere's own, the lever R* =
    # R: a constant torque mu_r m g R decelerates the rolling sphere at 5/7 mu_r g, so it stops
    # after 0.7 v0^2 / (mu_r g). 1 %: the start transient on the plate (measured 0.03 %)
    mu_r, v0 = 0.1, 0.3
    sim = _rolling_sphere({"rolling": "relative"}, mu_r, v0)
    t_stop = v0 / (5.0 / 7.0 * mu_r * G)
    sim.run(round(0.5 * t_stop / sim.dt))
    # half way: v0 / 2 (the deceleration is constant)
    assert sim.b_vel[0, 0] == pytest.approx(0.5 * v0, rel=0.01)
    while sim.time < 1.5 * t_stop:
        sim.run(100)
    assert abs(sim.b_vel[0, 0]) < 1e-4  # stopped, and the per-contact limiter keeps it still
    assert sim.b_pos[0, 0] == pytest.approx(0.7 * v0**2 / (mu_r * G), rel=0.01)


def test_rolling_off_keeps_a_sphere_rolling():
    # no rolling resistance: a sphere rolling without slip keeps its speed (nothing at the
    # contact opposes pure rolling); 1e-3 allows the start transient's micro-slip
    v0 = 0.3
    sim = _rolling_sphere({"rolling": "off"}, 0.1, v0)
    sim.run(round(0.2 / sim.dt))
    assert sim.b_vel[0, 0] == pytest.approx(v0, rel=1e-3)


def _incline_sphere(angle_deg: float, mu_r: float, t_end: float, model=None):
    radius = 0.005
    pair = PairProperties(restitution=0.5, static_friction=1.0, rolling_friction=mu_r)
    dt = 0.2 * rayleigh_time_step(radius, NUT.density, NUT.shear_modulus, NUT.poisson_ratio)
    a = math.radians(angle_deg)
    sim = _sim(pair, _tilted(angle_deg), dt, model=model or {"rolling": "epsd"})
    sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
    tpl = sphere_template(radius)
    overlap = (tpl.mass(NUT.density) * G * math.cos(a)
               / (4.0 / 3.0 * _e_star(NUT, STEEL) * math.sqrt(radius))) ** (2.0 / 3.0)
    sim.add_body(tpl, "nut", (0.0, 0.0, radius - overlap))
    t, x, v = [], [], []
    while sim.time < t_end:
        sim.run(50)
        t.append(sim.time)
        x.append(sim.b_pos[0, 0])
        v.append(sim.b_vel[0, 0])
    return np.array(t), np.array(x), np.array(v)


def test_epsd_holds_a_sphere_below_its_limit_and_rolls_it_above():
    # type C's moment is capped at mu_r |F_n| R*: on an incline (no slip, mu_s = 1) a sphere
    # stays when tan(theta) < mu_r, and above it rolls with a = 5/7 g (sin - mu_r cos), the cap
    # acting as a constant torque
    mu_r = 0.3  # limit angle atan(0.3) = 16.7 deg
    t, x, _ = _incline_sphere(14.0, mu_r, 0.3)
    # the rolling and tangential springs settle within micrometres and then hold
    assert abs(x[-1]) < 5e-6
    assert abs(x[-1] - x[len(x) // 2]) < 1e-7
    angle = 20.0
    t, x, v = _incline_sphere(angle, mu_r, 0.3)
    a = math.radians(angle)
    window = t > 0.05  # after the springs have mobilised
    slope = np.polyfit(t[window], v[window], 1)[0]
    # 1 %: the moment is at its cap once mobilised (measured 0.09 %: the cap's F_n includes the
    # small normal oscillation left from the start)
    assert slope == pytest.approx(5.0 / 7.0 * G * (math.sin(a) - mu_r * math.cos(a)), rel=0.01)


def test_implicit_type_a_holds_a_sphere_where_the_explicit_steps_creep():
    # type A on an incline (lever = R for a sphere, no slip with mu_s = 1): the moment mu_r F_n R
    # can hold the sphere while tan(theta) < mu_r. Stepped explicitly the moment flips with the
    # spin's direction every step and the sphere creeps down (measured 0.16 mm/s with `none`,
    # 0.05 with `step`, both halving with the time step: a numerical rate, about M dt / I);
    # stepped implicitly it holds exactly. Above the limit it rolls with
    # a = 5/7 g (sin - mu_r cos).
    mu_r = 0.3  # limit angle atan(0.3) = 16.7 deg
    creep = {}
    for limit in ("none", "step", "implicit"):
        model = {"rolling": "type_a", "rolling_limit": limit}
        t, x, _ = _incline_sphere(10.0, mu_r, 0.4, model=model)
        late = t > 0.1  # after the landing at the static overlap
        creep[limit] = x[late][-1] - x[late][0]
    assert abs(creep["implicit"]) < 1e-12
    # 0.3 s at 0.16 and 0.05 mm/s: 47 and 15 um; 3 um is far above rounding and below both
    assert creep["none"] > 3e-6 and creep["step"] > 3e-6
    angle = 20.0
    a = math.radians(angle)
    model = {"rolling": "type_a", "rolling_limit": "implicit"}
    t, x, v = _incline_sphere(angle, mu_r, 0.3, model=model)
    window = t > 0.05
    slope = np.polyfit(t[window], v[window], 1)[0]
    assert slope == pytest.approx(5.0 / 7.0 * G * (math.sin(a) - mu_r * math.cos(a)), rel=0.01)


def test_type_a_lever_of_a_two_sphere_clump():
    # One step from a still, pressed configuration (no gravity, no velocity: F_n is the pure
    # Hertz spring 4/3 E* sqrt(R*) d^1.5) and read each body's summed type A moment, which
    # must equal mu_r F_n L with L per lever: a dumbbell (two 4 mm spheres 12 mm apart) standing
    # on end with a free 5 mm sphere pressed onto its top sphere, and the same dumbbell lying
    # on a plate (two contacts). Rounding only: 1e-12.
    r, half, rb, d = 0.004, 0.006, 0.005, 2e-6
    dumbbell = make_template([(0, 0, -half * 1e3, r * 1e3), (0, 0, half * 1e3, r * 1e3)],
                             name="dumbbell")
    mu_r = 0.4
    pair = PairProperties(restitution=0.5, static_friction=0.5, rolling_friction=mu_r)
    r_star = r * rb / (r + rb)
    fn_pair = 4.0 / 3.0 * _e_star(NUT, NUT) * math.sqrt(r_star) * d**1.5
    fn_wall = 4.0 / 3.0 * _e_star(NUT, STEEL) * math.sqrt(r) * d**1.5
    lever = {  # (dumbbell, sphere) against each other; the dumbbell on the plate (each contact)
        "com": ((half + r - d / 2, rb - d / 2), math.hypot(half, r - d / 2)),
        "element": ((r, rb), r),
        "reduced": ((r_star, r_star), r),  # a wall is flat: R* = r
    }
    for name, ((l_dumb, l_sphere), l_wall) in lever.items():
        model = {"rolling": "type_a", "rolling_lever": name}
        sim = _sim(pair, (0.0, 0.0, 0.0), DT_4MM, model=model)
        # the dumbbell's principal axis of least inertia is its length: body x
        up = (math.cos(math.pi / 4), 0.0, -math.sin(math.pi / 4), 0.0)  # body x -> space z
        sim.add_body(dumbbell, "nut", (0.0, 0.0, 0.0), quaternion=up)
        sim.add_body(sphere_template(rb), "nut", (0.0, 0.0, half + r + rb - d))
        sim.run(1)
        assert sim.b_roll[0] == pytest.approx(mu_r * fn_pair * l_dumb, rel=1e-12), name
        assert sim.b_roll[1] == pytest.approx(mu_r * fn_pair * l_sphere, rel=1e-12), name
        sim = _sim(pair, (0.0, 0.0, 0.0), DT_4MM, model=model)
        sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
        sim.add_body(dumbbell, "nut", (0.0, 0.0, r - d))  # lying: body x along space x
        sim.run(1)
        assert sim.b_roll[0] == pytest.approx(2 * mu_r * fn_wall * l_wall, rel=1e-12), name

"""Friction, rolling resistance and rigid rotation against analytic solutions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.dem.materials import Material, PairProperties
from engine.dem.simulation import Simulation, rayleigh_time_step
from engine.dem.templates import NUT_SPHERES_MM, make_template, sphere_template

G = 9.81
NUT = Material("nut", 875.4, 0.3, 7.5e6)
STEEL = Material("steel", 7850.0, 0.3, 7.0e10)


def _sim(pair: PairProperties, gravity, dt: float, model=None) -> Simulation:
    pairs = {("nut", "nut"): pair, ("nut", "steel"): pair, ("steel", "steel"): pair}
    return Simulation([NUT, STEEL], pairs, dt=dt, model=model, gravity=gravity)


def _glued_group():
    """Four nuts glued side by side (the lab's static-friction specimen), flat in x-y."""
    spheres = [(x, y, 0.0, r) for y in (-22.5, -7.5, 7.5, 22.5) for x, _, _, r in NUT_SPHERES_MM]
    return make_template(spheres, name="four-nuts")


def _incline_run(angle_deg: float, mu: float, t_end: float):
    tpl = _glued_group()
    # the group's flat plane is normal to its largest principal moment, the body z axis
    assert np.ptp(tpl.sphere_pos[:, 2]) < 1e-9
    a = math.radians(angle_deg)
    pair = PairProperties(restitution=0.3, static_friction=mu, rolling_friction=0.3)
    dt = 0.2 * rayleigh_time_step(0.004, NUT.density, NUT.shear_modulus, NUT.poisson_ratio)
    # tilting the plate = tilting gravity in the plate's frame
    sim = _sim(pair, (G * math.sin(a), 0.0, -G * math.cos(a)), dt)
    sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
    r_max = float(tpl.sphere_radius.max())
    sim.add_body(tpl, "nut", (0.0, 0.0, r_max - 2e-6))
    times, xs, vs = [], [], []
    while sim.time < t_end:
        sim.run(50)
        times.append(sim.time)
        xs.append(sim.b_pos[0, 0])
        vs.append(sim.b_vel[0, 0])
    return np.array(times), np.array(xs), np.array(vs)


def test_glued_group_stays_below_friction_angle():
    mu = 0.5  # atan(0.5) = 26.57 deg
    t, x, v = _incline_run(25.0, mu, 0.5)
    # the tangential spring deforms elastically (micrometres) but the group does not slide
    assert abs(x[-1] - x[len(x) // 2]) < 2e-6
    assert abs(v[-1]) < 1e-4


def test_glued_group_slides_above_friction_angle_with_coulomb_acceleration():
    mu, angle = 0.5, 29.0
    t, x, v = _incline_run(angle, mu, 0.4)
    a_theory = G * (math.sin(math.radians(angle)) - mu * math.cos(math.radians(angle)))
    window = t > 0.1  # after the landing transient
    slope = np.polyfit(t[window], v[window], 1)[0]
    assert slope == pytest.approx(a_theory, rel=0.02)


@pytest.mark.parametrize("mu_r,v0", [(0.05, 0.2), (0.1, 0.3)])
def test_type_a_rolling_sphere_stops_at_analytic_distance(mu_r, v0):
    radius = 0.005
    pair = PairProperties(restitution=0.5, static_friction=0.5, rolling_friction=mu_r)
    dt = 0.2 * rayleigh_time_step(radius, NUT.density, NUT.shear_modulus, NUT.poisson_ratio)
    sim = _sim(pair, (0.0, 0.0, -G), dt, model={"rolling": "type_a"})
    sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
    tpl = sphere_template(radius)
    # start on the plate at the static Hertz overlap, rolling without slip
    m = tpl.mass(NUT.density)
    e_star = sim.tables.e_star[0, 1]
    overlap = (m * G / (4.0 / 3.0 * e_star * math.sqrt(radius))) ** (2.0 / 3.0)
    sim.add_body(tpl, "nut", (0.0, 0.0, radius - overlap), velocity=(v0, 0.0, 0.0),
                 angular_velocity=(0.0, v0 / radius, 0.0))
    t_stop = v0 / (5.0 / 7.0 * mu_r * G)
    while sim.time < 1.5 * t_stop:
        sim.run(100)
    assert abs(sim.b_vel[0, 0]) < 1e-4  # it has stopped and stays stopped (no chatter)
    distance = sim.b_pos[0, 0]
    assert distance == pytest.approx(0.7 * v0**2 / (mu_r * G), rel=0.03)


def _tumbler():
    tpl = make_template([(0, 0, 0, 5.0), (12.0, 0, 0, 4.0), (0, 8.0, 0, 3.0)], name="L")
    inertia = tpl.inertia(1000.0)
    assert inertia[0] < inertia[1] < inertia[2]
    return tpl, inertia


def _state_energy_momentum(sim: Simulation, inertia):
    sim.refresh()
    R = sim.b_rot[0]
    w_body = R.T @ sim.b_omega[0]
    energy = 0.5 * float(np.sum(inertia * w_body**2))
    momentum = R @ (inertia * w_body)
    return energy, momentum, w_body


def test_torque_free_tumbling_conserves_energy_and_momentum_and_flips():
    tpl, inertia = _tumbler()
    mat = Material("m", 1000.0, 0.3, 1e7)
    pp = PairProperties(0.5, 0.5, 0.1)
    sim = Simulation([mat], {("m", "m"): pp}, dt=3e-4, gravity=(0, 0, 0))
    # spin about the intermediate axis (body y) with a small perturbation
    sim.add_body(tpl, "m", (0, 0, 0), angular_velocity=(0.3, 10.0, 0.3))
    e0, l0, w0 = _state_energy_momentum(sim, inertia)
    signs = []
    worst_e = worst_l = 0.0
    for _ in range(100):
        sim.run(100)
        e, lv, w = _state_energy_momentum(sim, inertia)
        worst_e = max(worst_e, abs(e - e0) / e0)
        worst_l = max(worst_l, float(np.linalg.norm(lv - l0) / np.linalg.norm(l0)))
        signs.append(np.sign(w[1]))
    assert sim.steps == 10_000
    assert worst_e < 1e-6
    assert worst_l < 1e-6
    # the intermediate-axis (Dzhanibekov) flip: the spin about body y reverses
    assert -1.0 in signs and signs[0] == 1.0


def test_stable_spin_about_major_axis_stays():
    tpl, inertia = _tumbler()
    mat = Material("m", 1000.0, 0.3, 1e7)
    pp = PairProperties(0.5, 0.5, 0.1)
    sim = Simulation([mat], {("m", "m"): pp}, dt=1e-4, gravity=(0, 0, 0))
    sim.add_body(tpl, "m", (0, 0, 0), angular_velocity=(0.05, 0.05, 10.0))
    sim.run(10_000)
    _, _, w = _state_energy_momentum(sim, inertia)
    assert w[2] > 9.9


def test_raw_type_a_chatters_at_rest_and_the_limiter_removes_it():
    # without the limiter the constant torque keeps reversing the spin of a stopped sphere,
    # by about M dt / I each step; with it the sphere comes to rest exactly
    radius, mu_r, v0 = 0.005, 0.1, 0.1
    pair = PairProperties(restitution=0.5, static_friction=0.5, rolling_friction=mu_r)
    dt = 0.2 * rayleigh_time_step(radius, NUT.density, NUT.shear_modulus, NUT.poisson_ratio)
    tpl = sphere_template(radius)
    m = tpl.mass(NUT.density)
    spins = {}
    for limit in ("step", "none"):
        sim = _sim(pair, (0.0, 0.0, -G), dt, model={"rolling_limit": limit})
        sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
        sim.add_body(tpl, "nut", (0.0, 0.0, radius - 1e-6), velocity=(v0, 0.0, 0.0),
                     angular_velocity=(0.0, v0 / radius, 0.0))
        while sim.time < 2.0 * v0 / (5.0 / 7.0 * mu_r * G):
            sim.run(100)
        tail = []
        for _ in range(50):
            sim.run(1)
            tail.append(float(np.linalg.norm(sim.b_omega[0])))
        spins[limit] = max(tail)
    chatter = mu_r * m * G * radius * dt / tpl.inertia(NUT.density)[0]  # M dt / I
    assert spins["step"] < 1e-3 * chatter
    assert 0.1 * chatter < spins["none"] < 10.0 * chatter


def test_series_cosine_and_sine_of_the_sub_rotations_agree_with_libm():
    """integrate.cos_sin sums Taylor series below SERIES_MAX: within one rounding of libm there
    (the omitted terms are below 3e-20), libm itself beyond."""
    from engine.dem.integrate import SERIES_MAX, cos_sin

    rng = np.random.default_rng(0)
    xs = np.concatenate([rng.uniform(-SERIES_MAX, SERIES_MAX, 20000),
                         np.geomspace(1e-12, SERIES_MAX, 2000), [0.0, SERIES_MAX, -SERIES_MAX]])
    worst_c = worst_s = 0.0
    for x in xs:
        c, s = cos_sin(float(x))
        worst_c = max(worst_c, abs(c - math.cos(x)) / math.ulp(math.cos(x)))
        if x != 0.0:
            worst_s = max(worst_s, abs(s - math.sin(x)) / math.ulp(math.sin(x)))
        else:
            assert s == 0.0 and c == 1.0
    assert worst_c <= 1.0
    assert worst_s <= 1.0
    for x in (0.051, -0.3, 1.0, 3.0):
        assert cos_sin(x) == (math.cos(x), math.sin(x))


def test_rotors_two_at_a_time_match_one_at_a_time_to_the_bit():
    """The integrator turns bodies in pairs (integrate.free_rotation_pair) only for speed."""
    from engine.dem.integrate import free_rotation, free_rotation_pair

    rng = np.random.default_rng(4)
    for trial in range(200):
        q = rng.normal(size=4)
        p = rng.normal(size=4)
        q /= np.linalg.norm(q)
        p /= np.linalg.norm(p)
        la = tuple(rng.normal(size=3) * 1e-4)
        lb = tuple(rng.normal(size=3) * 1e-4)
        inv_a = tuple(1.0 / rng.uniform(2e-7, 1e-6, 3))
        inv_b = tuple(1.0 / rng.uniform(2e-7, 1e-6, 3))
        dt = 2.7e-5 if trial % 2 else 1e-2  # the series and the libm branch
        q1, p1, q2, p2 = q.copy(), p.copy(), q.copy(), p.copy()
        free_rotation(q1, *la, inv_a, dt)
        free_rotation(p1, *lb, inv_b, dt)
        free_rotation_pair(q2, la, inv_a, p2, lb, inv_b, dt)
        assert np.array_equal(q1, q2) and np.array_equal(p1, p2)
        assert abs(np.linalg.norm(q1) - 1.0) < 1e-15


def test_a_body_held_from_turning_skips_the_rotor_and_keeps_its_matrices_to_the_bit():
    """The integrator skips the five sub-rotations of a body whose angular momentum is exactly
    zero (type A at rest), and the kinematics keeps R and the inverse inertia of a free body
    whose quaternion has not changed (Bodies.rot_quat). Both only for speed: the rotor with
    L = 0 gives what the normalisation alone gives, and the kept matrices are the ones a fresh
    computation makes, bit for bit, in a pile where most nuts are held still."""
    from engine.dem.integrate import _store_normalised, free_rotation
    from engine.dem.simulation import random_quaternions
    from engine.dem.templates import NUT_TEMPLATE

    rng = np.random.default_rng(11)
    inv_i = tuple(1.0 / rng.uniform(2e-7, 1e-6, 3))
    for _ in range(500):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        for zero in (0.0, -0.0):
            q1, q2 = q.copy(), q.copy()
            free_rotation(q1, zero, 0.0, -zero, inv_i, 2.7e-5)
            _store_normalised(q2, q2[0], q2[1], q2[2], q2[3])
            assert np.array_equal(q1, q2)

    pair = PairProperties(restitution=0.4, static_friction=0.5, rolling_friction=0.4)
    sim = _sim(pair, (0.0, 0.0, -G), 0.2 * rayleigh_time_step(0.004, NUT.density,
                                                               NUT.shear_modulus, 0.3))
    sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
    quats = random_quaternions(rng, 10)
    for k in range(10):
        sim.add_body(NUT_TEMPLATE, "nut", (rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01),
                                           0.015 + 0.02 * k), quaternion=quats[k])
    sim.run(15000)  # 0.4 s: the nuts have landed and most are held from turning
    free = sim.free()
    held = np.all(sim.b_angmom[free] == 0.0, axis=1)
    kept = np.all(sim.b_rot_quat[free] == sim.b_quat[free], axis=1)
    assert held.sum() >= 5 and kept.sum() >= 5
    rot, inv = sim.b_rot.copy(), sim.b_invI.copy()
    sim.b_rot_quat[:] = np.nan  # forget: the next kinematics computes them all afresh
    sim.refresh()
    assert np.array_equal(rot[free], sim.b_rot[free])
    assert np.array_equal(inv[free], sim.b_invI[free])
    assert np.array_equal(sim.b_rot_quat[free], sim.b_quat[free])

"""Sleeping bodies: off changes nothing, a sleeper is woken exactly when something moving can
reach it, and then responds as it would have without sleep."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from engine.dem.materials import Material, PairProperties
from engine.dem.simulation import (
    Simulation,
    SleepSettings,
    random_quaternions,
    rayleigh_time_step,
)
from engine.dem.templates import NUT_TEMPLATE, sphere_template
from engine.params import ParameterError

G = 9.81
NUT = Material("nut", 875.4, 0.3, 7.5e6)
STEEL = Material("steel", 7850.0, 0.3, 7.0e10)
R = 0.005
DT = 0.2 * rayleigh_time_step(R, NUT.density, NUT.shear_modulus, NUT.poisson_ratio)
PAIR = PairProperties(restitution=0.5, static_friction=0.5, rolling_friction=0.1)
SLEEP = SleepSettings(speed=2e-3, time=0.01)


def _sim(gravity=(0.0, 0.0, -G), sleep: SleepSettings | None = None, plate=True) -> Simulation:
    pairs = {("nut", "nut"): PAIR, ("nut", "steel"): PAIR, ("steel", "steel"): PAIR}
    sim = Simulation([NUT, STEEL], pairs, dt=DT, gravity=gravity, sleep=sleep)
    if plate:
        sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
    return sim


def _resting_overlap() -> float:
    m = sphere_template(R).mass(NUT.density)
    e_star = 1.0 / ((1 - 0.09) / NUT.youngs_modulus + (1 - 0.09) / STEEL.youngs_modulus)
    return (m * G / (4.0 / 3.0 * e_star * math.sqrt(R))) ** (2.0 / 3.0)


def _digest(sim: Simulation) -> str:
    h = hashlib.sha256()
    for a in (sim.b_pos, sim.b_vel, sim.b_angmom, sim.b_quat, sim.p_hist, sim.s_wall_hist):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _nut_scene(sleep: SleepSettings | None) -> Simulation:
    """Twelve nuts dropped into a tube that is then lifted: contacts, walls, a moving wall."""
    sim = _sim(sleep=sleep)
    cyl = sim.add_cylinder((0, 0, 0), (0, 0, 1), 0.03, 0.1, "steel")
    rng = np.random.default_rng(5)
    q = random_quaternions(rng, 12)
    for k in range(12):
        sim.add_body(NUT_TEMPLATE, "nut", (rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01),
                                           0.01 + 0.02 * k), quaternion=q[k])
    sim.run(2000)
    sim.set_wall_velocity(cyl, (0.0, 0.0, 0.2))
    sim.run(1000)
    return sim


@pytest.mark.parametrize("sleep", [SleepSettings(speed=1e-12, time=0.01),
                                   SleepSettings(speed=10.0, time=1.0)])
def test_sleep_on_but_never_triggered_is_bit_identical_to_off(sleep):
    # thresholds never met (a speed no nut gets below, or a calm time longer than the run):
    # the bookkeeping runs but must not change a single bit
    off = _nut_scene(None)
    on = _nut_scene(sleep)
    assert on.n_sleeping == 0
    assert _digest(on) == _digest(off)


def test_free_sphere_sleeps_and_is_woken_before_an_incoming_sphere_touches_it():
    # no gravity: a sphere at rest sleeps (nothing can reach it); a second one flies at it.
    # The sleeper must be awake before the first contact step, so the collision is the same
    # as without sleep, bit for bit, and it is the head-on collision of theory
    v0, e = 0.2, PAIR.restitution
    runs = {}
    for sleep in (None, SLEEP):
        sim = _sim(gravity=(0.0, 0.0, 0.0), sleep=sleep, plate=False)
        tpl = sphere_template(R)
        sim.add_body(tpl, "nut", (0.0, 0.0, 0.0))
        sim.add_body(tpl, "nut", (-0.03, 0.0, 0.0), velocity=(v0, 0.0, 0.0))
        woke_at = touched_at = None
        while sim.b_pos[0, 0] < 0.001:  # until the struck sphere has moved 1 mm
            was_asleep = sim.n_sleeping == 1
            sim.run(1)
            if was_asleep and sim.n_sleeping == 0 and woke_at is None:
                woke_at = sim.steps
            if touched_at is None and sim.stats[4] > 0:
                touched_at = sim.steps
        runs[sleep is not None] = (sim, woke_at, touched_at)
    sim, woke_at, touched_at = runs[True]
    assert woke_at is not None and woke_at < touched_at
    assert _digest(sim) == _digest(runs[False][0])
    # the head-on collision of equal masses: momentum kept to rounding, and the separation
    # speed e v0 (2 %: at 0.2 x the Rayleigh step the short contact is resolved by few steps;
    # the restitution tests resolve it finely and hold 0.01)
    sim.run(2000)
    assert sim.b_vel[0, 0] + sim.b_vel[1, 0] == pytest.approx(v0, rel=1e-12)
    assert sim.b_vel[0, 0] - sim.b_vel[1, 0] == pytest.approx(e * v0, rel=0.02)


def test_resting_sphere_sleeps_wakes_on_impact_and_exchanges_momentum_as_without_sleep():
    # on a plate: the resting sphere settles, falls asleep (its residual speed, far below the
    # threshold, set to zero) and is struck by a rolling one; after the impact it moves as it
    # would have without sleep, to within what that tiny residual speed can change
    v0 = 0.2
    out = {}
    for sleep in (None, SLEEP):
        sim = _sim(sleep=sleep)
        tpl = sphere_template(R)
        d = _resting_overlap()
        sim.add_body(tpl, "nut", (0.0, 0.0, R - d))
        sim.run(round(0.05 / DT))  # the struck sphere settles (and, with sleep, sleeps)
        if sleep is not None:
            assert sim.n_sleeping == 1 and list(sim.sleeping()) == [0]
        sim.add_body(tpl, "nut", (-0.02, 0.0, R - d), velocity=(v0, 0.0, 0.0),
                     angular_velocity=(0.0, v0 / R, 0.0))
        sim.run(round(0.08 / DT))  # the impact is at about 0.07 s
        out[sleep is not None] = sim.b_vel[:2, 0].copy()
        if sleep is not None:
            assert 0 not in sim.sleeping()  # woken by the impact (both are moving now)
    assert out[True][0] > 0.2 * v0  # the struck sphere was set moving
    np.testing.assert_allclose(out[True], out[False], rtol=1e-6, atol=1e-9)


def test_sleeping_sphere_wakes_when_a_moving_wall_comes_within_reach():
    # a sphere asleep on the plate 5 mm from a tube's inner wall; the tube slides towards it:
    # the sphere wakes before the wall touches it, and is then pushed along
    sim = _sim(sleep=SLEEP)
    tube = sim.add_cylinder((0, 0, 0), (0, 0, 1), 0.04, 0.1, "steel")
    d = _resting_overlap()
    sim.add_body(sphere_template(R), "nut", (-0.03, 0.0, R - d))
    sim.run(round(0.05 / DT))
    assert sim.n_sleeping == 1
    sim.run(round(0.05 / DT))  # a still wall does not wake it
    assert sim.n_sleeping == 1
    v_wall = 0.05
    sim.set_wall_velocity(tube, (v_wall, 0.0, 0.0))
    gap = 0.04 - 0.03 - R  # wall to sphere surface, m
    woke_gap = None
    while sim.time < 0.3:
        sim.run(10)
        wall_x = sim.w_point[tube, 0]
        if woke_gap is None and sim.n_sleeping == 0:
            woke_gap = gap - wall_x
    assert woke_gap is not None and woke_gap > 0.0  # awake before the wall reached it
    assert sim.b_vel[0, 0] == pytest.approx(v_wall, rel=0.05)  # pushed along by the wall


def test_a_calm_cluster_sleeps_together_and_wakes_one_contact_per_step():
    # three spheres in a row on the plate, touching: they sleep together; a fourth rolls into
    # the first, and the wake reaches the far end of the row
    sim = _sim(sleep=SLEEP)
    tpl = sphere_template(R)
    d = _resting_overlap()
    for k in range(3):
        sim.add_body(tpl, "nut", (k * (2 * R - 1e-6), 0.0, R - d))
    sim.run(round(0.08 / DT))
    assert sim.n_sleeping == 3
    sim.add_body(tpl, "nut", (-0.03, 0.0, R - d), velocity=(0.3, 0.0, 0.0),
                 angular_velocity=(0.0, 0.3 / R, 0.0))
    sim.run(round(0.1 / DT))
    assert sim.b_vel[2, 0] > 0.0  # the far sphere was pushed: the wake came through the row


def test_removing_a_body_or_a_wall_wakes_the_sleepers_it_held():
    sim = _sim(sleep=SLEEP)
    tpl = sphere_template(R)
    d = _resting_overlap()
    sim.add_body(tpl, "nut", (0.0, 0.0, R - d))
    sim.add_body(tpl, "nut", (2 * R - 1e-6, 0.0, R - d))
    sim.run(round(0.05 / DT))
    assert sim.n_sleeping == 2
    sim.remove_bodies(np.array([1]))
    assert sim.n_sleeping == 0  # its neighbour lost a contact
    sim.run(round(0.05 / DT))
    assert sim.n_sleeping == 1
    sim.w_active[0] = 0  # the plate goes: the sleeper must fall
    sim.run(100)
    assert sim.n_sleeping == 0 and sim.b_vel[0, 2] < 0.0


def test_sleep_settings_are_checked():
    with pytest.raises(ParameterError):
        _sim(sleep=SleepSettings(speed=0.0, time=0.1))
    with pytest.raises(ParameterError):
        _sim(sleep=SleepSettings(speed=1e-3, time=-1.0))
    sim = _sim(sleep=SLEEP)
    sim.add_body(sphere_template(R), "nut", (0.0, 0.0, R - _resting_overlap()))
    sim.run(round(0.05 / DT))
    assert sim.n_sleeping == 1
    sim.set_sleep(None)  # off again: everyone wakes
    assert sim.n_sleeping == 0 and sim.sleeping().size == 0


def _row_struck(sleep: SleepSettings | None):
    """No gravity: three spheres at rest in a row, 0.5 mm apart (within each other's reach);
    a fourth flies into the first. Yields (sim, struck) after each step until the far sphere
    has moved 1 mm; struck: has the flier touched the first sphere yet."""
    sim = _sim(gravity=(0.0, 0.0, 0.0), sleep=sleep, plate=False)
    tpl = sphere_template(R)
    for k in range(3):
        sim.add_body(tpl, "nut", (k * (2 * R + 5e-4), 0.0, 0.0))
    sim.run(round(0.25 / DT))
    assert sim.n_sleeping == (0 if sleep is None else 3)
    sim.add_body(tpl, "nut", (-2 * R - 3e-3, 0.0, 0.0), velocity=(0.1, 0.0, 0.0))
    struck = False
    while sim.b_pos[2, 0] < 2 * (2 * R + 5e-4) + 1e-3:
        sim.run(1)
        struck = struck or sim.b_vel[0, 0] != 0.0
        yield sim, struck


@pytest.mark.parametrize("wake", ["exact", "speed"])
def test_a_wake_spreads_only_as_the_rule_says_and_the_collisions_stay_exact(wake):
    # the exact rule wakes the whole row as soon as its first sphere is woken (an awake body
    # counts as moving); the speed rule wakes the next sphere only once the one before it
    # moves. Either way each sphere is awake before it is touched, so the chain of collisions
    # is the one without sleep, to the bit
    sleep = SleepSettings(speed=2e-3, time=0.2, wake=wake)
    reference = list(_row_struck(None))[-1][0]  # the same scene without sleep, run through
    asleep_when_first_woke = None
    for sim, struck in _row_struck(sleep):
        if asleep_when_first_woke is None and 0 not in sim.sleeping():
            assert not struck  # woken before the flier reached it
            sim.run(2)  # two steps for the exact rule's wake to spread through the row
            asleep_when_first_woke = sorted(sim.sleeping().tolist())
    assert asleep_when_first_woke == ([] if wake == "exact" else [1, 2])
    assert _digest(sim) == _digest(reference)


def test_speed_rule_judges_calm_by_how_far_the_body_moved():
    # a sphere at rest whose angular velocity is turned round every step (as EDEM's raw type A
    # torque does to a resting clump) at 2.5 x the sleep speed at its rim: never calm for the
    # exact rule, which reads the instantaneous speeds; calm for the speed rule, since its
    # points stay within microns of where they were
    slept = {}
    for wake in ("exact", "speed"):
        sleep = SleepSettings(speed=2e-3, time=0.01, wake=wake)
        sim = _sim(gravity=(0.0, 0.0, 0.0), sleep=sleep, plate=False)
        sim.add_body(sphere_template(R), "nut", (0.0, 0.0, 0.0))
        inertia = float(sim.b_inertia[0, 0])
        w = 2.5 * sleep.speed / float(sim.b_bound[0])
        for k in range(round(0.05 / DT)):
            if sim.n_sleeping:
                break
            sim.b_angmom[0] = (0.0, 0.0, inertia * w * (1 if k % 2 else -1))
            sim.run(1)
        slept[wake] = sim.n_sleeping
    assert slept == {"exact": 0, "speed": 1}


def test_unknown_wake_rule_is_refused():
    with pytest.raises(ParameterError):
        _sim(sleep=SleepSettings(speed=1e-3, time=0.1, wake="sometimes"))

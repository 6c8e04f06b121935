"""Kernels inside shells (engine/dem/cavity.py): the contact from inside a cavity."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.dem.materials import Material, PairProperties
from engine.dem.simulation import Simulation, SleepSettings, hertz_contact_time
from engine.dem.templates import NUT_TEMPLATE, make_template
from engine.params import ParameterError

SHELL = Material("shell", 875.4, 0.3, 7.5e6)
KERNEL = Material("kernel", 1000.0, 0.3, 5.0e6)
R_K, R_C = 0.005, 0.0065  # kernel and cavity radius, m


def _sim(e: float, gravity=(0.0, 0.0, 0.0), v0: float = 0.2) -> tuple[Simulation, int, int]:
    pairs = {("shell", "shell"): PairProperties(0.5, 0.5, 0.0),
             ("kernel", "shell"): PairProperties(e, 0.3, 0.0),
             ("kernel", "kernel"): PairProperties(0.5, 0.5, 0.0)}
    # a step 1/240 of the Hertz contact time of the kernel hitting a fixed cavity wall
    r_star = R_K * R_C / (R_C - R_K)
    e_star = 1.0 / ((1 - 0.3**2) / (2 * 5.0e6 * 1.3) + (1 - 0.3**2) / (2 * 7.5e6 * 1.3))
    m_k = 1000.0 * 4.0 / 3.0 * math.pi * R_K**3
    dt = hertz_contact_time(m_k, r_star, e_star, v0) / 240
    sim = Simulation([SHELL, KERNEL], pairs, dt=dt, gravity=gravity)
    shell_tpl = make_template([(0.0, 0.0, 0.0, 7.5)], name="ball")
    shell = sim.add_body(shell_tpl, "shell", (0.0, 0.0, 0.1), fixed=True)
    kernel = sim.add_kernel(shell, R_K, "kernel", R_C)
    return sim, shell, kernel


def _rebound(sim: Simulation, body: int) -> float:
    for _ in range(1000):
        sim.run(40)
        if sim.b_vel[body, 2] > 0 and sim.stats[4] == 0:
            return float(sim.b_vel[body, 2])
    raise AssertionError("no rebound")


@pytest.mark.parametrize("e", [0.2, 0.5, 0.8])
def test_a_kernel_rebounds_from_its_cavity_wall_as_a_ball_from_a_plate(e):
    """Head-on, no gravity, fixed shell: out at v0 to the wall, back at e' v0, where e' is what
    the same law gives the same pair of materials on a flat wall. The Hertz law with EDEM's
    damping gives a restitution that depends on the pair's e only, not on R* or m*, so the
    socket's concave R* must change nothing; e' itself is within a few per cent of e (the
    damping formula is exact for a linear spring; for Hertz it is off by 1.5 % at e 0.2)."""
    sim, _, kernel = _sim(e)
    sim.b_vel[kernel] = (0.0, 0.0, -0.2)
    ratio = _rebound(sim, kernel) / 0.2
    gap = np.linalg.norm(sim.b_pos[kernel] - (0.0, 0.0, 0.1)) + R_K - R_C
    assert gap < 0  # back inside, out of contact
    flat, _, _ = _sim(e)
    ball = flat.add_body(make_template([(0.0, 0.0, 0.0, R_K * 1000)]), "kernel",
                         (0.3, 0.0, R_K * 1.001), velocity=(0.0, 0.0, -0.2))
    flat.add_plane((0.3, 0.0, 0.0), (0.0, 0.0, 1.0), "shell", extent=0.05)
    flat.b_vel[1] = 0.0  # the first scene's kernel (not the ball) is left at rest
    e_flat = _rebound(flat, ball) / 0.2
    # the socket's contact is the stiffer one, so it has fewer steps: at 60 steps per contact
    # the two differed by 0.8 % at e 0.2 and 0.2 % at 0.5, at 240 by 0.24 % and 0.06 %
    # (a discretisation error, shrinking with the step)
    assert ratio == pytest.approx(e_flat, rel=5e-3)
    assert ratio == pytest.approx(e, rel=0.03)


def test_a_kernel_stays_inside_a_free_shell_and_momentum_is_kept():
    """A free nut with a kernel inside, no gravity, kernel thrown sideways: the pair's momentum
    is conserved, the kernel never leaves the cavity by more than a contact's overlap, and
    energy is lost at each rattle (e 0.3)."""
    pairs = {("shell", "shell"): PairProperties(0.5, 0.5, 0.0),
             ("kernel", "shell"): PairProperties(0.3, 0.3, 0.0),
             ("kernel", "kernel"): PairProperties(0.5, 0.5, 0.0)}
    sim = Simulation([SHELL, KERNEL], pairs, dt=2e-6, gravity=(0.0, 0.0, 0.0))
    shell = sim.add_body(NUT_TEMPLATE, "shell", (0.0, 0.0, 0.1))
    kernel = sim.add_kernel(shell, 0.004, "kernel", 0.0055)
    sim.b_vel[kernel] = (0.3, 0.1, 0.0)
    m = sim.b_mass[[shell, kernel]]
    p0 = m @ sim.b_vel[[shell, kernel]]
    e0 = 0.5 * m @ np.sum(sim.b_vel[[shell, kernel]] ** 2, axis=1)
    worst = -1.0
    for _ in range(100):
        sim.run(50)
        centre = sim.b_pos[shell] + sim.b_rot[shell] @ np.zeros(3)
        worst = max(worst, np.linalg.norm(sim.b_pos[kernel] - centre) + 0.004 - 0.0055)
    p1 = m @ sim.b_vel[[shell, kernel]]
    e1 = 0.5 * m @ np.sum(sim.b_vel[[shell, kernel]] ** 2, axis=1)
    assert np.allclose(p1, p0, atol=1e-12 * (1 + np.abs(p0).max()))
    assert 0 < worst < 1e-4  # it touched, and overlapped by less than 0.1 mm
    assert e1 < 0.8 * e0


def test_kernels_refuse_a_cavity_smaller_than_the_kernel_and_sleeping():
    sim, shell, _ = _sim(0.5)
    with pytest.raises(ParameterError):
        sim.add_kernel(shell, 0.006, "kernel", 0.005)
    with pytest.raises(ParameterError):
        sim.set_sleep(SleepSettings(0.002, 0.05))

"""Hertz normal impact and restitution against theory (docs/physics.md, impact references)."""

from __future__ import annotations

import pytest
from dem_cases import glass, hertz_theory, one_material_sim, record_impact, sphere_pair_sim

from engine.dem.materials import Material, PairProperties
from engine.dem.simulation import hertz_contact_time
from engine.dem.templates import sphere_template

ELASTIC = PairProperties(restitution=1.0, static_friction=0.0, rolling_friction=0.0)


def test_glass_spheres_match_published_figures():
    # two glass spheres (E 4.8e10, nu 0.2, R 10 mm) at 10 m/s each: 274.11 um, 10.697 kN, 40.34 us
    mat = glass()
    tpl = sphere_template(0.01)
    m_star = tpl.mass(mat.density) / 2
    e_star = mat.youngs_modulus / (2 * (1 - 0.2**2))
    tc = hertz_contact_time(m_star, 0.005, e_star, 20.0)
    sim = sphere_pair_sim(mat, 0.01, 10.0, ELASTIC, dt=tc / 400)
    d, f, t = record_impact(
        sim,
        lambda: 0.02 - (sim.b_pos[1, 2] - sim.b_pos[0, 2]),
        lambda: sim.b_force[1, 2],
        2000,
    )
    assert d == pytest.approx(274.11e-6, rel=0.01)
    assert f == pytest.approx(10.697e3, rel=0.01)
    assert t == pytest.approx(40.34e-6, rel=0.01)


@pytest.mark.parametrize("speed", [0.05, 0.2, 2.0])
def test_sphere_on_rigid_plane_at_three_speeds(speed):
    # aluminium sphere R 0.1 m on a rigid plane; at 0.2 m/s: 49.72 um, 11.370 kN, 731.7 us.
    # The rigid wall is emulated by a 1e6 times stiffer wall of the same nu.
    al = Material("al", 2699.0, 0.3, 7.0e10 / 2.6)
    wall = Material("wall", 2699.0, 0.3, 7.0e10 / 2.6 * 1e6)
    e_star = 1.0 / ((1 - 0.09) / 7.0e10 + (1 - 0.09) / 7.0e16)
    tpl = sphere_template(0.1)
    m = tpl.mass(al.density)
    d_th, f_th, t_th = hertz_theory(m, 0.1, e_star, speed)
    sim = one_material_sim(al, ELASTIC, dt=t_th / 400, wall=wall)
    sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "wall")
    sim.add_body(tpl, "al", (0.0, 0.0, 0.1 + 0.5 * speed * sim.dt), velocity=(0, 0, -speed))
    d, f, t = record_impact(sim, lambda: 0.1 - sim.b_pos[0, 2], lambda: sim.b_force[0, 2], 2000)
    assert d == pytest.approx(d_th, rel=0.01)
    assert f == pytest.approx(f_th, rel=0.01)
    assert t == pytest.approx(t_th, rel=0.01)
    if speed == 0.2:
        assert (d, f, t) == pytest.approx((49.72e-6, 11.370e3, 731.7e-6), rel=0.01)
    assert sim.b_vel[0, 2] == pytest.approx(speed, rel=1e-3)  # elastic: it leaves as it came


@pytest.mark.parametrize("e", [0.2, 0.5, 0.9])
def test_realised_restitution_equals_input(e):
    # the tensile tail is kept ("hertz"), so e is exact and independent of speed
    mat = Material("m", 1000.0, 0.3, 1e7)
    pair = PairProperties(restitution=e, static_friction=0.0, rolling_friction=0.0)
    tpl = sphere_template(0.005)
    e_star = mat.youngs_modulus / (2 * (1 - 0.09))
    for v in (0.1, 1.0, 5.0):
        tc = hertz_contact_time(tpl.mass(1000.0) / 2, 0.0025, e_star, v)
        sim = sphere_pair_sim(mat, 0.005, v / 2, pair, dt=tc / 100)
        sim.run(int(3 * tc / sim.dt))
        realised = (sim.b_vel[1, 2] - sim.b_vel[0, 2]) / v
        assert realised == pytest.approx(e, abs=0.01), (v, realised)


def test_clipped_normal_force_raises_restitution():
    # the documented alternative: clipping F_n at zero loses the tail, realised e rises
    mat = Material("m", 1000.0, 0.3, 1e7)
    pair = PairProperties(restitution=0.5, static_friction=0.0, rolling_friction=0.0)
    tpl = sphere_template(0.005)
    tc = hertz_contact_time(tpl.mass(1000.0) / 2, 0.0025, mat.youngs_modulus / 1.82, 1.0)
    sim = sphere_pair_sim(mat, 0.005, 0.5, pair, dt=tc / 100,
                          model={"normal": "hertz_clipped", "rolling": "off"})
    sim.run(int(3 * tc / sim.dt))
    realised = sim.b_vel[1, 2] - sim.b_vel[0, 2]
    assert 0.52 < realised < 0.60


@pytest.mark.parametrize("e", [0.32, 0.6])
def test_nut_dropped_flat_on_steel_rebounds_at_the_input_restitution(e):
    # the lab's restitution test, virtually: a nut falls lying flat; only its 7.5 mm middle
    # sphere, right under the centre of mass, touches, so no spin is induced and the normal
    # rebound ratio is the input e with the clump's mass as m*
    from engine.dem.templates import NUT_TEMPLATE

    nut = Material("nut", 875.4, 0.34, 7.09e6)
    steel = Material("steel", 7850.0, 0.3, 7.0e10)
    pair = PairProperties(restitution=e, static_friction=0.58, rolling_friction=0.46)
    v0 = 1.98  # m/s, a 200 mm free fall
    e_star = 1.0 / ((1 - 0.34**2) / nut.youngs_modulus + (1 - 0.09) / steel.youngs_modulus)
    tc = hertz_contact_time(NUT_TEMPLATE.mass(nut.density), 0.0075, e_star, v0)
    sim = one_material_sim(nut, pair, dt=tc / 200, gravity=(0.0, 0.0, 0.0), wall=steel,
                           model={"rolling": "type_a"})
    sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "steel")
    sim.add_body(NUT_TEMPLATE, "nut", (0.0, 0.0, 0.0075 + 1e-7), velocity=(0.0, 0.0, -v0))
    sim.run(int(2 * tc / sim.dt))
    assert sim.b_pos[0, 2] > 0.0075  # it has left the plate
    assert sim.b_vel[0, 2] / v0 == pytest.approx(e, abs=0.01)
    assert abs(sim.b_omega[0]).max() < 1e-9  # a central impact turns nothing

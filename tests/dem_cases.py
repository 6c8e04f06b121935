"""Small scenes shared by the engine's physics tests (analytic cases of docs/physics.md)."""

from __future__ import annotations

import math

import numpy as np

from engine.dem.materials import Material, PairProperties
from engine.dem.simulation import Simulation
from engine.dem.templates import sphere_template


def hertz_theory(m_star: float, r_star: float, e_star: float, v: float):
    """Peak overlap, peak force and duration of an elastic Hertz impact at approach speed v.

    d_max = (15 m* v^2 / (16 E* sqrt(R*)))^(2/5); F_max = 4/3 E* sqrt(R*) d_max^1.5;
    t_c = 2.9432 d_max / v (2 * integral_0^1 dx / sqrt(1 - x^2.5) = 2.9432).
    """
    d_max = (15.0 * m_star * v * v / (16.0 * e_star * math.sqrt(r_star))) ** 0.4
    f_max = 4.0 / 3.0 * e_star * math.sqrt(r_star) * d_max**1.5
    return d_max, f_max, 2.9432 * d_max / v


def one_material_sim(mat: Material, pair: PairProperties, dt: float, gravity=(0.0, 0.0, 0.0),
                     model=None, wall: Material | None = None) -> Simulation:
    mats = [mat] + ([wall] if wall is not None else [])
    pairs = {(a.name, b.name): pair for a in mats for b in mats}
    return Simulation(mats, pairs, dt=dt, model=model or {"rolling": "off"}, gravity=gravity)


def record_impact(sim: Simulation, overlap_fn, force_fn, n_max: int):
    """Step one at a time; return (peak overlap, peak force, contact duration), the duration
    from the linearly interpolated zero crossings of the overlap."""
    d_prev = overlap_fn()
    t_in = t_out = None
    d_peak = f_peak = 0.0
    for _ in range(n_max):
        sim.run(1)
        d = overlap_fn()
        f = force_fn()
        d_peak = max(d_peak, d)
        f_peak = max(f_peak, f)
        if t_in is None and d > 0 >= d_prev:
            t_in = sim.time - sim.dt * d / (d - d_prev)
        if t_in is not None and d <= 0 < d_prev:
            t_out = sim.time - sim.dt * d / (d - d_prev)
            break
        d_prev = d
    assert t_in is not None and t_out is not None, "contact did not complete"
    return d_peak, f_peak, t_out - t_in


def glass() -> Material:
    return Material("glass", 2800.0, 0.2, 4.8e10 / (2 * 1.2))


def sphere_pair_sim(mat: Material, radius: float, speed_each: float, pair: PairProperties,
                    dt: float, model=None) -> Simulation:
    """Two equal spheres approaching head-on along z, each at speed_each."""
    tpl = sphere_template(radius)
    sim = one_material_sim(mat, pair, dt, model=model)
    sim.add_body(tpl, mat.name, (0.0, 0.0, 0.0), velocity=(0.0, 0.0, speed_each))
    gap = 2.0 * speed_each * dt * 0.5
    sim.add_body(tpl, mat.name, (0.0, 0.0, 2 * radius + gap), velocity=(0.0, 0.0, -speed_each))
    return sim


def unit_vector(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)

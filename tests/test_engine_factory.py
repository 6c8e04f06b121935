"""The particle factory (engine/dem/factory.py): clumps lie inside the region, overlap nothing,
and are drawn from the random stream in the documented order (a seed keeps its spots)."""

from __future__ import annotations

import math

import numpy as np

from engine.dem.factory import CylinderRegion, Factory
from engine.dem.materials import Material, PairProperties
from engine.dem.simulation import Simulation, quat_to_matrix, random_quaternions
from engine.dem.templates import NUT_TEMPLATE

REGION = CylinderRegion(0.0, 0.0, 0.039, 0.17, 0.21)


def _scene() -> Simulation:
    nut = Material("nut", 875.0, 0.3, 7.5e6)
    steel = Material("steel", 7850.0, 0.3, 7.0e10)
    pp = PairProperties(0.4, 0.5, 0.3)
    return Simulation([nut, steel], {("nut", "nut"): pp, ("nut", "steel"): pp,
                                     ("steel", "steel"): pp}, dt=2e-5)


def _reference_spots(rng, n, existing_p, existing_r, size_sd, attempts):
    """The placement rule written out with NumPy, try by try (the factory's docstring)."""
    out = []
    pos = [existing_p]
    rad = [existing_r]
    for _ in range(n):
        scale = float(np.clip(1.0 + size_sd * rng.standard_normal(), 1.0 - 3.0 * size_sd,
                              1.0 + 3.0 * size_sd))
        local = NUT_TEMPLATE.sphere_pos * scale
        radius = NUT_TEMPLATE.sphere_radius * scale
        ex_p, ex_r = np.concatenate(pos), np.concatenate(rad)
        for _try in range(attempts):
            q = random_quaternions(rng, 1)[0]
            world = local @ quat_to_matrix(q).T
            reach = float(np.max(np.hypot(world[:, 0], world[:, 1]) + radius))
            if reach >= REGION.radius:
                continue
            rr = (REGION.radius - reach) * math.sqrt(rng.random())
            th = 2.0 * math.pi * rng.random()
            zlo = REGION.z_low + float(np.max(radius - world[:, 2]))
            zhi = REGION.z_high - float(np.max(radius + world[:, 2]))
            if zhi <= zlo:
                continue
            centre = np.array([rr * math.cos(th), rr * math.sin(th),
                               zlo + (zhi - zlo) * rng.random()])
            spheres = world + centre
            d = np.linalg.norm(spheres[:, None, :] - ex_p[None, :, :], axis=2)
            if np.any(d < radius[:, None] + ex_r[None, :]):
                continue
            out.append((centre, q, scale))
            pos.append(spheres)
            rad.append(radius)
            break
    return out


def test_factory_fills_a_crowded_region_without_overlap_and_keeps_its_stream():
    sim = _scene()
    # a resting nut inside the region's lower part crowds it
    sim.add_body(NUT_TEMPLATE, "nut", (0.0, 0.0, 0.18))
    sim.refresh()
    sp0, sr0, _ = sim.sphere_state(np.array([0]))
    factory = Factory(NUT_TEMPLATE, "nut", REGION, size_sd=0.025, attempts=60)
    placed = factory.insert(sim, 25, np.random.default_rng(11))
    assert 10 <= len(placed) <= 25
    sim.refresh()
    sp, sr, sb = sim.sphere_state(np.arange(sim.nb))
    # inside the region
    assert np.all(np.hypot(sp[:, 0], sp[:, 1]) + sr <= REGION.radius + 1e-12)
    assert np.all(sp[:, 2] - sr >= REGION.z_low - 1e-12)
    assert np.all(sp[:, 2] + sr <= REGION.z_high + 1e-12)
    # no two spheres of different clumps overlap
    d = np.linalg.norm(sp[:, None, :] - sp[None, :, :], axis=2)
    other = sb[:, None] != sb[None, :]
    assert np.all(d[other] >= (sr[:, None] + sr[None, :])[other] - 1e-12)
    # the same spots, orientations and sizes as the rule written out with NumPy
    ref = _reference_spots(np.random.default_rng(11), 25, sp0, sr0, 0.025, 60)
    assert len(ref) == len(placed)
    for b, (centre, q, _scale) in zip(placed, ref, strict=True):
        assert np.array_equal(sim.b_pos[b], centre)
        assert np.allclose(sim.b_quat[b], q, rtol=0.0, atol=1e-15)  # stored normalised


def test_factory_gives_up_on_a_full_region():
    sim = _scene()
    tight = CylinderRegion(0.0, 0.0, 0.012, 0.0, 0.03)  # room for a nut or two at most
    factory = Factory(NUT_TEMPLATE, "nut", tight, attempts=50)
    placed = factory.insert(sim, 10, np.random.default_rng(3))
    assert len(placed) < 10

"""Particle factory: clumps generated at random non-overlapping spots in a region, at a rate.

The region is an upright cylinder (a "virtual plane" with some depth above the test cylinder,
as EDEM's factories are). Each clump gets a uniformly random orientation, a size scale drawn
from a normal distribution (mean 1, clipped at +-3 sd) and the factory's initial velocity.
Placement is checked element sphere against element sphere, so clumps may nest as they would
fall, never overlap; a spot that fails is redrawn up to ``attempts`` times. The tries run in a
kernel (``_place``): once the heap reaches the region a batch takes hundreds of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from engine.dem.jit import njit
from engine.dem.kinematics import quat_to_matrix, uniform_quaternion
from engine.dem.simulation import Simulation
from engine.dem.templates import ClumpTemplate


@dataclass
class CylinderRegion:
    """Upright cylinder: centre (x, y), radius, z range, m. Clumps lie entirely inside."""

    x: float
    y: float
    radius: float
    z_low: float
    z_high: float


@dataclass
class Factory:
    template: ClumpTemplate
    material: str
    region: CylinderRegion
    velocity: tuple[float, float, float] = (0.0, 0.0, -0.5)
    size_sd: float = 0.0  # relative standard deviation of the size scale
    attempts: int = 200

    def min_scale(self) -> float:
        return max(1.0 - 3.0 * self.size_sd, 0.05)

    def insert(self, sim: Simulation, n: int, rng: np.random.Generator) -> list[int]:
        """Try to add n clumps; returns the new body indices (fewer when the region is full)."""
        reg = self.region
        tpl = self.template
        # element spheres already in or near the region, then room for the new ones
        act = sim.active()
        near = act[sim.b_pos[act, 2] + sim.b_bound[act] > reg.z_low - tpl.bounding_radius]
        n_el = tpl.sphere_radius.size
        if near.size:
            sp, sr, _ = sim.sphere_state(near)
        else:
            sp, sr = np.zeros((0, 3)), np.zeros(0)
        n_ex = sr.size
        ex_p = np.empty((n_ex + n * n_el, 3))
        ex_r = np.empty(n_ex + n * n_el)
        ex_p[:n_ex] = sp
        ex_r[:n_ex] = sr
        q = np.empty(4)
        centre = np.empty(3)
        rot = np.empty((3, 3))
        world = np.empty((n_el, 3))
        placed: list[int] = []
        for _ in range(n):
            scale = 1.0
            if self.size_sd > 0:
                scale = float(np.clip(1.0 + self.size_sd * rng.standard_normal(),
                                      self.min_scale(), 1.0 + 3.0 * self.size_sd))
            local = tpl.sphere_pos * scale
            radius = tpl.sphere_radius * scale
            if not _place(rng, local, radius, (reg.x, reg.y, reg.radius, reg.z_low, reg.z_high),
                          ex_p, ex_r, n_ex, self.attempts, (q, centre, rot, world)):
                continue
            b = sim.add_body(tpl, self.material, centre.copy(), q.copy(),
                             velocity=self.velocity, scale=scale)
            placed.append(b)
            ex_p[n_ex:n_ex + n_el] = world + centre
            ex_r[n_ex:n_ex + n_el] = radius
            n_ex += n_el
        return placed


@njit
def _place(rng, local, radius, region, ex_p, ex_r, n_ex, attempts, out):
    """Draw up to ``attempts`` random orientations and spots for one clump (element offsets
    ``local``, radii ``radius``) inside the region (x, y, radius, z_low, z_high) until its
    spheres overlap none of the ``n_ex`` spheres ``ex_p``/``ex_r``; writes into out = (q,
    centre, rot, world) the orientation q (w, x, y, z), the centre, the rotation matrix and the
    element offsets in world axes and returns True, or False when none fits.

    The draws per try are three uniforms for the orientation (``uniform_quaternion``, as in
    ``simulation.random_quaternions``), then the radius and angle of the spot and its height,
    each only when the previous test passed: the same stream and the same arithmetic as the
    NumPy version it replaced, so the same spots to the bit. A crowded region takes hundreds of
    tries per batch:
    at the screening box's high-friction corner the fill of a ``quick`` run took 69 s with the
    tries in NumPy and 22-29 s here (benchmarks/README.md).
    """
    x0, y0, region_radius, z_low, z_high = region
    q, centre, rot, world = out
    n_el = local.shape[0]
    two_pi = 2.0 * math.pi
    for _try in range(attempts):
        u1 = rng.random()
        u2 = rng.random()
        u3 = rng.random()
        uniform_quaternion(u1, u2, u3, q)
        quat_to_matrix(q, rot)
        reach = -math.inf
        lo = -math.inf
        hi = -math.inf
        for s in range(n_el):
            for c in range(3):
                world[s, c] = (local[s, 0] * rot[c, 0] + local[s, 1] * rot[c, 1]
                               + local[s, 2] * rot[c, 2])
            # every element inside the region: a bound on its horizontal reach, conservative
            ext = math.sqrt(world[s, 0] * world[s, 0] + world[s, 1] * world[s, 1]) + radius[s]
            reach = max(reach, ext)
            lo = max(lo, radius[s] - world[s, 2])
            hi = max(hi, radius[s] + world[s, 2])
        if reach >= region_radius:
            continue
        rr = (region_radius - reach) * math.sqrt(rng.random())
        th = two_pi * rng.random()
        zlo = z_low + lo
        zhi = z_high - hi
        if zhi <= zlo:
            continue
        centre[0] = x0 + rr * math.cos(th)
        centre[1] = y0 + rr * math.sin(th)
        centre[2] = zlo + (zhi - zlo) * rng.random()
        free = True
        for s in range(n_el):
            px = world[s, 0] + centre[0]
            py = world[s, 1] + centre[1]
            pz = world[s, 2] + centre[2]
            for e in range(n_ex):
                dx = px - ex_p[e, 0]
                dy = py - ex_p[e, 1]
                dz = pz - ex_p[e, 2]
                if math.sqrt(dx * dx + dy * dy + dz * dz) < radius[s] + ex_r[e]:
                    free = False
                    break
            if not free:
                break
        if free:
            return True
    return False

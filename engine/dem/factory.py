"""Particle factory: clumps generated at random non-overlapping spots in a region, at a rate.

The region is an upright cylinder (a "virtual plane" with some depth above the test cylinder,
as EDEM's factories are). Each clump gets a uniformly random orientation, a size scale drawn
from a normal distribution (mean 1, clipped at +-3 sd) and the factory's initial velocity.
Placement is checked element sphere against element sphere, so clumps may nest as they would
fall, never overlap; a spot that fails is redrawn up to ``attempts`` times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from engine.dem.simulation import Simulation, quat_to_matrix, random_quaternions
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
        # element spheres already in or near the region
        act = sim.active()
        near = act[sim.b_pos[act, 2] + sim.b_bound[act] > reg.z_low - tpl.bounding_radius]
        pos_list, rad_list = [], []
        if near.size:
            sp, sr, _ = sim.sphere_state(near)
            pos_list.append(sp)
            rad_list.append(sr)
        placed: list[int] = []
        for _ in range(n):
            scale = 1.0
            if self.size_sd > 0:
                scale = float(np.clip(1.0 + self.size_sd * rng.standard_normal(),
                                      self.min_scale(), 1.0 + 3.0 * self.size_sd))
            local = tpl.sphere_pos * scale
            radius = tpl.sphere_radius * scale
            existing_p = np.concatenate(pos_list) if pos_list else np.zeros((0, 3))
            existing_r = np.concatenate(rad_list) if rad_list else np.zeros(0)
            for _try in range(self.attempts):
                q = random_quaternions(rng, 1)[0]
                R = quat_to_matrix(q)
                world = local @ R.T
                # centre so that every element lies inside the region
                ext_xy = np.sqrt(world[:, 0] ** 2 + world[:, 1] ** 2)  # bound, conservative
                reach = float(np.max(ext_xy + radius))
                if reach >= reg.radius:
                    continue
                rr = (reg.radius - reach) * math.sqrt(rng.random())
                th = 2.0 * math.pi * rng.random()
                zlo = reg.z_low + float(np.max(radius - world[:, 2]))
                zhi = reg.z_high - float(np.max(radius + world[:, 2]))
                if zhi <= zlo:
                    continue
                centre = np.array([reg.x + rr * math.cos(th), reg.y + rr * math.sin(th),
                                   zlo + (zhi - zlo) * rng.random()])
                spheres = world + centre
                if existing_r.size:
                    d = np.linalg.norm(spheres[:, None, :] - existing_p[None, :, :], axis=2)
                    if np.any(d < radius[:, None] + existing_r[None, :]):
                        continue
                b = sim.add_body(tpl, self.material, centre, q, velocity=self.velocity,
                                 scale=scale)
                placed.append(b)
                pos_list.append(spheres)
                rad_list.append(radius)
                break
        return placed

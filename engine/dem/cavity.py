"""Kernels inside shells: a free sphere (the kernel) held in a spherical cavity of its shell
body, touching it from inside (docs/engine.md, "Kernels inside shells").

A ginkgo nut's kernel can move inside its shell; on impact it rattles and dissipates energy that
a rigid clump keeps. The kernel is a body of its own (one sphere, its own mass), ``hidden``:
left out of the pair list and the wall candidates, since it lies inside the shell's element
spheres where the sphere-sphere law would push it out at once. Its only contact is with the
cavity wall: with c the cavity centre (fixed in the shell's frame), u = x_k - c and gap
distance |u|, the overlap is d = |u| + r_k - R_c when positive; the normal points inward,
n = -u / |u|, so the force pushes the kernel back towards the centre and its reaction acts on
the shell at the contact point. The law is the same ``contact.contact`` as every other contact,
with the cavity counted as a sphere of negative radius -R_c: R* = r_k R_c / (R_c - r_k), the
conformal contact of a ball in a socket (Hertz with a concave partner), and m* from the two
bodies. The kernel-shell pair's restitution sets the dissipation.
"""

from __future__ import annotations

import math

from engine.dem.contact import Other, clear_history, contact
from engine.dem.jit import njit
from engine.dem.state import BODY_FREE


@njit
def cavity_forces(bodies, spheres, tethers, tables, model, dt):
    """Forces between each kernel and its cavity wall; returns the contact count."""
    n_contacts = 0
    for t in range(tethers.shell.shape[0]):
        c = tethers.shell[t]
        k = tethers.sphere[t]
        kb = spheres.body[k]
        if bodies.state[kb] != BODY_FREE:
            continue
        R = bodies.rot[c]
        ox = tethers.offset[t, 0]
        oy = tethers.offset[t, 1]
        oz = tethers.offset[t, 2]
        cx = bodies.pos[c, 0] + R[0, 0] * ox + R[0, 1] * oy + R[0, 2] * oz
        cy = bodies.pos[c, 1] + R[1, 0] * ox + R[1, 1] * oy + R[1, 2] * oz
        cz = bodies.pos[c, 2] + R[2, 0] * ox + R[2, 1] * oy + R[2, 2] * oz
        ux = spheres.pos[k, 0] - cx
        uy = spheres.pos[k, 1] - cy
        uz = spheres.pos[k, 2] - cz
        dist = math.sqrt(ux * ux + uy * uy + uz * uz)
        overlap = dist + spheres.radius[k] - tethers.radius[t]
        if overlap <= 0.0 or dist == 0.0:
            clear_history(tethers.hist, tethers.roll, t)
            continue
        n_contacts += 1
        n = (-ux / dist, -uy / dist, -uz / dist)
        other = Other(c, -tethers.radius[t], tethers.type[t], (0.0, 0.0, 0.0))
        contact(bodies, spheres, tables, model, dt, k, other, n, overlap, tethers.hist,
                tethers.roll, t)
    return n_contacts

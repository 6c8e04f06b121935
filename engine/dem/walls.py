"""Walls: planes (optionally finite round plates) and finite open cylinders, and the forces
between spheres and walls (each through ``contact.contact``, the law shared with sphere-sphere
contacts).

The sphere-wall candidates are a Verlet list of their own, rebuilt with the pair list: the
(sphere, wall) rows whose sphere, grown by the skin, touches the wall. Between rebuilds no
sphere moves more than skin/2 and no wall more than skin/2 (the step loop rebuilds when either
does), so the distance from a sphere to a wall shrinks by less than the skin and a row outside
the list cannot come into contact. The rows are kept in ascending order (sphere, then wall),
the order in which every row used to be visited, so the forces are summed in the same order
and the results are the same to the bit.
"""

from __future__ import annotations

import math

from engine.dem.contact import Other, clear_history, contact
from engine.dem.jit import njit, njit_inline
from engine.dem.state import ASLEEP, BODY_FREE, BODY_INACTIVE, WALL_PLANE


@njit
def plane_overlap(o, axis, along, r, extent):
    """Overlap of a sphere (radius r, centre o from the plane's point) with a plane of normal
    axis; along = o . axis. Only the front side, within ``extent`` of the point. Returns
    (overlap, n); overlap <= 0: no contact."""
    if along < r and along > -r:
        qx = o[0] - along * axis[0]
        qy = o[1] - along * axis[1]
        qz = o[2] - along * axis[2]
        if qx * qx + qy * qy + qz * qz <= extent * extent:
            return r - along, axis
    return -1.0, (0.0, 0.0, 0.0)


@njit
def cylinder_overlap(o, axis, along, r, radius, length):
    """Overlap of a sphere with an open tube of zero wall thickness (inner wall, outer wall and
    both rims): the closest point of the tube surface is at the axial coordinate clamped to
    [0, length], out at the radius. o: the sphere's centre from the base centre; along = o .
    axis. Returns (overlap, n); overlap <= 0: no contact."""
    ax, ay, az = axis
    hh = along
    if hh < 0.0:
        hh = 0.0
    elif hh > length:
        hh = length
    qx = o[0] - along * ax
    qy = o[1] - along * ay
    qz = o[2] - along * az
    rho2 = qx * qx + qy * qy + qz * qz
    # far from the tube surface radially: no contact possible
    near = rho2 > (radius - r) * (radius - r) if radius > r else True
    if near and rho2 < (radius + r) * (radius + r) and along > -r and \
            along < length + r and rho2 > 0.0:
        rho = math.sqrt(rho2)
        cxw = hh * ax + qx * (radius / rho)
        cyw = hh * ay + qy * (radius / rho)
        czw = hh * az + qz * (radius / rho)
        gx = o[0] - cxw
        gy = o[1] - cyw
        gz = o[2] - czw
        g = math.sqrt(gx * gx + gy * gy + gz * gz)
        if g < r and g > 0.0:
            return r - g, (gx / g, gy / g, gz / g)
    return -1.0, (0.0, 0.0, 0.0)


@njit_inline
def wall_overlap(walls, w, px, py, pz, r, grow):
    """Overlap (and normal) of the sphere at (px, py, pz), radius r, with active wall w; with
    ``grow`` > 0 the sphere's radius and a plate's extent are grown by it (the candidate
    test). overlap <= 0: no contact."""
    o = (px - walls.point[w, 0], py - walls.point[w, 1], pz - walls.point[w, 2])
    axis = (walls.axis[w, 0], walls.axis[w, 1], walls.axis[w, 2])
    along = o[0] * axis[0] + o[1] * axis[1] + o[2] * axis[2]
    if walls.kind[w] == WALL_PLANE:
        return plane_overlap(o, axis, along, r + grow, walls.radius[w] + grow)
    return cylinder_overlap(o, axis, along, r + grow, walls.radius[w], walls.length[w])


@njit
def build_wall_candidates(bodies, spheres, walls, ns, nw, skin):
    """Rebuild the sphere-wall candidate rows (module docstring) into walls.cand, ascending;
    every row left out has its history cleared (it is farther than the skin, so it was not in
    contact at the last step either). Spheres of inactive and hidden bodies are left out.
    Returns the number of rows; walls.point_build records where the walls were."""
    n = 0
    s_pos = spheres.pos
    for s in range(ns):
        a = spheres.body[s]
        live = bodies.state[a] != BODY_INACTIVE and bodies.hidden[a] == 0
        for w in range(nw):
            h = s * nw + w
            keep = False
            if live and walls.active[w]:
                overlap, _ = wall_overlap(walls, w, s_pos[s, 0], s_pos[s, 1], s_pos[s, 2],
                                          spheres.radius[s], skin)
                keep = overlap > 0.0
            if keep:
                walls.cand[n] = h
                n += 1
            else:
                clear_history(spheres.wall_hist, spheres.wall_roll, h)
    for w in range(nw):
        for k in range(3):
            walls.point_build[w, k] = walls.point[w, k]
    return n


@njit
def wall_moved(walls, nw):
    """The largest squared displacement of a wall since the candidates were built."""
    d2max = 0.0
    for w in range(nw):
        dx = walls.point[w, 0] - walls.point_build[w, 0]
        dy = walls.point[w, 1] - walls.point_build[w, 1]
        dz = walls.point[w, 2] - walls.point_build[w, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 > d2max:
            d2max = d2
    return d2max


@njit
def wall_forces(bodies, spheres, walls, tables, model, n_cand, nw, dt):
    """Forces between the spheres of free, awake bodies and active walls over the n_cand
    candidate rows (a wall's history row for sphere s is s * nw + w). Returns the contact
    count. A sleeper is skipped: a moving wall within reach would have woken it
    (engine/dem/sleep.py), so its walls are still and their forces and histories stay as
    they are."""
    n_contacts = 0
    s_pos = spheres.pos
    for k in range(n_cand):
        h = walls.cand[k]
        s = h // nw
        w = h - s * nw
        a = spheres.body[s]
        if bodies.state[a] != BODY_FREE or bodies.asleep[a] == ASLEEP:
            continue
        r = spheres.radius[s]
        overlap = -1.0
        n = (0.0, 0.0, 0.0)
        if walls.active[w]:
            overlap, n = wall_overlap(walls, w, s_pos[s, 0], s_pos[s, 1], s_pos[s, 2], r, 0.0)
        if overlap <= 0.0:
            clear_history(spheres.wall_hist, spheres.wall_roll, h)
            continue
        n_contacts += 1
        other = Other(-1, r, walls.type[w], (walls.vel[w, 0], walls.vel[w, 1], walls.vel[w, 2]))
        contact(bodies, spheres, tables, model, dt, s, other, n, overlap, spheres.wall_hist,
                spheres.wall_roll, h)
    return n_contacts

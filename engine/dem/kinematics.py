"""Derived body and sphere state: rotation matrices, inverse inertia, angular velocity, sphere
positions (engine/dem/state.py describes the records)."""

from __future__ import annotations

import math

from engine.dem.jit import njit
from engine.dem.state import ASLEEP, AWAKE, BODY_FIXED, BODY_FREE, BODY_INACTIVE


@njit
def quat_to_matrix(q, out):
    """Rotation matrix of unit quaternion q = (w, x, y, z), written into out (3,3)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (x * y - w * z)
    out[0, 2] = 2.0 * (x * z + w * y)
    out[1, 0] = 2.0 * (x * y + w * z)
    out[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[1, 2] = 2.0 * (y * z - w * x)
    out[2, 0] = 2.0 * (x * z - w * y)
    out[2, 1] = 2.0 * (y * z + w * x)
    out[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit
def uniform_quaternion(u1, u2, u3, q):
    """Write into q (w, x, y, z) the unit quaternion of three uniforms on [0, 1) by Shoemake's
    method: uniformly distributed over orientations."""
    a = math.sqrt(1.0 - u1)
    b = math.sqrt(u1)
    two_pi = 2.0 * math.pi
    q[0] = b * math.cos(two_pi * u3)
    q[1] = a * math.sin(two_pi * u2)
    q[2] = a * math.cos(two_pi * u2)
    q[3] = b * math.sin(two_pi * u3)


@njit
def point_velocity(bodies, b, rx, ry, rz):
    """Velocity V + omega x r of the point at r (from the centre of mass) of body b, m/s."""
    v = bodies.vel
    w = bodies.omega
    return (v[b, 0] + w[b, 1] * rz - w[b, 2] * ry,
            v[b, 1] + w[b, 2] * rx - w[b, 0] * rz,
            v[b, 2] + w[b, 0] * ry - w[b, 1] * rx)


@njit
def is_moving(bodies, b):
    """Could body b have moved during the last step: awake and free, or fixed with a velocity."""
    st = bodies.state[b]
    if st == BODY_FREE:
        return bodies.asleep[b] == AWAKE
    if st == BODY_FIXED:
        v = bodies.vel
        return v[b, 0] != 0.0 or v[b, 1] != 0.0 or v[b, 2] != 0.0
    return False


@njit
def is_still(bodies, b):
    """Body b neither moves nor can be moved this step: asleep, or fixed without velocity."""
    if bodies.asleep[b] == ASLEEP:
        return True
    return bodies.state[b] == BODY_FIXED and not is_moving(bodies, b)


@njit
def update_kinematics(bodies, spheres, nb):
    """Rotation matrices, space inverse inertia, angular velocity, sphere positions.

    Returns the largest squared sphere displacement since the last neighbour-list build.
    A sleeper is skipped: its quaternion and (zero) angular momentum have not changed since its
    derived state was last computed, and its displacement since the last build cannot grow (it
    is below skin/2, or the list would have been rebuilt).
    """
    b_state = bodies.state
    b_pos = bodies.pos
    b_angmom = bodies.angmom
    b_inertia = bodies.inertia
    b_invI = bodies.inv_inertia
    b_omega = bodies.omega
    s_local = spheres.local
    s_pos = spheres.pos
    s_pos_build = spheres.pos_build
    max_d2 = 0.0
    for b in range(nb):
        st = b_state[b]
        if st == BODY_INACTIVE or bodies.asleep[b] == ASLEEP:
            continue
        R = bodies.rot[b]
        q = bodies.quat[b]
        kept = bodies.rot_quat[b]
        # a free body whose quaternion is the one R and invI were made from keeps them (most
        # nuts of a heap at rest are held from turning: their L is exactly zero and the
        # integrator leaves q as it was). NaN in rot_quat: never made, or not for a free body.
        if not (st == BODY_FREE and q[0] == kept[0] and q[1] == kept[1] and q[2] == kept[2]
                and q[3] == kept[3]):
            quat_to_matrix(q, R)
            # invI = R diag(1/I) R^T; a fixed body has no inverse inertia (it feels no torque).
            # Three reciprocals, then products (18 divisions per body before: 33 -> 28 us a
            # step for 500 nuts, 2026-12-21).
            if st == BODY_FREE:
                i0 = 1.0 / b_inertia[b, 0]
                i1 = 1.0 / b_inertia[b, 1]
                i2 = 1.0 / b_inertia[b, 2]
                for k in range(4):
                    kept[k] = q[k]
            else:
                i0 = i1 = i2 = 0.0
                for k in range(4):
                    kept[k] = math.nan
            for r in range(3):  # symmetric: the lower triangle mirrors the upper one
                for c in range(r, 3):
                    acc = (R[r, 0] * R[c, 0] * i0 + R[r, 1] * R[c, 1] * i1
                           + R[r, 2] * R[c, 2] * i2)
                    b_invI[b, r, c] = acc
                    b_invI[b, c, r] = acc
        if st == BODY_FREE:
            for r in range(3):
                b_omega[b, r] = (
                    b_invI[b, r, 0] * b_angmom[b, 0]
                    + b_invI[b, r, 1] * b_angmom[b, 1]
                    + b_invI[b, r, 2] * b_angmom[b, 2]
                )
        px, py, pz = b_pos[b, 0], b_pos[b, 1], b_pos[b, 2]
        for s in range(bodies.first[b], bodies.first[b] + bodies.count[b]):
            lx, ly, lz = s_local[s, 0], s_local[s, 1], s_local[s, 2]
            x = px + R[0, 0] * lx + R[0, 1] * ly + R[0, 2] * lz
            y = py + R[1, 0] * lx + R[1, 1] * ly + R[1, 2] * lz
            z = pz + R[2, 0] * lx + R[2, 1] * ly + R[2, 2] * lz
            s_pos[s, 0] = x
            s_pos[s, 1] = y
            s_pos[s, 2] = z
            dx = x - s_pos_build[s, 0]
            dy = y - s_pos_build[s, 1]
            dz = z - s_pos_build[s, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 > max_d2:
                max_d2 = d2
    return max_d2

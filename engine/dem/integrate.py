"""Rigid-body integration: leapfrog translation and the NO_SQUISH free-rotor splitting for the
orientation (docs/engine.md, "Bodies and integration"), and the kinetic energy."""

from __future__ import annotations

import math

from engine.dem.contact import type_a_torque
from engine.dem.jit import njit
from engine.dem.state import ASLEEP, BODY_FIXED, BODY_FREE, BODY_INACTIVE


@njit
def _quat_mul_axis(q, axis, c, s):
    """q <- q * (c, s e_axis), c = cos(phi/2), s = sin(phi/2): a body-frame rotation by phi."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    if axis == 0:
        q[0] = w * c - x * s
        q[1] = x * c + w * s
        q[2] = y * c + z * s
        q[3] = z * c - y * s
    elif axis == 1:
        q[0] = w * c - y * s
        q[1] = x * c - z * s
        q[2] = y * c + w * s
        q[3] = z * c + x * s
    else:
        q[0] = w * c - z * s
        q[1] = x * c + y * s
        q[2] = y * c - x * s
        q[3] = z * c + w * s


@njit
def free_rotation(q, lx, ly, lz, inertia, dt):
    """Advance orientation q by dt under constant space angular momentum (free rigid rotor).

    (lx, ly, lz) is the body-frame angular momentum. Symmetric splitting of the rotor
    Hamiltonian into rotations about the principal axes, 1(h/2) 2(h/2) 3(h) 2(h/2) 1(h/2)
    (Dullweber, Leimkuhler & McLachlan 1997, "NO_SQUISH"): each sub-step is an exact rotation,
    so |L| is kept exactly and the energy error stays bounded (symplectic, second order).
    """
    for step in range(5):
        if step == 0 or step == 4:
            axis = 0
            h = 0.5 * dt
        elif step == 1 or step == 3:
            axis = 1
            h = 0.5 * dt
        else:
            axis = 2
            h = dt
        if axis == 0:
            l_axis = lx
        elif axis == 1:
            l_axis = ly
        else:
            l_axis = lz
        phi = h * l_axis / inertia[axis]
        # one sine and one cosine of the half angle serve both the quaternion and L
        ch = math.cos(0.5 * phi)
        sh = math.sin(0.5 * phi)
        c = ch * ch - sh * sh
        s = 2.0 * sh * ch
        # the body turns by +phi about its axis, so L (fixed in space) turns by -phi in it
        if axis == 0:
            y = ly
            z = lz
            ly = c * y + s * z
            lz = -s * y + c * z
        elif axis == 1:
            z = lz
            x = lx
            lz = c * z + s * x
            lx = -s * z + c * x
        else:
            x = lx
            y = ly
            lx = c * x + s * y
            ly = -s * x + c * y
        _quat_mul_axis(q, axis, ch, sh)
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for k in range(4):
        q[k] /= norm


@njit
def integrate(bodies, nb, gravity, dt, model):
    """Leapfrog step of every free body: v(t+dt/2), x(t+dt), L(t+dt/2), q(t+dt).

    gravity: 3-tuple, m/s2. The type A rolling moment (bodies.roll, a magnitude) is applied as
    the model's rolling_limit says (``contact.type_a_torque``). A fixed body moves with its
    prescribed velocity; a sleeping body stays where it is (velocity and angular momentum
    held at zero, engine/dem/sleep.py).
    """
    gx, gy, gz = gravity
    b_state = bodies.state
    b_pos = bodies.pos
    b_vel = bodies.vel
    b_force = bodies.force
    b_torque = bodies.torque
    b_angmom = bodies.angmom
    for b in range(nb):
        st = b_state[b]
        if st == BODY_INACTIVE:
            continue
        if st == BODY_FIXED:  # prescribed motion: carried along with its velocity
            for k in range(3):
                b_pos[b, k] += dt * b_vel[b, k]
            continue
        if bodies.asleep[b] == ASLEEP:
            continue
        im = bodies.invmass[b]
        b_vel[b, 0] += dt * (b_force[b, 0] * im + gx)
        b_vel[b, 1] += dt * (b_force[b, 1] * im + gy)
        b_vel[b, 2] += dt * (b_force[b, 2] * im + gz)
        for k in range(3):
            b_pos[b, k] += dt * b_vel[b, k]
        tx, ty, tz = type_a_torque(model, bodies, b, (b_torque[b, 0], b_torque[b, 1],
                                                      b_torque[b, 2]), dt)
        b_angmom[b, 0] += dt * tx
        b_angmom[b, 1] += dt * ty
        b_angmom[b, 2] += dt * tz
        # body-frame angular momentum R^T L
        R = bodies.rot[b]
        lx = R[0, 0] * b_angmom[b, 0] + R[1, 0] * b_angmom[b, 1] + R[2, 0] * b_angmom[b, 2]
        ly = R[0, 1] * b_angmom[b, 0] + R[1, 1] * b_angmom[b, 1] + R[2, 1] * b_angmom[b, 2]
        lz = R[0, 2] * b_angmom[b, 0] + R[1, 2] * b_angmom[b, 1] + R[2, 2] * b_angmom[b, 2]
        free_rotation(bodies.quat[b], lx, ly, lz, bodies.inertia[b], dt)


@njit
def kinetic_energy(bodies, nb):
    """Translational and rotational kinetic energy of the free bodies, J.

    Rotation: L . I^-1 L / 2 from the stored angular momentum (omega belongs to the start of
    the last step, L to its end, so their product is not an energy).
    """
    b_vel = bodies.vel
    b_angmom = bodies.angmom
    b_invI = bodies.inv_inertia
    et = 0.0
    er = 0.0
    for b in range(nb):
        if bodies.state[b] != BODY_FREE:
            continue
        v2 = b_vel[b, 0] ** 2 + b_vel[b, 1] ** 2 + b_vel[b, 2] ** 2
        et += 0.5 * v2 / bodies.invmass[b]
        for r in range(3):
            w_r = (b_invI[b, r, 0] * b_angmom[b, 0] + b_invI[b, r, 1] * b_angmom[b, 1]
                   + b_invI[b, r, 2] * b_angmom[b, 2])
            er += 0.5 * w_r * b_angmom[b, r]
    return et, er

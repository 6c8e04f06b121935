"""Rigid-body integration: leapfrog translation and the NO_SQUISH free-rotor splitting for the
orientation (docs/engine.md, "Bodies and integration"), and the kinetic energy."""

from __future__ import annotations

import math

from engine.dem.contact import type_a_torque
from engine.dem.jit import njit
from engine.dem.state import ASLEEP, BODY_FIXED, BODY_FREE, BODY_INACTIVE

# Below this half angle (rad) cos_sin sums Taylor series: the first omitted terms, x^10/10! and
# x^11/11!, are below 3e-20 of the result, far under the 1.1e-16 of a double's rounding.
# A nut's half angle per step is about 1e-3 (100 rad/s x 2.7e-5 s / 2).
SERIES_MAX = 0.05


@njit
def cos_sin(x):
    """(cos x, sin x): Taylor series up to x^9 for |x| <= SERIES_MAX, libm beyond. The two
    libm calls were half of ``free_rotation``'s time; the series agrees with them to within
    one rounding (tests/test_engine_motion.py)."""
    if abs(x) > SERIES_MAX:
        return math.cos(x), math.sin(x)
    x2 = x * x
    c = 1.0 - x2 * (1.0 / 2.0 - x2 * (1.0 / 24.0 - x2 * (1.0 / 720.0 - x2 * (1.0 / 40320.0))))
    s = x * (1.0 - x2 * (1.0 / 6.0 - x2 * (1.0 / 120.0 - x2 * (1.0 / 5040.0
                                                            - x2 * (1.0 / 362880.0)))))
    return c, s


@njit
def _substep(axis, h, inv_i, lx, ly, lz, qw, qx, qy, qz):
    """One exact rotation of the body by phi = h L_axis / I_axis about its principal axis:
    returns the body-frame L (turned by -phi: it is fixed in space) and q * (cos phi/2,
    sin phi/2 e_axis), all as scalars (a quaternion kept in an array made each sub-step wait
    for its store to be read back)."""
    if axis == 0:
        l_axis = lx
    elif axis == 1:
        l_axis = ly
    else:
        l_axis = lz
    # one sine and one cosine of the half angle serve both the quaternion and L
    ch, sh = cos_sin(0.5 * (h * l_axis * inv_i))
    c = ch * ch - sh * sh
    s = 2.0 * sh * ch
    if axis == 0:
        return (lx, c * ly + s * lz, -s * ly + c * lz,
                qw * ch - qx * sh, qx * ch + qw * sh, qy * ch + qz * sh, qz * ch - qy * sh)
    if axis == 1:
        return (-s * lz + c * lx, ly, c * lz + s * lx,
                qw * ch - qy * sh, qx * ch - qz * sh, qy * ch + qw * sh, qz * ch + qx * sh)
    return (c * lx + s * ly, -s * lx + c * ly, lz,
            qw * ch - qz * sh, qx * ch + qy * sh, qy * ch - qx * sh, qz * ch + qw * sh)


# the NO_SQUISH sequence: axis and fraction of dt of each sub-rotation
_AXES = (0, 1, 2, 1, 0)
_FRACTIONS = (0.5, 0.5, 1.0, 0.5, 0.5)


@njit
def _store_normalised(q, qw, qx, qy, qz):
    norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    q[0] = qw / norm
    q[1] = qx / norm
    q[2] = qy / norm
    q[3] = qz / norm


@njit
def free_rotation(q, lx, ly, lz, inv_inertia, dt):
    """Advance orientation q by dt under constant space angular momentum (free rigid rotor).

    (lx, ly, lz) is the body-frame angular momentum, inv_inertia the 3-tuple 1/I of the
    principal moments. Symmetric splitting of the rotor Hamiltonian into rotations about the
    principal axes, 1(h/2) 2(h/2) 3(h) 2(h/2) 1(h/2) (Dullweber, Leimkuhler & McLachlan 1997,
    "NO_SQUISH"): each sub-step is an exact rotation, so |L| is kept exactly and the energy
    error stays bounded (symplectic, second order).
    """
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    for k in range(5):
        axis = _AXES[k]
        lx, ly, lz, qw, qx, qy, qz = _substep(axis, _FRACTIONS[k] * dt, inv_inertia[axis],
                                              lx, ly, lz, qw, qx, qy, qz)
    _store_normalised(q, qw, qx, qy, qz)


@njit
def free_rotation_pair(q, la, inv_a, p, lb, inv_b, dt):
    """``free_rotation`` of two bodies at once (orientations q and p, body-frame angular
    momenta la and lb as 3-tuples), the same arithmetic for each: a rotor's five sub-steps
    form one chain of dependent operations, and two independent chains side by side keep the
    processor busy while each waits (the same results to the bit as one at a time)."""
    aw, ax, ay, az = q[0], q[1], q[2], q[3]
    bw, bx, by, bz = p[0], p[1], p[2], p[3]
    l0, l1, l2 = la
    m0, m1, m2 = lb
    for k in range(5):
        axis = _AXES[k]
        h = _FRACTIONS[k] * dt
        l0, l1, l2, aw, ax, ay, az = _substep(axis, h, inv_a[axis], l0, l1, l2, aw, ax, ay, az)
        m0, m1, m2, bw, bx, by, bz = _substep(axis, h, inv_b[axis], m0, m1, m2, bw, bx, by, bz)
    _store_normalised(q, aw, ax, ay, az)
    _store_normalised(p, bw, bx, by, bz)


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
    b_inertia = bodies.inertia
    waiting = -1
    w_l = (0.0, 0.0, 0.0)
    w_inv = (1.0, 1.0, 1.0)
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
        if b_angmom[b, 0] == 0.0 and b_angmom[b, 1] == 0.0 and b_angmom[b, 2] == 0.0:
            # held from turning (type A at rest leaves L exactly zero): every sub-rotation is
            # by an angle of exactly 0 (cos 1, sin 0), so q only gets its normalisation, the
            # same to the bit as the five sub-steps would give
            q = bodies.quat[b]
            _store_normalised(q, q[0], q[1], q[2], q[3])
            continue
        # body-frame angular momentum R^T L
        R = bodies.rot[b]
        lx = R[0, 0] * b_angmom[b, 0] + R[1, 0] * b_angmom[b, 1] + R[2, 0] * b_angmom[b, 2]
        ly = R[0, 1] * b_angmom[b, 0] + R[1, 1] * b_angmom[b, 1] + R[2, 1] * b_angmom[b, 2]
        lz = R[0, 2] * b_angmom[b, 0] + R[1, 2] * b_angmom[b, 1] + R[2, 2] * b_angmom[b, 2]
        inv = (1.0 / b_inertia[b, 0], 1.0 / b_inertia[b, 1], 1.0 / b_inertia[b, 2])
        # rotors go two at a time (free_rotation_pair); an odd one waits for the next
        if waiting < 0:
            waiting = b
            w_l = (lx, ly, lz)
            w_inv = inv
        else:
            free_rotation_pair(bodies.quat[waiting], w_l, w_inv, bodies.quat[b], (lx, ly, lz),
                               inv, dt)
            waiting = -1
    if waiting >= 0:
        free_rotation(bodies.quat[waiting], w_l[0], w_l[1], w_l[2], w_inv, dt)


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

"""The contact law's sub-models: one small kernel per variant of each slot.

Slots and variants are those of ``engine.dem.materials.MODEL_TABLE``; which variant runs is
decided in one place, ``engine.dem.contact.contact`` (and ``contact.type_a_torque`` for the
rolling limit, which acts in the integrator). These kernels only compute: they take scalars,
3-tuples and, where a variant keeps history or adds torque, the array it writes; none reads a
model id. Conventions: n points from the other body (or the wall) to body a; vr is the velocity
of a's contact point relative to the other's; forces are those on a. Formulas: EDEM's Hertz-
Mindlin no-slip (docs/engine.md, "Contact law").
"""

from __future__ import annotations

import math
from collections import namedtuple

from engine.dem.jit import njit

SQRT_5_6 = math.sqrt(5.0 / 6.0)

# The per-contact record the slots share, built once per contact by ``contact.contact``: the
# bodies (b < 0: a wall), the unit normal n (3-tuple, from the other side to a), the overlap d,
# m, the effective radius R* and mass m* (kg).
Contact = namedtuple("Contact", ["a", "b", "n", "overlap", "r_star", "m_star"])

# ----------------------------------------------------------------------------- normal


@njit
def normal_hertz(overlap, sqrt_rd, vn, e_star, beta, m_star):
    """Hertz spring 4/3 E* sqrt(R* d) d plus damping -2 sqrt(5/6) beta sqrt(S_n m*) v_n.

    sqrt_rd = sqrt(R* d). Returns (F_n, S_n): the signed normal force magnitude (positive =
    repulsive; the tensile tail at the end of a contact is kept) and the normal stiffness
    S_n = 2 E* sqrt(R* d).
    """
    sn = 2.0 * e_star * sqrt_rd
    f_el = (4.0 / 3.0) * e_star * sqrt_rd * overlap
    # beta <= 0, so the damping coefficient c_n is >= 0
    c_n = -2.0 * SQRT_5_6 * beta * math.sqrt(sn * m_star)
    return f_el - c_n * vn, sn


@njit
def normal_hertz_clipped(overlap, sqrt_rd, vn, e_star, beta, m_star):
    """As ``normal_hertz``, with F_n clipped at zero (no tensile tail)."""
    fn, sn = normal_hertz(overlap, sqrt_rd, vn, e_star, beta, m_star)
    if fn < 0.0:
        fn = 0.0
    return fn, sn


# ----------------------------------------------------------------------------- cohesion


@njit
def cohesion_off(fn, overlap, r_star, k_coh):
    """No cohesion: F_n unchanged."""
    return fn


@njit
def cohesion_sjkr(fn, overlap, r_star, k_coh):
    """Simplified JKR: attraction k * contact area, area = pi a^2 with a^2 = R* d (Hertz)."""
    return fn - k_coh * math.pi * r_star * overlap


# ----------------------------------------------------------------------------- tangential


@njit
def tangential_off():
    """Frictionless: no tangential force, no history."""
    return 0.0, 0.0, 0.0


@njit
def tangential_mindlin(n, vr, vn, xi_old, sqrt_rd, g_star, beta, m_star, dt):
    """The trial state of the no-slip Mindlin spring, before the Coulomb cap.

    xi_old: the accumulated tangential displacement (3-tuple, m). Returns (xi, vt, S_t, c_t):
    xi advanced by vt dt and projected onto the current tangent plane (so it rotates with the
    contact), the tangential relative velocity, the stiffness S_t = 8 G* sqrt(R* d) and the
    damping coefficient c_t = -2 sqrt(5/6) beta sqrt(S_t m*) (>= 0).
    """
    nx, ny, nz = n
    vtx = vr[0] - vn * nx
    vty = vr[1] - vn * ny
    vtz = vr[2] - vn * nz
    xx = xi_old[0] + vtx * dt
    xy = xi_old[1] + vty * dt
    xz = xi_old[2] + vtz * dt
    xn = xx * nx + xy * ny + xz * nz  # keep xi in the current tangent plane
    xx -= xn * nx
    xy -= xn * ny
    xz -= xn * nz
    st = 8.0 * g_star * sqrt_rd
    c_t = -2.0 * SQRT_5_6 * beta * math.sqrt(st * m_star)
    return (xx, xy, xz), (vtx, vty, vtz), st, c_t


@njit
def coulomb_total(xi, vt, st, c_t, limit):
    """Coulomb cap on the spring + damping force (EDEM): |F_t| <= limit = mu_s |F_n|.

    Returns (F_t, xi): when sliding the spring is truncated to carry the capped force.
    """
    xx, xy, xz = xi
    tx = -st * xx - c_t * vt[0]
    ty = -st * xy - c_t * vt[1]
    tz = -st * xz - c_t * vt[2]
    mag = math.sqrt(tx * tx + ty * ty + tz * tz)
    if mag > limit:
        sc = limit / mag
        tx *= sc
        ty *= sc
        tz *= sc
        xx = -tx / st
        xy = -ty / st
        xz = -tz / st
    return (tx, ty, tz), (xx, xy, xz)


@njit
def coulomb_spring(xi, vt, st, c_t, limit):
    """Coulomb cap on the spring force only; damping added only while sticking (LIGGGHTS'
    ``tangential history``). Returns (F_t, xi)."""
    xx, xy, xz = xi
    sx = -st * xx
    sy = -st * xy
    sz = -st * xz
    mag = math.sqrt(sx * sx + sy * sy + sz * sz)
    if mag > limit:
        sc = limit / mag
        tx = sx * sc
        ty = sy * sc
        tz = sz * sc
        xx = -tx / st
        xy = -ty / st
        xz = -tz / st
    else:
        tx = sx - c_t * vt[0]
        ty = sy - c_t * vt[1]
        tz = sz - c_t * vt[2]
    return (tx, ty, tz), (xx, xy, xz)


# ----------------------------------------------------------------------------- rolling lever


@njit
def lever_com(ra, rb, ri, rj, r_star):
    """Type A lever of each body: |contact point - centre of mass| (EDEM's definition)."""
    return (math.sqrt(ra[0] * ra[0] + ra[1] * ra[1] + ra[2] * ra[2]),
            math.sqrt(rb[0] * rb[0] + rb[1] * rb[1] + rb[2] * rb[2]))


@njit
def lever_element(ra, rb, ri, rj, r_star):
    """Type A lever of each body: its element sphere's radius."""
    return ri, rj


@njit
def lever_reduced(ra, rb, ri, rj, r_star):
    """Type A lever of both bodies: R* (LIGGGHTS cdt's arm)."""
    return r_star, r_star


# ----------------------------------------------------------------------------- rolling


@njit
def rolling_off():
    """No rolling resistance."""


@njit
def rolling_type_a(roll, c, mu_r, afn, lever_a, lever_b):
    """EDEM type A: adds the moment magnitude mu_r |F_n| L to each body's sum roll[a], roll[b]
    (none for a wall); the integrator applies it against the body's own angular velocity and
    limits it (``contact.type_a_torque``)."""
    roll[c.a] += mu_r * afn * lever_a
    if c.b >= 0:
        roll[c.b] += mu_r * afn * lever_b


@njit
def rolling_relative(bodies, c, mu_r, afn, dt):
    """Constant torque -mu_r |F_n| R* along the relative angular velocity (LIGGGHTS cdt), on a
    and its reaction on b (b < 0: a wall). Limited so that one step cannot reverse the relative
    rotation: M <= |w_rel| / (dt u.(I_a^-1 + I_b^-1).u)."""
    a = c.a
    b = c.b
    w = bodies.omega
    inv_i = bodies.inv_inertia
    torque = bodies.torque
    wx = w[a, 0]
    wy = w[a, 1]
    wz = w[a, 2]
    if b >= 0:
        wx -= w[b, 0]
        wy -= w[b, 1]
        wz -= w[b, 2]
    wm = math.sqrt(wx * wx + wy * wy + wz * wz)
    if wm == 0.0:
        return
    ux = wx / wm
    uy = wy / wm
    uz = wz / wm
    denom = 0.0
    for r in range(3):
        u_r = ux if r == 0 else (uy if r == 1 else uz)
        for k in range(3):
            u_c = ux if k == 0 else (uy if k == 1 else uz)
            inv = inv_i[a, r, k]
            if b >= 0:
                inv += inv_i[b, r, k]
            denom += u_r * inv * u_c
    m = mu_r * afn * c.r_star
    if denom > 0.0:
        m_max = wm / (dt * denom)
        if m > m_max:
            m = m_max
    torque[a, 0] -= m * ux
    torque[a, 1] -= m * uy
    torque[a, 2] -= m * uz
    if b >= 0:
        torque[b, 0] += m * ux
        torque[b, 1] += m * uy
        torque[b, 2] += m * uz


@njit
def rolling_epsd(bodies, c, sn, mu_r, afn, i_rel, eta_r, roll, h, dt):
    """EDEM type C (Ai et al. 2011): rolling spring k_r = 2.25 S_n mu_r^2 R*^2 on the relative
    rolling rotation (twist removed), history roll[h], capped at mu_r |F_n| R*; viscous part
    eta_r 2 sqrt(I_r k_r) while not fully mobilised. i_rel: the contact's rolling inertia I_r.
    On a and its reaction on b (b < 0: a wall).
    """
    a = c.a
    b = c.b
    r_star = c.r_star
    w = bodies.omega
    torque = bodies.torque
    nx, ny, nz = c.n
    wx = w[a, 0]
    wy = w[a, 1]
    wz = w[a, 2]
    if b >= 0:
        wx -= w[b, 0]
        wy -= w[b, 1]
        wz -= w[b, 2]
    wn = wx * nx + wy * ny + wz * nz  # the twisting part is not rolling
    wx -= wn * nx
    wy -= wn * ny
    wz -= wn * nz
    kr = 2.25 * sn * mu_r * mu_r * r_star * r_star
    mx = roll[h, 0] - kr * wx * dt
    my = roll[h, 1] - kr * wy * dt
    mz = roll[h, 2] - kr * wz * dt
    mn = mx * nx + my * ny + mz * nz
    mx -= mn * nx
    my -= mn * ny
    mz -= mn * nz
    m_lim = mu_r * afn * r_star
    mag = math.sqrt(mx * mx + my * my + mz * mz)
    dx = 0.0
    dy = 0.0
    dz = 0.0
    if mag > m_lim:
        sc = m_lim / mag
        mx *= sc
        my *= sc
        mz *= sc
    else:
        cr = eta_r * 2.0 * math.sqrt(i_rel * kr)
        dx = -cr * wx
        dy = -cr * wy
        dz = -cr * wz
    roll[h, 0] = mx
    roll[h, 1] = my
    roll[h, 2] = mz
    torque[a, 0] += mx + dx
    torque[a, 1] += my + dy
    torque[a, 2] += mz + dz
    if b >= 0:
        torque[b, 0] -= mx + dx
        torque[b, 1] -= my + dy
        torque[b, 2] -= mz + dz


# ----------------------------------------------------------------------------- rolling limit


@njit
def rolling_limit_none(omega, m, t):
    """EDEM's raw type A torque -M omega_hat (none on a body that does not turn), chatter
    included. omega, t: the body's angular velocity and this step's other torque (3-tuples).
    Returns the total torque."""
    tx, ty, tz = t
    ux, uy, uz = omega
    wm = math.sqrt(ux * ux + uy * uy + uz * uz)
    if wm > 0.0:
        tx -= m * ux / wm
        ty -= m * uy / wm
        tz -= m * uz / wm
    return tx, ty, tz


@njit
def _no_reversal_cap(m, w_u, u, inv_i, dt):
    """The moment m limited so that within one step it can at most bring w_u, the angular
    velocity along the unit vector u after the step without it, to zero (0 if w_u <= 0).
    Shared by ``rolling_limit_step`` and ``rolling_limit_implicit``."""
    ux, uy, uz = u
    iuu = 0.0
    for r in range(3):
        u_r = ux if r == 0 else (uy if r == 1 else uz)
        iuu += u_r * (inv_i[r, 0] * ux + inv_i[r, 1] * uy + inv_i[r, 2] * uz)
    m_max = w_u / (dt * iuu) if w_u > 0.0 else 0.0
    if m > m_max:
        return m_max
    return m


@njit
def rolling_limit_step(omega, inv_i, angmom, m, t, dt):
    """Type A moment M against the angular velocity direction, limited so that within one step
    it can at most bring the angular velocity along that direction to zero, never reverse it.
    When the body does not turn it acts against the direction this step's other torques would
    start it turning, up to the same limit, so a body at rest stays at rest while the torque
    on it is below M. inv_i: the body's space inverse inertia (3,3); angmom: its angular
    momentum (3-tuple). Returns the total torque."""
    tx, ty, tz = t
    ux, uy, uz = omega
    wm = math.sqrt(ux * ux + uy * uy + uz * uz)
    if wm == 0.0:
        # at rest: the direction this step's other torques would start it turning
        ux = inv_i[0, 0] * tx + inv_i[0, 1] * ty + inv_i[0, 2] * tz
        uy = inv_i[1, 0] * tx + inv_i[1, 1] * ty + inv_i[1, 2] * tz
        uz = inv_i[2, 0] * tx + inv_i[2, 1] * ty + inv_i[2, 2] * tz
        wm = math.sqrt(ux * ux + uy * uy + uz * uz)
    if wm > 0.0:
        ux /= wm
        uy /= wm
        uz /= wm
        # angular velocity along u after this step without rolling resistance
        lx = angmom[0] + dt * tx
        ly = angmom[1] + dt * ty
        lz = angmom[2] + dt * tz
        w_u = 0.0
        for r in range(3):
            u_r = ux if r == 0 else (uy if r == 1 else uz)
            w_u += u_r * (inv_i[r, 0] * lx + inv_i[r, 1] * ly + inv_i[r, 2] * lz)
        m = _no_reversal_cap(m, w_u, (ux, uy, uz), inv_i, dt)
        tx -= m * ux
        ty -= m * uy
        tz -= m * uz
    return tx, ty, tz


@njit
def rolling_limit_implicit(inv_i, angmom, m, t, dt):
    """Type A moment M stepped implicitly (backward Euler of the set-valued law): at rest the
    moment is any torque up to M, as static friction is any force up to mu_s F_n. If a moment
    of at most M can bring the body's angular momentum to zero this step (|L + dt T| <= M dt),
    it does, and the body stops; otherwise M acts against the angular velocity the body would
    have without it, limited (``_no_reversal_cap``) so that it never reverses it. An
    explicit step applies the full M along a direction that flips every step at rest, and the
    body creeps by about M dt / I (docs/engine.md). inv_i: the body's space inverse inertia
    (3,3); angmom: its angular momentum (3-tuple). Returns the total torque."""
    tx, ty, tz = t
    lx = angmom[0] + dt * tx
    ly = angmom[1] + dt * ty
    lz = angmom[2] + dt * tz
    l_mag = math.sqrt(lx * lx + ly * ly + lz * lz)
    if l_mag <= m * dt:
        return -angmom[0] / dt, -angmom[1] / dt, -angmom[2] / dt
    ux = inv_i[0, 0] * lx + inv_i[0, 1] * ly + inv_i[0, 2] * lz
    uy = inv_i[1, 0] * lx + inv_i[1, 1] * ly + inv_i[1, 2] * lz
    uz = inv_i[2, 0] * lx + inv_i[2, 1] * ly + inv_i[2, 2] * lz
    wm = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux /= wm
    uy /= wm
    uz /= wm
    m = _no_reversal_cap(m, wm, (ux, uy, uz), inv_i, dt)
    return tx - m * ux, ty - m * uy, tz - m * uz

"""The contact law: the one place where sub-model variants are chosen by id.

A contact, sphere-sphere or sphere-wall, is computed by :func:`contact` as a fixed sequence of
slots: kinematics -> normal -> cohesion -> tangential (with its Coulomb cap) -> rolling (with
its lever). Each slot's variants are small kernels in ``engine.dem.submodels``; the id
comparisons below are the only place that picks one (``engine.dem.materials.MODEL_TABLE`` holds
the names and ids). The type A rolling limit acts in the integrator, which asks
:func:`type_a_torque` here. Adding a variant: a row in ``MODEL_TABLE`` (at the end of its slot),
its id constant there, a kernel in ``submodels``, a branch here, a test in
tests/test_engine_variants.py.
"""

from __future__ import annotations

import math
from collections import namedtuple

from engine.dem.jit import njit, njit_inline
from engine.dem.kinematics import is_still, point_velocity
from engine.dem.materials import (
    COHESION_OFF,
    COHESION_SJKR_NET,
    COULOMB_TOTAL,
    NORMAL_HERTZ,
    ROLLING_LEVER_COM,
    ROLLING_LEVER_ELEMENT,
    ROLLING_LIMIT_IMPLICIT,
    ROLLING_LIMIT_NONE,
    ROLLING_OFF,
    ROLLING_RELATIVE,
    ROLLING_TYPE_A,
    TANGENTIAL_MINDLIN,
)
from engine.dem.submodels import (
    Contact,
    cohesion_off,
    cohesion_sjkr,
    coulomb_spring,
    coulomb_total,
    lever_com,
    lever_element,
    lever_reduced,
    normal_hertz,
    normal_hertz_clipped,
    rolling_epsd,
    rolling_limit_implicit,
    rolling_limit_none,
    rolling_limit_step,
    rolling_off,
    rolling_relative,
    rolling_type_a,
    tangential_mindlin,
    tangential_off,
)

# What body a touches: another clump's sphere (body >= 0, its radius and material; vel unused,
# the point velocity comes from the body) or a wall (body -1, radius = a's own, the wall's
# material and prescribed velocity, m/s).
Other = namedtuple("Other", ["body", "radius", "type", "vel"])


@njit
def apply_force(bodies, b, f, cx, cy, cz, sign):
    """Add force sign*f at the contact point c to body b, with its torque about the COM."""
    fx = f[0] * sign
    fy = f[1] * sign
    fz = f[2] * sign
    rx = cx - bodies.pos[b, 0]
    ry = cy - bodies.pos[b, 1]
    rz = cz - bodies.pos[b, 2]
    force = bodies.force
    torque = bodies.torque
    force[b, 0] += fx
    force[b, 1] += fy
    force[b, 2] += fz
    torque[b, 0] += ry * fz - rz * fy
    torque[b, 1] += rz * fx - rx * fz
    torque[b, 2] += rx * fy - ry * fx


@njit_inline
def contact(bodies, spheres, tables, model, dt, i, other, n, overlap, hist, roll, h):
    """Force and torques of one contact of sphere i (body a) with ``other``; adds them to the
    bodies' accumulators (the reaction to a's partner unless it is a wall).

    n (3-tuple) points from the other side to sphere i; overlap d > 0, m. hist[h] (tangential
    displacement xi) and roll[h] (type C rolling moment) are this contact's history rows,
    updated in place. R* uses the element radii (a wall is flat: R* = R), m* the clump masses.
    """
    a = spheres.body[i]
    b = other.body
    ri = spheres.radius[i]
    rj = other.radius
    if b >= 0:
        r_star = ri * rj / (ri + rj)
        m_star = 1.0 / (bodies.invmass[a] + bodies.invmass[b])
    else:
        r_star = ri
        m_star = 1.0 / bodies.invmass[a]
    nx, ny, nz = n
    # kinematics: contact point in the middle of the overlap, relative velocity of the points
    off = ri - 0.5 * overlap
    cx = spheres.pos[i, 0] - off * nx
    cy = spheres.pos[i, 1] - off * ny
    cz = spheres.pos[i, 2] - off * nz
    ra = (cx - bodies.pos[a, 0], cy - bodies.pos[a, 1], cz - bodies.pos[a, 2])
    va = point_velocity(bodies, a, ra[0], ra[1], ra[2])
    if b >= 0:
        rb = (cx - bodies.pos[b, 0], cy - bodies.pos[b, 1], cz - bodies.pos[b, 2])
        vb = point_velocity(bodies, b, rb[0], rb[1], rb[2])
    else:
        rb = ra
        vb = other.vel
    vr = (va[0] - vb[0], va[1] - vb[1], va[2] - vb[2])
    c = Contact(a, b, n, overlap, r_star, m_star)
    ta = spheres.type[i]
    tb = other.type
    sqrt_rd = math.sqrt(r_star * overlap)
    vn = vr[0] * nx + vr[1] * ny + vr[2] * nz

    # normal
    e_star = tables.e_star[ta, tb]
    beta = tables.beta[ta, tb]
    if model.normal == NORMAL_HERTZ:
        fn, sn = normal_hertz(overlap, sqrt_rd, vn, e_star, beta, m_star)
    else:
        fn, sn = normal_hertz_clipped(overlap, sqrt_rd, vn, e_star, beta, m_star)

    # cohesion; the Coulomb and rolling caps below see fn_cap: the Hertz force before the
    # attraction (sjkr) or the net force (sjkr_net)
    fn_cap = fn
    if model.cohesion == COHESION_OFF:
        fn = cohesion_off(fn, overlap, r_star, tables.k_coh[ta, tb])
    else:
        fn = cohesion_sjkr(fn, overlap, r_star, tables.k_coh[ta, tb])
        if model.cohesion == COHESION_SJKR_NET:
            fn_cap = fn
    f = (fn * nx, fn * ny, fn * nz)

    # tangential, with its Coulomb cap
    if model.tangential == TANGENTIAL_MINDLIN:
        xi, vt, st, c_t = tangential_mindlin(
            n, vr, vn, (hist[h, 0], hist[h, 1], hist[h, 2]), sqrt_rd, tables.g_star[ta, tb],
            beta, m_star, dt,
        )
        limit = tables.mu_s[ta, tb] * abs(fn_cap)
        if model.coulomb == COULOMB_TOTAL:
            t, xi = coulomb_total(xi, vt, st, c_t, limit)
        else:
            t, xi = coulomb_spring(xi, vt, st, c_t, limit)
        hist[h, 0] = xi[0]
        hist[h, 1] = xi[1]
        hist[h, 2] = xi[2]
    else:
        t = tangential_off()
    f = (f[0] + t[0], f[1] + t[1], f[2] + t[2])
    apply_force(bodies, a, f, cx, cy, cz, 1.0)
    if b >= 0:
        apply_force(bodies, b, f, cx, cy, cz, -1.0)

    # rolling, with its lever
    mu_r = tables.mu_r[ta, tb]
    if model.rolling == ROLLING_OFF or mu_r <= 0.0:
        rolling_off()
        return
    afn = abs(fn_cap)
    if model.rolling == ROLLING_TYPE_A:
        rj_lever = rj if b >= 0 else ri  # a wall: the element lever is a's own radius
        if model.rolling_lever == ROLLING_LEVER_COM:
            la, lb = lever_com(ra, rb, ri, rj_lever, r_star)
        elif model.rolling_lever == ROLLING_LEVER_ELEMENT:
            la, lb = lever_element(ra, rb, ri, rj_lever, r_star)
        else:
            la, lb = lever_reduced(ra, rb, ri, rj_lever, r_star)
        rolling_type_a(bodies.roll, c, mu_r, afn, la, lb)
    elif model.rolling == ROLLING_RELATIVE:
        rolling_relative(bodies, c, mu_r, afn, dt)
    else:
        # I_r: each element as a solid sphere of its clump's mass about the contact point,
        # I + m r^2 = 1.4 m r^2 (Ai et al. 2011); a fixed body counts as infinitely heavy
        if b >= 0:
            im_a = bodies.invmass[a]
            im_b = bodies.invmass[b]
            ir_a = 1.4 * ri * ri / im_a if im_a > 0.0 else 1e300
            ir_b = 1.4 * rj * rj / im_b if im_b > 0.0 else 1e300
            i_rel = 1.0 / (1.0 / ir_a + 1.0 / ir_b)
        else:
            i_rel = 1.4 * ri * ri * m_star
        rolling_epsd(bodies, c, sn, mu_r, afn, i_rel, model.epsd_damping_ratio, roll, h, dt)


@njit_inline
def type_a_torque(model, bodies, b, t, dt):
    """Body b's torque this step (3-tuple t, from its contacts) with its summed type A rolling
    moment bodies.roll[b] applied as the rolling_limit slot says. Called by the integrator."""
    m = bodies.roll[b]
    if m <= 0.0:
        return t
    omega = (bodies.omega[b, 0], bodies.omega[b, 1], bodies.omega[b, 2])
    if model.rolling_limit == ROLLING_LIMIT_NONE:
        return rolling_limit_none(omega, m, t)
    angmom = (bodies.angmom[b, 0], bodies.angmom[b, 1], bodies.angmom[b, 2])
    if model.rolling_limit == ROLLING_LIMIT_IMPLICIT:
        return rolling_limit_implicit(bodies.inv_inertia[b], angmom, m, t, dt)
    return rolling_limit_step(omega, bodies.inv_inertia[b], angmom, m, t, dt)


@njit
def clear_history(hist, roll, h):
    """A separated contact forgets its history (docs/engine.md); read first, since most rows
    have none to drop and a write would touch memory for nothing."""
    if hist[h, 0] != 0.0 or hist[h, 1] != 0.0 or hist[h, 2] != 0.0:
        hist[h, 0] = 0.0
        hist[h, 1] = 0.0
        hist[h, 2] = 0.0
    if roll[h, 0] != 0.0 or roll[h, 1] != 0.0 or roll[h, 2] != 0.0:
        roll[h, 0] = 0.0
        roll[h, 1] = 0.0
        roll[h, 2] = 0.0


@njit
def pair_forces(bodies, spheres, pairs, tables, model, n_pairs, dt, sleeping):
    """Forces of all sphere-sphere contacts in the Verlet list. Returns the contact count.

    With ``sleeping`` (sleeping bodies enabled), a pair whose two bodies are both still (asleep,
    or fixed at rest, one of them asleep) is skipped: neither side moves, so its force and
    history stay as they are (engine/dem/sleep.py). Without it no body sleeps, and the pair's
    bodies are not even looked up unless its spheres touch (10 % of this loop on a 500-nut pile).
    """
    s_pos = spheres.pos
    asleep = bodies.asleep
    live = pairs.live
    n_contacts = 0
    for k in range(n_pairs):
        i = pairs.i[k]
        j = pairs.j[k]
        if sleeping:
            a = spheres.body[i]
            b = spheres.body[j]
            if asleep[a] + asleep[b] > 0 and is_still(bodies, a) and is_still(bodies, b):
                continue
        dx = s_pos[i, 0] - s_pos[j, 0]
        dy = s_pos[i, 1] - s_pos[j, 1]
        dz = s_pos[i, 2] - s_pos[j, 2]
        ri = spheres.radius[i]
        rj = spheres.radius[j]
        rsum = ri + rj
        d2 = dx * dx + dy * dy + dz * dz
        if d2 >= rsum * rsum:
            if live[k]:  # separated: its history is dropped
                clear_history(pairs.hist, pairs.roll, k)
                live[k] = 0
            continue
        n_contacts += 1
        live[k] = 1
        dist = math.sqrt(d2)
        inv = 1.0 / dist
        n = (dx * inv, dy * inv, dz * inv)
        other = Other(spheres.body[j], rj, spheres.type[j], (0.0, 0.0, 0.0))
        contact(bodies, spheres, tables, model, dt, i, other, n, rsum - dist, pairs.hist,
                pairs.roll, k)
    return n_contacts

"""Numba kernels of the DEM step: kinematics, neighbour lists, contact law, walls, integration.

Private functions: they take only arrays and scalars. ``engine.dem.simulation.Simulation`` owns
the arrays, validates inputs and calls :func:`run_steps`. SI units throughout.

Layout
------
Bodies (rigid clumps; capacity NB)
    b_pos (NB,3) centre of mass; b_vel (NB,3); b_quat (NB,4) unit quaternion (w,x,y,z) from the
    body (principal-axis) frame to space; b_angmom (NB,3) space-frame angular momentum;
    b_omega (NB,3) space-frame angular velocity (derived); b_invmass (NB,) (0 for a fixed body);
    b_inertia (NB,3) principal moments; b_state (NB,) 0 inactive, 1 free, 2 fixed (moves with its
    velocity, feels nothing); b_first, b_count (NB,) its contiguous sphere range;
    b_force, b_torque (NB,3) and b_roll (NB,) accumulators; b_rot (NB,3,3) and b_invI (NB,3,3)
    rotation matrix and space-frame inverse inertia (derived).
Spheres (elements; capacity NS)
    s_local (NS,3) centre in the body frame; s_radius; s_type (material index); s_body;
    s_pos (NS,3) space position (derived); s_pos_build (NS,3) position at the last list build;
    s_wall_hist, s_wall_roll (NS*NW,3) tangential / rolling history against each wall.
Pairs (Verlet list; capacity NP), sorted by key = i * NS + j with i < j
    p_i, p_j, p_key, p_hist (NP,3) tangential displacement xi, p_roll (NP,3) rolling moment
    (type C only).
Walls (NW)
    w_kind 0 plane / 1 finite open cylinder; w_point (plane point, or cylinder base centre);
    w_dir (plane normal into the domain, or cylinder axis); w_radius (plane extent radius about
    its point, inf for unbounded; cylinder radius); w_length (cylinder length along the axis);
    w_vel (NW,3) prescribed velocity; w_type material; w_active.
Tables (NT,NT): e_star, g_star, beta, mu_s, mu_r, k_coh (``materials.PairTables``).
models (7,) int: normal, tangential, coulomb, rolling, rolling_lever, cohesion, rolling_limit
    ids (``materials.MODEL_CHOICES`` order).
"""

from __future__ import annotations

import math

import numpy as np

from engine.dem.jit import njit

# model ids (positions in materials.MODEL_CHOICES)
NORMAL_HERTZ, NORMAL_CLIPPED = 0, 1
TANGENTIAL_MINDLIN, TANGENTIAL_OFF = 0, 1
COULOMB_TOTAL, COULOMB_SPRING = 0, 1
ROLLING_TYPE_A, ROLLING_RELATIVE, ROLLING_EPSD, ROLLING_OFF = 0, 1, 2, 3
LEVER_COM, LEVER_ELEMENT, LEVER_REDUCED = 0, 1, 2
COHESION_OFF, COHESION_SJKR = 0, 1
LIMIT_STEP, LIMIT_NONE = 0, 1

WALL_PLANE, WALL_CYLINDER = 0, 1

# status codes returned by run_steps in stats[STAT_STATUS]
STATUS_OK, STATUS_PAIR_OVERFLOW = 0, 1
# stats slots
STAT_NPAIRS, STAT_REBUILDS, STAT_NEED_REBUILD, STAT_STATUS, STAT_NCONTACTS = 0, 1, 2, 3, 4

SQRT_5_6 = math.sqrt(5.0 / 6.0)


# ----------------------------------------------------------------------------- kinematics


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
def update_kinematics(
    b_state, b_pos, b_quat, b_angmom, b_inertia, b_first, b_count, b_rot, b_invI, b_omega,
    s_local, s_pos, s_pos_build, nb,
):
    """Rotation matrices, space inverse inertia, angular velocity, sphere positions.

    Returns the largest squared sphere displacement since the last neighbour-list build.
    """
    max_d2 = 0.0
    for b in range(nb):
        st = b_state[b]
        if st == 0:
            continue
        R = b_rot[b]
        quat_to_matrix(b_quat[b], R)
        # invI = R diag(1/I) R^T; a fixed body has no inverse inertia (it feels no torque)
        for r in range(3):
            for c in range(3):
                acc = 0.0
                if st == 1:
                    for k in range(3):
                        acc += R[r, k] * R[c, k] / b_inertia[b, k]
                b_invI[b, r, c] = acc
        if st == 1:
            for r in range(3):
                b_omega[b, r] = (
                    b_invI[b, r, 0] * b_angmom[b, 0]
                    + b_invI[b, r, 1] * b_angmom[b, 1]
                    + b_invI[b, r, 2] * b_angmom[b, 2]
                )
        px, py, pz = b_pos[b, 0], b_pos[b, 1], b_pos[b, 2]
        for s in range(b_first[b], b_first[b] + b_count[b]):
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


# ----------------------------------------------------------------------------- neighbour list


@njit
def build_pairs(
    b_state, b_pos, b_bound, b_first, b_count, s_pos, s_radius, nb, ns_cap, skin,
    p_i, p_j, p_key, p_hist, p_roll, n_old,
):
    """Rebuild the Verlet list: sphere pairs of different bodies closer than r_i + r_j + skin.

    Broad phase on body bounding spheres (cell list of size 2 * max bound + skin), then the
    element pairs of each close body pair. Tangential and rolling histories of pairs present in
    the old list are carried over (the old list is sorted by key, so a merge finds them).
    Returns the new pair count, or -(needed) when the buffers are too small (nothing changed).
    """
    cap = p_i.shape[0]
    # active bodies and the grid's extent
    n_act = 0
    bmax = 0.0
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for b in range(nb):
        if b_state[b] == 0:
            continue
        n_act += 1
        if b_bound[b] > bmax:
            bmax = b_bound[b]
        for k in range(3):
            v = b_pos[b, k]
            if v < lo[k]:
                lo[k] = v
            if v > hi[k]:
                hi[k] = v
    if n_act == 0:
        return 0
    cell = 2.0 * bmax + skin
    dims = np.empty(3, dtype=np.int64)
    while True:
        for k in range(3):
            dims[k] = int((hi[k] - lo[k]) / cell) + 1
        if dims[0] * dims[1] * dims[2] <= 8 * n_act + 64:
            break
        cell *= 1.5  # a sparse, wide scene: coarser cells keep the grid small
    ncell = dims[0] * dims[1] * dims[2]
    body_cell = np.empty(nb, dtype=np.int64)
    cell_count = np.zeros(ncell + 1, dtype=np.int64)
    for b in range(nb):
        if b_state[b] == 0:
            body_cell[b] = -1
            continue
        cx = int((b_pos[b, 0] - lo[0]) / cell)
        cy = int((b_pos[b, 1] - lo[1]) / cell)
        cz = int((b_pos[b, 2] - lo[2]) / cell)
        c = (cz * dims[1] + cy) * dims[0] + cx
        body_cell[b] = c
        cell_count[c + 1] += 1
    for c in range(ncell):
        cell_count[c + 1] += cell_count[c]
    cell_start = cell_count.copy()
    fill = cell_count[:ncell].copy()
    cell_bodies = np.empty(n_act, dtype=np.int64)
    for b in range(nb):  # ascending body order inside each cell
        c = body_cell[b]
        if c >= 0:
            cell_bodies[fill[c]] = b
            fill[c] += 1

    new_i = np.empty(cap, dtype=np.int64)
    new_j = np.empty(cap, dtype=np.int64)
    n_new = 0
    for a in range(nb):
        c = body_cell[a]
        if c < 0:
            continue
        cx = c % dims[0]
        cy = (c // dims[0]) % dims[1]
        cz = c // (dims[0] * dims[1])
        for dz in range(-1, 2):
            z = cz + dz
            if z < 0 or z >= dims[2]:
                continue
            for dy in range(-1, 2):
                y = cy + dy
                if y < 0 or y >= dims[1]:
                    continue
                for dx in range(-1, 2):
                    x = cx + dx
                    if x < 0 or x >= dims[0]:
                        continue
                    cc = (z * dims[1] + y) * dims[0] + x
                    for q in range(cell_start[cc], cell_start[cc + 1]):
                        b = cell_bodies[q]
                        if b <= a:
                            continue
                        if b_state[a] == 2 and b_state[b] == 2:
                            continue  # two prescribed bodies never interact
                        ddx = b_pos[a, 0] - b_pos[b, 0]
                        ddy = b_pos[a, 1] - b_pos[b, 1]
                        ddz = b_pos[a, 2] - b_pos[b, 2]
                        lim = b_bound[a] + b_bound[b] + skin
                        if ddx * ddx + ddy * ddy + ddz * ddz >= lim * lim:
                            continue
                        for si in range(b_first[a], b_first[a] + b_count[a]):
                            for sj in range(b_first[b], b_first[b] + b_count[b]):
                                ex = s_pos[si, 0] - s_pos[sj, 0]
                                ey = s_pos[si, 1] - s_pos[sj, 1]
                                ez = s_pos[si, 2] - s_pos[sj, 2]
                                rl = s_radius[si] + s_radius[sj] + skin
                                if ex * ex + ey * ey + ez * ez < rl * rl:
                                    if n_new < cap:
                                        new_i[n_new] = si
                                        new_j[n_new] = sj
                                    n_new += 1
    if n_new > cap:
        return -n_new
    keys = np.empty(n_new, dtype=np.int64)
    for k in range(n_new):
        keys[k] = new_i[k] * ns_cap + new_j[k]
    order = np.argsort(keys, kind="mergesort")
    new_hist = np.zeros((n_new, 3))
    new_roll = np.zeros((n_new, 3))
    # merge with the old (sorted) list to carry the contact histories over
    o = 0
    for k in range(n_new):
        key = keys[order[k]]
        while o < n_old and p_key[o] < key:
            o += 1
        if o < n_old and p_key[o] == key:
            for m in range(3):
                new_hist[k, m] = p_hist[o, m]
                new_roll[k, m] = p_roll[o, m]
    for k in range(n_new):
        src = order[k]
        p_i[k] = new_i[src]
        p_j[k] = new_j[src]
        p_key[k] = keys[src]
        for m in range(3):
            p_hist[k, m] = new_hist[k, m]
            p_roll[k, m] = new_roll[k, m]
    return n_new


# ----------------------------------------------------------------------------- contact law


@njit
def _normal_tangential(
    nx, ny, nz, overlap, vrx, vry, vrz, e_star, g_star, beta, mu_s, k_coh, r_star, m_star,
    hist, h, dt, normal_model, tangential_model, coulomb_model, cohesion_model,
):
    """Hertz-Mindlin no-slip force on body i at one contact (physics.md).

    n points from j to i; vr = velocity of i's contact point relative to j's. hist[h] holds the
    tangential displacement xi and is updated in place. Returns (Fx, Fy, Fz, Fn, Sn): the force
    on i, the signed normal force magnitude and the normal contact stiffness.
    """
    sqrt_rd = math.sqrt(r_star * overlap)
    sn = 2.0 * e_star * sqrt_rd
    f_el = (4.0 / 3.0) * e_star * sqrt_rd * overlap
    vn = vrx * nx + vry * ny + vrz * nz
    # F_damp = -2 sqrt(5/6) beta sqrt(S_n m*) v_n ; beta <= 0 so the coefficient is >= 0
    c_n = -2.0 * SQRT_5_6 * beta * math.sqrt(sn * m_star)
    fn = f_el - c_n * vn
    if normal_model == NORMAL_CLIPPED and fn < 0.0:
        fn = 0.0
    if cohesion_model == COHESION_SJKR:
        # simplified JKR: attraction k * contact area, area = pi a^2 with a^2 = R* d (Hertz)
        fn -= k_coh * math.pi * r_star * overlap
    fx = fn * nx
    fy = fn * ny
    fz = fn * nz
    if tangential_model == TANGENTIAL_MINDLIN:
        vtx = vrx - vn * nx
        vty = vry - vn * ny
        vtz = vrz - vn * nz
        xx = hist[h, 0] + vtx * dt
        xy = hist[h, 1] + vty * dt
        xz = hist[h, 2] + vtz * dt
        xn = xx * nx + xy * ny + xz * nz  # keep xi in the current tangent plane
        xx -= xn * nx
        xy -= xn * ny
        xz -= xn * nz
        st = 8.0 * g_star * sqrt_rd
        c_t = -2.0 * SQRT_5_6 * beta * math.sqrt(st * m_star)
        limit = mu_s * abs(fn)
        sx = -st * xx
        sy = -st * xy
        sz = -st * xz
        if coulomb_model == COULOMB_TOTAL:
            tx = sx - c_t * vtx
            ty = sy - c_t * vty
            tz = sz - c_t * vtz
            mag = math.sqrt(tx * tx + ty * ty + tz * tz)
            if mag > limit:
                sc = limit / mag
                tx *= sc
                ty *= sc
                tz *= sc
                # sliding: the spring is truncated to carry the Coulomb force
                xx = -tx / st
                xy = -ty / st
                xz = -tz / st
        else:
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
                tx = sx - c_t * vtx
                ty = sy - c_t * vty
                tz = sz - c_t * vtz
        hist[h, 0] = xx
        hist[h, 1] = xy
        hist[h, 2] = xz
        fx += tx
        fy += ty
        fz += tz
    return fx, fy, fz, fn, sn


@njit
def _rolling_pair(
    a, b, nx, ny, nz, fn, sn, mu_r, r_star, lever_a, lever_b, roll, h, dt, rolling_model,
    eta_r, ir_a, ir_b, b_omega, b_invI, b_torque, b_roll, wall,
):
    """Rolling resistance at one contact between body a and body b (or a wall when wall=True).

    type_a: adds mu_r |Fn| * lever to each body's scalar moment b_roll; the integrator applies
    it against the body's own angular velocity and limits it (see integrate()).
    relative: torque -mu_r |Fn| R* on the relative angular velocity direction, limited per
    contact so that one step cannot reverse the relative rotation.
    epsd: spring k_r = 2.25 S_n mu_r^2 R*^2 on the relative rolling rotation with history
    roll[h], capped at mu_r |Fn| R*, viscous part eta_r 2 sqrt(I_r k_r) while not mobilised.
    """
    afn = abs(fn)
    if rolling_model == ROLLING_TYPE_A:
        b_roll[a] += mu_r * afn * lever_a
        if not wall:
            b_roll[b] += mu_r * afn * lever_b
        return
    wx = b_omega[a, 0]
    wy = b_omega[a, 1]
    wz = b_omega[a, 2]
    if not wall:
        wx -= b_omega[b, 0]
        wy -= b_omega[b, 1]
        wz -= b_omega[b, 2]
    if rolling_model == ROLLING_RELATIVE:
        wm = math.sqrt(wx * wx + wy * wy + wz * wz)
        if wm == 0.0:
            return
        ux = wx / wm
        uy = wy / wm
        uz = wz / wm
        denom = 0.0
        for r in range(3):
            u_r = ux if r == 0 else (uy if r == 1 else uz)
            for c in range(3):
                u_c = ux if c == 0 else (uy if c == 1 else uz)
                inv = b_invI[a, r, c]
                if not wall:
                    inv += b_invI[b, r, c]
                denom += u_r * inv * u_c
        m = mu_r * afn * r_star
        if denom > 0.0:
            m_max = wm / (dt * denom)
            if m > m_max:
                m = m_max
        b_torque[a, 0] -= m * ux
        b_torque[a, 1] -= m * uy
        b_torque[a, 2] -= m * uz
        if not wall:
            b_torque[b, 0] += m * ux
            b_torque[b, 1] += m * uy
            b_torque[b, 2] += m * uz
        return
    if rolling_model == ROLLING_EPSD:
        wn = wx * nx + wy * ny + wz * nz  # twisting part is not rolling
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
            ir = ir_a if wall else 1.0 / (1.0 / ir_a + 1.0 / ir_b)
            cr = eta_r * 2.0 * math.sqrt(ir * kr)
            dx = -cr * wx
            dy = -cr * wy
            dz = -cr * wz
        roll[h, 0] = mx
        roll[h, 1] = my
        roll[h, 2] = mz
        b_torque[a, 0] += mx + dx
        b_torque[a, 1] += my + dy
        b_torque[a, 2] += mz + dz
        if not wall:
            b_torque[b, 0] -= mx + dx
            b_torque[b, 1] -= my + dy
            b_torque[b, 2] -= mz + dz


@njit
def _apply(b, fx, fy, fz, cx, cy, cz, b_pos, b_force, b_torque, sign):
    """Add force sign*F at contact point c to body b, with its torque about the body's COM."""
    fx *= sign
    fy *= sign
    fz *= sign
    rx = cx - b_pos[b, 0]
    ry = cy - b_pos[b, 1]
    rz = cz - b_pos[b, 2]
    b_force[b, 0] += fx
    b_force[b, 1] += fy
    b_force[b, 2] += fz
    b_torque[b, 0] += ry * fz - rz * fy
    b_torque[b, 1] += rz * fx - rx * fz
    b_torque[b, 2] += rx * fy - ry * fx


@njit
def pair_forces(
    n_pairs, p_i, p_j, p_hist, p_roll, s_pos, s_radius, s_type, s_body, b_pos, b_vel, b_omega,
    b_invmass, b_inertia, b_invI, b_force, b_torque, b_roll, e_star, g_star, beta, mu_s, mu_r,
    k_coh, models, eta_r, dt,
):
    """Forces of all sphere-sphere contacts in the Verlet list. Returns the contact count."""
    n_contacts = 0
    for k in range(n_pairs):
        i = p_i[k]
        j = p_j[k]
        dx = s_pos[i, 0] - s_pos[j, 0]
        dy = s_pos[i, 1] - s_pos[j, 1]
        dz = s_pos[i, 2] - s_pos[j, 2]
        ri = s_radius[i]
        rj = s_radius[j]
        rsum = ri + rj
        d2 = dx * dx + dy * dy + dz * dz
        if d2 >= rsum * rsum:
            # separated: the contact's history is dropped (physics.md)
            p_hist[k, 0] = 0.0
            p_hist[k, 1] = 0.0
            p_hist[k, 2] = 0.0
            p_roll[k, 0] = 0.0
            p_roll[k, 1] = 0.0
            p_roll[k, 2] = 0.0
            continue
        n_contacts += 1
        dist = math.sqrt(d2)
        nx = dx / dist
        ny = dy / dist
        nz = dz / dist
        overlap = rsum - dist
        a = s_body[i]
        b = s_body[j]
        r_star = ri * rj / rsum
        m_star = 1.0 / (b_invmass[a] + b_invmass[b])
        # contact point: middle of the overlap
        off = ri - 0.5 * overlap
        cx = s_pos[i, 0] - off * nx
        cy = s_pos[i, 1] - off * ny
        cz = s_pos[i, 2] - off * nz
        rax = cx - b_pos[a, 0]
        ray = cy - b_pos[a, 1]
        raz = cz - b_pos[a, 2]
        rbx = cx - b_pos[b, 0]
        rby = cy - b_pos[b, 1]
        rbz = cz - b_pos[b, 2]
        # v_c = V + omega x (x_c - X_cm) for each body
        vrx = (b_vel[a, 0] + b_omega[a, 1] * raz - b_omega[a, 2] * ray) - (
            b_vel[b, 0] + b_omega[b, 1] * rbz - b_omega[b, 2] * rby
        )
        vry = (b_vel[a, 1] + b_omega[a, 2] * rax - b_omega[a, 0] * raz) - (
            b_vel[b, 1] + b_omega[b, 2] * rbx - b_omega[b, 0] * rbz
        )
        vrz = (b_vel[a, 2] + b_omega[a, 0] * ray - b_omega[a, 1] * rax) - (
            b_vel[b, 2] + b_omega[b, 0] * rby - b_omega[b, 1] * rbx
        )
        ta = s_type[i]
        tb = s_type[j]
        fx, fy, fz, fn, sn = _normal_tangential(
            nx, ny, nz, overlap, vrx, vry, vrz, e_star[ta, tb], g_star[ta, tb], beta[ta, tb],
            mu_s[ta, tb], k_coh[ta, tb], r_star, m_star, p_hist, k, dt,
            models[0], models[1], models[2], models[5],
        )
        _apply(a, fx, fy, fz, cx, cy, cz, b_pos, b_force, b_torque, 1.0)
        _apply(b, fx, fy, fz, cx, cy, cz, b_pos, b_force, b_torque, -1.0)
        rolling = models[3]
        mr = mu_r[ta, tb]
        if rolling != ROLLING_OFF and mr > 0.0:
            lever = models[4]
            if lever == LEVER_COM:
                la = math.sqrt(rax * rax + ray * ray + raz * raz)
                lb = math.sqrt(rbx * rbx + rby * rby + rbz * rbz)
            elif lever == LEVER_ELEMENT:
                la = ri
                lb = rj
            else:
                la = r_star
                lb = r_star
            # I + m r^2 of each element about the contact (Ai et al. 2011), with a solid
            # sphere's I = 0.4 m r^2 at the clump's mass
            ir_a = 1.4 * ri * ri / b_invmass[a] if b_invmass[a] > 0.0 else 1e300
            ir_b = 1.4 * rj * rj / b_invmass[b] if b_invmass[b] > 0.0 else 1e300
            _rolling_pair(
                a, b, nx, ny, nz, fn, sn, mr, r_star, la, lb, p_roll, k, dt, rolling, eta_r,
                ir_a, ir_b, b_omega, b_invI, b_torque, b_roll, False,
            )
    return n_contacts


@njit
def wall_forces(
    ns, nw, s_pos, s_radius, s_type, s_body, s_wall_hist, s_wall_roll, b_state, b_pos, b_vel,
    b_omega, b_invmass, b_invI, b_force, b_torque, b_roll, w_kind, w_point, w_dir, w_radius,
    w_length, w_vel, w_type, w_active, e_star, g_star, beta, mu_s, mu_r, k_coh, models, eta_r,
    dt,
):
    """Forces between every sphere and every wall. A flat wall and the inside of a cylinder
    count as flat: R* = sphere radius; m* = the clump's mass (physics.md)."""
    n_contacts = 0
    for s in range(ns):
        a = s_body[s]
        if b_state[a] != 1:
            continue
        r = s_radius[s]
        px = s_pos[s, 0]
        py = s_pos[s, 1]
        pz = s_pos[s, 2]
        for w in range(nw):
            h = s * nw + w
            overlap = -1.0
            nx = 0.0
            ny = 0.0
            nz = 0.0
            if w_active[w]:
                ox = px - w_point[w, 0]
                oy = py - w_point[w, 1]
                oz = pz - w_point[w, 2]
                ax = w_dir[w, 0]
                ay = w_dir[w, 1]
                az = w_dir[w, 2]
                along = ox * ax + oy * ay + oz * az
                if w_kind[w] == WALL_PLANE:
                    # signed distance along the normal; only the front side, within the extent
                    if along < r and along > -r:
                        qx = ox - along * ax
                        qy = oy - along * ay
                        qz = oz - along * az
                        ext = w_radius[w]
                        if qx * qx + qy * qy + qz * qz <= ext * ext:
                            overlap = r - along
                            nx = ax
                            ny = ay
                            nz = az
                else:
                    # closest point of the open tube surface (inner wall, outer wall and the
                    # two rims): clamp the axial coordinate, go out to the radius
                    hh = along
                    if hh < 0.0:
                        hh = 0.0
                    elif hh > w_length[w]:
                        hh = w_length[w]
                    qx = ox - along * ax
                    qy = oy - along * ay
                    qz = oz - along * az
                    rho2 = qx * qx + qy * qy + qz * qz
                    rc = w_radius[w]
                    # far from the tube surface radially: no contact possible
                    near = rho2 > (rc - r) * (rc - r) if rc > r else True
                    if near and rho2 < (rc + r) * (rc + r) and along > -r and \
                            along < w_length[w] + r and rho2 > 0.0:
                        rho = math.sqrt(rho2)
                        cxw = hh * ax + qx * (rc / rho)
                        cyw = hh * ay + qy * (rc / rho)
                        czw = hh * az + qz * (rc / rho)
                        gx = ox - cxw
                        gy = oy - cyw
                        gz = oz - czw
                        g = math.sqrt(gx * gx + gy * gy + gz * gz)
                        if g < r and g > 0.0:
                            overlap = r - g
                            nx = gx / g
                            ny = gy / g
                            nz = gz / g
            if overlap <= 0.0:
                # no contact: drop the history (read first: most pairs have none to drop)
                if s_wall_hist[h, 0] != 0.0 or s_wall_hist[h, 1] != 0.0 or \
                        s_wall_hist[h, 2] != 0.0:
                    s_wall_hist[h, 0] = 0.0
                    s_wall_hist[h, 1] = 0.0
                    s_wall_hist[h, 2] = 0.0
                if s_wall_roll[h, 0] != 0.0 or s_wall_roll[h, 1] != 0.0 or \
                        s_wall_roll[h, 2] != 0.0:
                    s_wall_roll[h, 0] = 0.0
                    s_wall_roll[h, 1] = 0.0
                    s_wall_roll[h, 2] = 0.0
                continue
            n_contacts += 1
            off = r - 0.5 * overlap
            cx = px - off * nx
            cy = py - off * ny
            cz = pz - off * nz
            rax = cx - b_pos[a, 0]
            ray = cy - b_pos[a, 1]
            raz = cz - b_pos[a, 2]
            vrx = b_vel[a, 0] + b_omega[a, 1] * raz - b_omega[a, 2] * ray - w_vel[w, 0]
            vry = b_vel[a, 1] + b_omega[a, 2] * rax - b_omega[a, 0] * raz - w_vel[w, 1]
            vrz = b_vel[a, 2] + b_omega[a, 0] * ray - b_omega[a, 1] * rax - w_vel[w, 2]
            ta = s_type[s]
            tb = w_type[w]
            m_star = 1.0 / b_invmass[a]
            fx, fy, fz, fn, sn = _normal_tangential(
                nx, ny, nz, overlap, vrx, vry, vrz, e_star[ta, tb], g_star[ta, tb],
                beta[ta, tb], mu_s[ta, tb], k_coh[ta, tb], r, m_star, s_wall_hist, h, dt,
                models[0], models[1], models[2], models[5],
            )
            _apply(a, fx, fy, fz, cx, cy, cz, b_pos, b_force, b_torque, 1.0)
            rolling = models[3]
            mr = mu_r[ta, tb]
            if rolling != ROLLING_OFF and mr > 0.0:
                lever = models[4]
                if lever == LEVER_COM:
                    la = math.sqrt(rax * rax + ray * ray + raz * raz)
                else:
                    la = r  # element radius; against a flat wall R* = r as well
                ir_a = 1.4 * r * r * m_star
                _rolling_pair(
                    a, a, nx, ny, nz, fn, sn, mr, r, la, la, s_wall_roll, h, dt, rolling, eta_r,
                    ir_a, ir_a, b_omega, b_invI, b_torque, b_roll, True,
                )
    return n_contacts


# ----------------------------------------------------------------------------- integration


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
def free_rotation(q, lb, inertia, dt):
    """Advance orientation q by dt under constant space angular momentum (free rigid rotor).

    lb (3,) is the body-frame angular momentum, updated in place. Symmetric splitting of the
    rotor Hamiltonian into rotations about the principal axes, 1(h/2) 2(h/2) 3(h) 2(h/2) 1(h/2)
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
        phi = h * lb[axis] / inertia[axis]
        # one sine and one cosine of the half angle serve both the quaternion and L
        ch = math.cos(0.5 * phi)
        sh = math.sin(0.5 * phi)
        c = ch * ch - sh * sh
        s = 2.0 * sh * ch
        # the body turns by +phi about its axis, so L (fixed in space) turns by -phi in it
        if axis == 0:
            y = lb[1]
            z = lb[2]
            lb[1] = c * y + s * z
            lb[2] = -s * y + c * z
        elif axis == 1:
            z = lb[2]
            x = lb[0]
            lb[2] = c * z + s * x
            lb[0] = -s * z + c * x
        else:
            x = lb[0]
            y = lb[1]
            lb[0] = c * x + s * y
            lb[1] = -s * x + c * y
        _quat_mul_axis(q, axis, ch, sh)
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for k in range(4):
        q[k] /= norm


@njit
def integrate(
    nb, b_state, b_pos, b_vel, b_quat, b_angmom, b_omega, b_invmass, b_inertia, b_rot, b_invI,
    b_force, b_torque, b_roll, gx, gy, gz, dt, rolling_limit,
):
    """Leapfrog step of every free body: v(t+dt/2), x(t+dt), L(t+dt/2), q(t+dt).

    Type A rolling moment (b_roll, a magnitude) acts against the body's angular velocity
    direction; when the body does not turn, against the direction the other torques would turn
    it this step. It is limited so that it can at most stop the rotation along that direction
    within the step, never reverse it: the torque of EDEM's type A does not vanish as omega -> 0
    and would otherwise make a resting body chatter. With rolling_limit == LIMIT_NONE the raw
    torque -M omega_hat is applied (none on a body that does not turn), as EDEM does, chatter
    included: kept for comparison.
    """
    lb = np.empty(3)
    for b in range(nb):
        st = b_state[b]
        if st == 0:
            continue
        if st == 2:  # prescribed motion: carried along with its velocity
            for k in range(3):
                b_pos[b, k] += dt * b_vel[b, k]
            continue
        im = b_invmass[b]
        b_vel[b, 0] += dt * (b_force[b, 0] * im + gx)
        b_vel[b, 1] += dt * (b_force[b, 1] * im + gy)
        b_vel[b, 2] += dt * (b_force[b, 2] * im + gz)
        for k in range(3):
            b_pos[b, k] += dt * b_vel[b, k]
        tx = b_torque[b, 0]
        ty = b_torque[b, 1]
        tz = b_torque[b, 2]
        m = b_roll[b]
        if m > 0.0 and rolling_limit == LIMIT_NONE:
            ux = b_omega[b, 0]
            uy = b_omega[b, 1]
            uz = b_omega[b, 2]
            wm = math.sqrt(ux * ux + uy * uy + uz * uz)
            if wm > 0.0:
                tx -= m * ux / wm
                ty -= m * uy / wm
                tz -= m * uz / wm
        elif m > 0.0:
            ux = b_omega[b, 0]
            uy = b_omega[b, 1]
            uz = b_omega[b, 2]
            wm = math.sqrt(ux * ux + uy * uy + uz * uz)
            if wm == 0.0:
                # at rest: the direction this step's other torques would start it turning
                ux = b_invI[b, 0, 0] * tx + b_invI[b, 0, 1] * ty + b_invI[b, 0, 2] * tz
                uy = b_invI[b, 1, 0] * tx + b_invI[b, 1, 1] * ty + b_invI[b, 1, 2] * tz
                uz = b_invI[b, 2, 0] * tx + b_invI[b, 2, 1] * ty + b_invI[b, 2, 2] * tz
                wm = math.sqrt(ux * ux + uy * uy + uz * uz)
            if wm > 0.0:
                ux /= wm
                uy /= wm
                uz /= wm
                # angular velocity along u after this step without rolling resistance
                lx = b_angmom[b, 0] + dt * tx
                ly = b_angmom[b, 1] + dt * ty
                lz = b_angmom[b, 2] + dt * tz
                w_u = 0.0
                iuu = 0.0
                for r in range(3):
                    u_r = ux if r == 0 else (uy if r == 1 else uz)
                    w_u += u_r * (b_invI[b, r, 0] * lx + b_invI[b, r, 1] * ly
                                  + b_invI[b, r, 2] * lz)
                    iuu += u_r * (b_invI[b, r, 0] * ux + b_invI[b, r, 1] * uy
                                  + b_invI[b, r, 2] * uz)
                m_max = w_u / (dt * iuu) if w_u > 0.0 else 0.0
                if m > m_max:
                    m = m_max
                tx -= m * ux
                ty -= m * uy
                tz -= m * uz
        b_angmom[b, 0] += dt * tx
        b_angmom[b, 1] += dt * ty
        b_angmom[b, 2] += dt * tz
        R = b_rot[b]
        for k in range(3):
            lb[k] = R[0, k] * b_angmom[b, 0] + R[1, k] * b_angmom[b, 1] + R[2, k] * b_angmom[b, 2]
        free_rotation(b_quat[b], lb, b_inertia[b], dt)


# ----------------------------------------------------------------------------- the step loop


@njit
def run_steps(
    nsteps, dt, gravity, skin, nb, ns, nw, models, eta_r,
    b_state, b_pos, b_vel, b_quat, b_angmom, b_omega, b_invmass, b_inertia, b_bound, b_first,
    b_count, b_rot, b_invI, b_force, b_torque, b_roll,
    s_local, s_radius, s_type, s_body, s_pos, s_pos_build, s_wall_hist, s_wall_roll,
    p_i, p_j, p_key, p_hist, p_roll,
    w_kind, w_point, w_dir, w_radius, w_length, w_vel, w_type, w_active,
    e_star, g_star, beta, mu_s, mu_r, k_coh, stats,
):
    """Advance the scene by up to nsteps steps; return the number of steps done.

    Stops early (stats[STAT_STATUS] = STATUS_PAIR_OVERFLOW, stats[STAT_NPAIRS] = -needed) when
    the pair buffers are too small; the caller grows them and calls again. The list is rebuilt
    when a sphere has moved more than skin/2 since the last build or stats[STAT_NEED_REBUILD].
    """
    half_skin2 = 0.25 * skin * skin
    ns_cap = s_radius.shape[0]
    n_pairs = stats[STAT_NPAIRS]
    stats[STAT_STATUS] = STATUS_OK
    gx = gravity[0]
    gy = gravity[1]
    gz = gravity[2]
    for step in range(nsteps):
        max_d2 = update_kinematics(
            b_state, b_pos, b_quat, b_angmom, b_inertia, b_first, b_count, b_rot, b_invI,
            b_omega, s_local, s_pos, s_pos_build, nb,
        )
        if stats[STAT_NEED_REBUILD] != 0 or max_d2 > half_skin2:
            got = build_pairs(
                b_state, b_pos, b_bound, b_first, b_count, s_pos, s_radius, nb, ns_cap, skin,
                p_i, p_j, p_key, p_hist, p_roll, n_pairs,
            )
            if got < 0:
                stats[STAT_STATUS] = STATUS_PAIR_OVERFLOW
                stats[STAT_NPAIRS] = got
                return step
            n_pairs = got
            stats[STAT_NPAIRS] = n_pairs
            stats[STAT_REBUILDS] += 1
            stats[STAT_NEED_REBUILD] = 0
            for s in range(ns):
                for k in range(3):
                    s_pos_build[s, k] = s_pos[s, k]
        for b in range(nb):
            for k in range(3):
                b_force[b, k] = 0.0
                b_torque[b, k] = 0.0
            b_roll[b] = 0.0
        nc = pair_forces(
            n_pairs, p_i, p_j, p_hist, p_roll, s_pos, s_radius, s_type, s_body, b_pos, b_vel,
            b_omega, b_invmass, b_inertia, b_invI, b_force, b_torque, b_roll, e_star, g_star,
            beta, mu_s, mu_r, k_coh, models, eta_r, dt,
        )
        nc += wall_forces(
            ns, nw, s_pos, s_radius, s_type, s_body, s_wall_hist, s_wall_roll, b_state, b_pos,
            b_vel, b_omega, b_invmass, b_invI, b_force, b_torque, b_roll, w_kind, w_point,
            w_dir, w_radius, w_length, w_vel, w_type, w_active, e_star, g_star, beta, mu_s, mu_r,
            k_coh, models, eta_r, dt,
        )
        stats[STAT_NCONTACTS] = nc
        integrate(
            nb, b_state, b_pos, b_vel, b_quat, b_angmom, b_omega, b_invmass, b_inertia, b_rot,
            b_invI, b_force, b_torque, b_roll, gx, gy, gz, dt, models[6],
        )
        for w in range(nw):
            for k in range(3):
                w_point[w, k] += dt * w_vel[w, k]
    return nsteps


@njit
def kinetic_energy(nb, b_state, b_vel, b_angmom, b_invmass, b_invI):
    """Translational and rotational kinetic energy of the free bodies, J.

    Rotation: L . I^-1 L / 2 from the stored angular momentum (b_omega belongs to the start of
    the last step, L to its end, so their product is not an energy).
    """
    et = 0.0
    er = 0.0
    for b in range(nb):
        if b_state[b] != 1:
            continue
        v2 = b_vel[b, 0] ** 2 + b_vel[b, 1] ** 2 + b_vel[b, 2] ** 2
        et += 0.5 * v2 / b_invmass[b]
        for r in range(3):
            w_r = (b_invI[b, r, 0] * b_angmom[b, 0] + b_invI[b, r, 1] * b_angmom[b, 1]
                   + b_invI[b, r, 2] * b_angmom[b, 2])
            er += 0.5 * w_r * b_angmom[b, r]
    return et, er

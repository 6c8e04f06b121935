"""Neighbour search: the Verlet list of sphere pairs that may touch before the next rebuild.

Broad phase on clump bounding spheres in a cell list, narrow phase on element spheres within
r_i + r_j + skin; the list is sorted by pair key so contact histories carry over by a merge.
The pairs are generated in key order (no sort) and each element sphere is first tested against
the other clump's bounding sphere: a rebuild of a 500-nut pile takes about 270 us instead of
650 (2026-12-21), with the same list.
"""

from __future__ import annotations

import numpy as np

from engine.dem.jit import njit_alloc
from engine.dem.state import BODY_FIXED, BODY_INACTIVE


@njit_alloc
def build_pairs(bodies, spheres, pairs, nb, skin, n_old):
    """Rebuild the Verlet list: sphere pairs of different bodies closer than r_i + r_j + skin.

    Broad phase on body bounding spheres (cell list of size 2 * max bound + skin), then the
    element pairs of each close body pair. Tangential and rolling histories of pairs present in
    the old list are carried over (the old list is sorted by key, so a merge finds them).
    Returns the new pair count, or -(needed) when the buffers are too small (nothing changed).
    """
    b_state = bodies.state
    b_pos = bodies.pos
    b_bound = bodies.bound
    b_first = bodies.first
    b_count = bodies.count
    s_pos = spheres.pos
    s_radius = spheres.radius
    ns_cap = s_radius.shape[0]
    p_i, p_j, p_key, p_hist, p_roll, p_live = (pairs.i, pairs.j, pairs.key, pairs.hist,
                                               pairs.roll, pairs.live)
    cap = p_i.shape[0]
    # active bodies and the grid's extent
    n_act = 0
    bmax = 0.0
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    b_hidden = bodies.hidden
    for b in range(nb):
        if b_state[b] == BODY_INACTIVE or b_hidden[b]:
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
        if b_state[b] == BODY_INACTIVE or b_hidden[b]:  # a kernel: felt through its tether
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
    near = np.empty(n_act, dtype=np.int64)  # the close bodies b > a of one body a
    n_new = 0
    in_order = True
    last_key = -1
    for a in range(nb):
        c = body_cell[a]
        if c < 0:
            continue
        cx = c % dims[0]
        cy = (c // dims[0]) % dims[1]
        cz = c // (dims[0] * dims[1])
        m = 0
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
                        if b_state[a] == BODY_FIXED and b_state[b] == BODY_FIXED:
                            continue  # two prescribed bodies never interact
                        ddx = b_pos[a, 0] - b_pos[b, 0]
                        ddy = b_pos[a, 1] - b_pos[b, 1]
                        ddz = b_pos[a, 2] - b_pos[b, 2]
                        lim = b_bound[a] + b_bound[b] + skin
                        if ddx * ddx + ddy * ddy + ddz * ddz >= lim * lim:
                            continue
                        # insertion in ascending body order (a few tens at most)
                        k = m
                        while k > 0 and near[k - 1] > b:
                            near[k] = near[k - 1]
                            k -= 1
                        near[k] = b
                        m += 1
        # element pairs sphere by sphere of a, then body by body in ascending order: with
        # the bodies' sphere ranges ascending (as bodies are added) the keys i * ns_cap + j
        # come out sorted, so the list needs no sort (a sort of 7000 keys was half a rebuild)
        for si in range(b_first[a], b_first[a] + b_count[a]):
            px = s_pos[si, 0]
            py = s_pos[si, 1]
            pz = s_pos[si, 2]
            for t in range(m):
                b = near[t]
                # sphere si against b's bounding sphere first: a sphere of b within
                # r_i + r_j + skin lies inside it (a relative margin covers rounding)
                ex = px - b_pos[b, 0]
                ey = py - b_pos[b, 1]
                ez = pz - b_pos[b, 2]
                rl = (s_radius[si] + b_bound[b] + skin) * (1.0 + 1e-9)
                if ex * ex + ey * ey + ez * ez >= rl * rl:
                    continue
                for sj in range(b_first[b], b_first[b] + b_count[b]):
                    ex = px - s_pos[sj, 0]
                    ey = py - s_pos[sj, 1]
                    ez = pz - s_pos[sj, 2]
                    rl = s_radius[si] + s_radius[sj] + skin
                    if ex * ex + ey * ey + ez * ez < rl * rl:
                        if n_new < cap:
                            new_i[n_new] = si
                            new_j[n_new] = sj
                        n_new += 1
                        key = si * ns_cap + sj
                        if key <= last_key:
                            in_order = False
                        last_key = key
    if n_new > cap:
        return -n_new
    keys = np.empty(n_new, dtype=np.int64)
    for k in range(n_new):
        keys[k] = new_i[k] * ns_cap + new_j[k]
    if in_order:
        order = np.arange(n_new)
    else:  # sphere ranges out of body order: sort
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
        live = 0
        for m in range(3):
            p_hist[k, m] = new_hist[k, m]
            p_roll[k, m] = new_roll[k, m]
            if new_hist[k, m] != 0.0 or new_roll[k, m] != 0.0:
                live = 1
        p_live[k] = live
    return n_new

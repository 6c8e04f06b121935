"""Sleeping bodies: clumps at rest are frozen and their contacts skipped until something that
moves comes within reach (docs/engine.md, "Sleeping bodies"). Off unless enabled.

Why waking this way is exact. A sleeper's forces come from its contacts (with clumps and walls)
and from gravity. A contact force changes only when one of its two sides moves. The Verlet list
holds every sphere pair that can touch before the next rebuild, so while every list partner of
a sleeper is itself asleep (or a fixed body at rest) and no moving wall is within reach, no force
on it can change and holding it still is the exact motion. The wake pass at the start of each
step wakes a sleeper that has a partner which was moving during the last step (an awake free
body, or a fixed body with a velocity), or a moving wall within its bounding radius plus the
skin (a wall moves far less than the skin in one step). A partner that wakes in this pass is
not yet moving (it was still during the last step), so waking spreads one contact per step:
exactly as fast as a disturbance spreads in an explicit step, where a force change reaches the
next contact one step later. A new clump or a rebuilt list brings new partners into the list
before they can touch.

Falling asleep: an awake free body is calm while its speed and its angular speed times its
bounding radius are both below ``sleep_speed``; calm for ``sleep_time`` continuously, it is a
candidate. Every ``sleep_check`` steps the candidates that are not within reach of anything
moving (other than other candidates) fall asleep together, with their velocity and angular
momentum set to zero. A body with a moving partner stays awake, so a sleeper never has one.

The ``speed`` wake rule (``SleepSettings.wake``) is the islands-and-thresholds rule of game
physics engines and is NOT exact: only partners faster than ``sleep_speed`` (linear, or angular
times bounding radius), fixed bodies with a velocity and moving walls wake a sleeper or keep a
candidate awake. A calm awake body resting on a sleeper then meets an immovable one, and the
sleeper ignores its slow pushes; whether a stacking angle keeps its distribution under this rule
must be measured (replicates with and without), not assumed.
"""

from __future__ import annotations

import math

from engine.dem.jit import njit
from engine.dem.kinematics import is_moving
from engine.dem.state import (
    ASLEEP,
    AWAKE,
    BODY_FIXED,
    BODY_FREE,
    CANDIDATE,
    WAKE_EXACT,
    WAKING,
)
from engine.dem.walls import wall_overlap


@njit
def stirs(bodies, b, config):
    """Can body b disturb a sleeper it can reach, under the configured wake rule?"""
    if not is_moving(bodies, b):
        return False
    if config.sleep_wake == WAKE_EXACT or bodies.state[b] == BODY_FIXED:
        return True
    s2 = config.sleep_speed * config.sleep_speed
    v = bodies.vel
    w = bodies.omega
    v2 = v[b, 0] * v[b, 0] + v[b, 1] * v[b, 1] + v[b, 2] * v[b, 2]
    w2 = (w[b, 0] * w[b, 0] + w[b, 1] * w[b, 1] + w[b, 2] * w[b, 2]) * bodies.bound[b] ** 2
    return v2 >= s2 or w2 >= s2


@njit
def near_moving_wall(bodies, walls, b, nw, skin, dt):
    """Is an active moving wall within body b's bounding radius + skin (+ the wall's step)?"""
    for w in range(nw):
        if not walls.active[w]:
            continue
        vx = walls.vel[w, 0]
        vy = walls.vel[w, 1]
        vz = walls.vel[w, 2]
        if vx == 0.0 and vy == 0.0 and vz == 0.0:
            continue
        reach = bodies.bound[b] + skin + math.sqrt(vx * vx + vy * vy + vz * vz) * dt
        overlap, _ = wall_overlap(walls, w, bodies.pos[b, 0], bodies.pos[b, 1],
                                  bodies.pos[b, 2], reach, 0.0)
        if overlap > 0.0:
            return True
    return False


@njit
def wake_pass(bodies, spheres, pairs, walls, n_pairs, config):
    """Wake the sleepers that something moving can reach (module docstring). Returns the
    number woken."""
    asleep = bodies.asleep
    s_body = spheres.body
    for k in range(n_pairs):
        a = s_body[pairs.i[k]]
        b = s_body[pairs.j[k]]
        # WAKING bodies are not moving yet: no spreading within one pass
        if asleep[a] == ASLEEP and stirs(bodies, b, config):
            asleep[a] = WAKING
        if asleep[b] == ASLEEP and stirs(bodies, a, config):
            asleep[b] = WAKING
    n_woken = 0
    for b in range(config.nb):
        if asleep[b] == ASLEEP and near_moving_wall(bodies, walls, b, config.nw, config.skin,
                                                    config.dt):
            asleep[b] = WAKING
        if asleep[b] == WAKING:
            asleep[b] = AWAKE
            bodies.calm_time[b] = 0.0
            n_woken += 1
    return n_woken


@njit
def count_calm(bodies, config):
    """Advance each awake free body's calm time by dt, or reset it; returns the number of
    candidates (calm for at least sleep_time)."""
    s2 = config.sleep_speed * config.sleep_speed
    v = bodies.vel
    w = bodies.omega
    n = 0
    for b in range(config.nb):
        if bodies.state[b] != BODY_FREE or bodies.asleep[b] != AWAKE:
            continue
        v2 = v[b, 0] * v[b, 0] + v[b, 1] * v[b, 1] + v[b, 2] * v[b, 2]
        w2 = (w[b, 0] * w[b, 0] + w[b, 1] * w[b, 1] + w[b, 2] * w[b, 2]) * bodies.bound[b] ** 2
        if v2 < s2 and w2 < s2:
            bodies.calm_time[b] += config.dt
            if bodies.calm_time[b] >= config.sleep_time:
                n += 1
        else:
            bodies.calm_time[b] = 0.0
    return n


@njit
def sleep_pass(bodies, spheres, pairs, walls, n_pairs, config):
    """Put to sleep the candidates that nothing moving can reach. Returns the number."""
    asleep = bodies.asleep
    s_body = spheres.body
    n_cand = 0
    for b in range(config.nb):
        if bodies.state[b] == BODY_FREE and asleep[b] == AWAKE and \
                bodies.calm_time[b] >= config.sleep_time and \
                not near_moving_wall(bodies, walls, b, config.nw, config.skin, config.dt):
            asleep[b] = CANDIDATE
            n_cand += 1
    if n_cand == 0:
        return 0
    # a candidate with a moving partner stays awake, and then blocks its own candidate
    # partners: repeat until no candidate has a moving partner
    changed = True
    while changed:
        changed = False
        for k in range(n_pairs):
            a = s_body[pairs.i[k]]
            b = s_body[pairs.j[k]]
            if asleep[a] == CANDIDATE and stirs(bodies, b, config):
                asleep[a] = AWAKE
                changed = True
            if asleep[b] == CANDIDATE and stirs(bodies, a, config):
                asleep[b] = AWAKE
                changed = True
    n_slept = 0
    for b in range(config.nb):
        if asleep[b] == CANDIDATE:
            asleep[b] = ASLEEP
            for k in range(3):
                bodies.vel[b, k] = 0.0
                bodies.angmom[b, k] = 0.0
                bodies.omega[b, k] = 0.0
            n_slept += 1
    return n_slept


@njit
def update_sleep(bodies, spheres, pairs, walls, n_pairs, config, n_asleep, check_now):
    """One step's sleep bookkeeping, before the forces: wake, count calm time and, when
    check_now, put calm bodies to sleep. Returns the new number of sleepers."""
    if n_asleep > 0:
        n_asleep -= wake_pass(bodies, spheres, pairs, walls, n_pairs, config)
    n_cand = count_calm(bodies, config)
    if check_now and n_cand > 0:
        n_asleep += sleep_pass(bodies, spheres, pairs, walls, n_pairs, config)
    return n_asleep

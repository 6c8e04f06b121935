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

Falling asleep (the exact rule): an awake free body is calm while its speed and its angular
speed times its bounding radius are both below ``sleep_speed``; calm for ``sleep_time``
continuously, it is a candidate. Every ``sleep_check`` steps the candidates that are not within
reach of anything moving (other than other candidates) fall asleep together, with their velocity
and angular momentum set to zero. A body with a moving partner stays awake, so a sleeper never
has one.

The ``speed`` rule (``SleepSettings.wake``) is the islands-and-thresholds rule of game physics
engines and is NOT exact. It judges a body by how far it has moved rather than by its
instantaneous speeds, because the raw type A rolling torque (``rolling_limit = none``, the
default until 2026-12-22) turns a resting clump's angular velocity round every step: on the
500-nut stacking test the resting nuts' |omega| x bounding radius reached 2-4 mm/s while their
points moved 0.014 mm (median) in 0.05 s. Under this rule:

* a free awake body is *calm* while every point of it stays within sleep_speed x sleep_time of
  where it was when its calm spell began (the spell's anchor pose); leaving that ball starts a
  new spell at the current pose. Calm for sleep_time and slower than sleep_speed, it is a
  candidate;
* a body *stirs* (wakes a sleeper, keeps a candidate awake) when it is fixed with a velocity,
  or awake and free and either not calm for sleep_time yet or faster than sleep_speed;
* a body woken by a stirring partner starts a calm spell at its pose, already sleep_time long,
  so it stirs only once it moves itself, and a wake does not spread through a resting heap.

So a calm awake body resting on a sleeper meets an immovable one, and a slow push (below
sleep_speed, moving a partner less than sleep_speed x sleep_time) is ignored; whether a stacking
angle keeps its distribution under this rule is measured (replicates with and without,
docs/stacking.md), not assumed.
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
def _speed2(bodies, b):
    v = bodies.vel
    return v[b, 0] * v[b, 0] + v[b, 1] * v[b, 1] + v[b, 2] * v[b, 2]


@njit
def stirs(bodies, b, config):
    """Can body b disturb a sleeper it can reach, under the configured wake rule?"""
    if not is_moving(bodies, b):
        return False
    if config.sleep_wake == WAKE_EXACT or bodies.state[b] == BODY_FIXED:
        return True
    return bodies.calm_time[b] < config.sleep_time or \
        _speed2(bodies, b) >= config.sleep_speed * config.sleep_speed


@njit
def set_anchor(bodies, b):
    """Body b's calm spell starts at its current pose (the speed rule)."""
    for k in range(3):
        bodies.anchor[b, k] = bodies.pos[b, k]
    for k in range(4):
        bodies.anchor[b, 3 + k] = bodies.quat[b, k]


@njit
def excursion(bodies, b):
    """The farthest any point of body b (within its bounding radius) has moved since its anchor
    pose, bounded above: centre displacement + 2 R sin(theta/2), theta the rotation angle."""
    a = bodies.anchor
    dx = bodies.pos[b, 0] - a[b, 0]
    dy = bodies.pos[b, 1] - a[b, 1]
    dz = bodies.pos[b, 2] - a[b, 2]
    q = bodies.quat
    c = q[b, 0] * a[b, 3] + q[b, 1] * a[b, 4] + q[b, 2] * a[b, 5] + q[b, 3] * a[b, 6]
    s2 = 1.0 - c * c  # sin^2(theta/2), whatever the quaternions' signs
    if s2 < 0.0:
        s2 = 0.0
    return math.sqrt(dx * dx + dy * dy + dz * dz) + 2.0 * bodies.bound[b] * math.sqrt(s2)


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
            if config.sleep_wake == WAKE_EXACT:
                bodies.calm_time[b] = 0.0
            else:  # still where it slept: calm until it moves itself (module docstring)
                bodies.calm_time[b] = config.sleep_time
                set_anchor(bodies, b)
            n_woken += 1
    return n_woken


@njit
def is_candidate(bodies, b, config):
    """Is awake free body b calm enough to fall asleep (the configured rule)?"""
    if bodies.calm_time[b] < config.sleep_time:
        return False
    return config.sleep_wake == WAKE_EXACT or \
        _speed2(bodies, b) < config.sleep_speed * config.sleep_speed


@njit
def count_calm(bodies, config):
    """Advance each awake free body's calm time by dt, or reset it; returns the number of
    candidates. The exact rule: calm while the speed and the angular speed times the bounding
    radius are below sleep_speed. The speed rule: calm while every point stays within
    sleep_speed x sleep_time of the spell's anchor pose (module docstring)."""
    s2 = config.sleep_speed * config.sleep_speed
    reach = config.sleep_speed * config.sleep_time
    w = bodies.omega
    n = 0
    for b in range(config.nb):
        if bodies.state[b] != BODY_FREE or bodies.asleep[b] != AWAKE:
            continue
        if config.sleep_wake == WAKE_EXACT:
            v2 = _speed2(bodies, b)
            w2 = (w[b, 0] * w[b, 0] + w[b, 1] * w[b, 1] + w[b, 2] * w[b, 2]) * \
                bodies.bound[b] ** 2
            if v2 < s2 and w2 < s2:
                bodies.calm_time[b] += config.dt
            else:
                bodies.calm_time[b] = 0.0
        else:
            if bodies.calm_time[b] > 0.0 and excursion(bodies, b) > reach:
                bodies.calm_time[b] = 0.0
            if bodies.calm_time[b] == 0.0:
                set_anchor(bodies, b)
            bodies.calm_time[b] += config.dt
        if is_candidate(bodies, b, config):
            n += 1
    return n


@njit
def sleep_pass(bodies, spheres, pairs, walls, n_pairs, config):
    """Put to sleep the candidates that nothing moving can reach. Returns the number."""
    asleep = bodies.asleep
    s_body = spheres.body
    n_cand = 0
    for b in range(config.nb):
        if bodies.state[b] == BODY_FREE and asleep[b] == AWAKE and \
                is_candidate(bodies, b, config) and \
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

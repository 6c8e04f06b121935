"""The step loop: kinematics -> neighbour lists (when due) -> contact forces (pairs, walls,
kernels in their cavities) -> integration -> walls moved; everything inside one jitted call so
no Python runs between steps."""

from __future__ import annotations

from engine.dem.cavity import cavity_forces
from engine.dem.contact import pair_forces
from engine.dem.integrate import integrate
from engine.dem.jit import njit
from engine.dem.kinematics import update_kinematics
from engine.dem.neighbours import build_pairs
from engine.dem.sleep import update_sleep
from engine.dem.state import (
    STAT_NCONTACTS,
    STAT_NEED_REBUILD,
    STAT_NPAIRS,
    STAT_NSLEEPING,
    STAT_NWALLCAND,
    STAT_REBUILDS,
    STAT_SLEEP_CLOCK,
    STAT_STATUS,
    STATUS_OK,
    STATUS_PAIR_OVERFLOW,
)
from engine.dem.walls import build_wall_candidates, wall_forces, wall_moved


@njit
def run_steps(nsteps, config, bodies, spheres, pairs, walls, tethers, tables, model, stats):
    """Advance the scene by up to nsteps steps; return the number of steps done.

    Stops early (stats[STAT_STATUS] = STATUS_PAIR_OVERFLOW, stats[STAT_NPAIRS] = -needed) when
    the pair buffers are too small; the caller grows them and calls again. The lists (sphere
    pairs and sphere-wall candidates) are rebuilt when a sphere or a wall has moved more than
    skin/2 since the last build, or on stats[STAT_NEED_REBUILD].
    With config.sleep_speed > 0, sleeping bodies are woken and put to sleep before the forces
    (engine/dem/sleep.py); stats[STAT_NSLEEPING] counts them.
    """
    dt = config.dt
    skin = config.skin
    nb = config.nb
    ns = config.ns
    nw = config.nw
    half_skin2 = 0.25 * skin * skin
    n_pairs = stats[STAT_NPAIRS]
    stats[STAT_STATUS] = STATUS_OK
    for step in range(nsteps):
        max_d2 = update_kinematics(bodies, spheres, nb)
        if stats[STAT_NEED_REBUILD] != 0 or max_d2 > half_skin2 or \
                wall_moved(walls, nw) > half_skin2:
            got = build_pairs(bodies, spheres, pairs, nb, skin, n_pairs)
            if got < 0:
                stats[STAT_STATUS] = STATUS_PAIR_OVERFLOW
                stats[STAT_NPAIRS] = got
                return step
            n_pairs = got
            stats[STAT_NPAIRS] = n_pairs
            stats[STAT_REBUILDS] += 1
            stats[STAT_NEED_REBUILD] = 0
            stats[STAT_NWALLCAND] = build_wall_candidates(bodies, spheres, walls, ns, nw, skin)
            for s in range(ns):
                for k in range(3):
                    spheres.pos_build[s, k] = spheres.pos[s, k]
        if config.sleep_speed > 0.0:
            stats[STAT_SLEEP_CLOCK] += 1
            check = stats[STAT_SLEEP_CLOCK] >= config.sleep_check
            if check:
                stats[STAT_SLEEP_CLOCK] = 0
            stats[STAT_NSLEEPING] = update_sleep(bodies, spheres, pairs, walls, n_pairs, config,
                                                 stats[STAT_NSLEEPING], check)
        for b in range(nb):
            for k in range(3):
                bodies.force[b, k] = 0.0
                bodies.torque[b, k] = 0.0
            bodies.roll[b] = 0.0
        nc = pair_forces(bodies, spheres, pairs, tables, model, n_pairs, dt,
                         config.sleep_speed > 0.0)
        nc += wall_forces(bodies, spheres, walls, tables, model, stats[STAT_NWALLCAND], nw, dt)
        if tethers.shell.shape[0] > 0:
            nc += cavity_forces(bodies, spheres, tethers, tables, model, dt)
        stats[STAT_NCONTACTS] = nc
        integrate(bodies, nb, config.gravity, dt, model)
        for w in range(nw):
            for k in range(3):
                walls.point[w, k] += dt * walls.vel[w, k]
    return nsteps

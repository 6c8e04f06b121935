"""The records the kernels receive: the scene's state as a few named groups of arrays.

Each record is a ``namedtuple`` (numba passes it to a jitted function as a typed tuple and reads
its fields by name at compile time, at no cost). ``engine.dem.simulation.Simulation`` owns the
arrays, keeps them as attributes (``sim.b_pos`` ...) and builds these records for each kernel
call; the kernels read and write the arrays in place. SI units throughout.

Bodies (rigid clumps; capacity NB)
    state (NB,) 0 inactive, 1 free, 2 fixed (moves with its velocity, feels nothing);
    pos (NB,3) centre of mass; vel (NB,3); quat (NB,4) unit quaternion (w,x,y,z) from the body
    (principal-axis) frame to space; angmom (NB,3) space-frame angular momentum; omega (NB,3)
    space-frame angular velocity (derived); invmass (NB,) (0 for a fixed body); inertia (NB,3)
    principal moments; bound (NB,) bounding radius about the centre of mass; first, count (NB,)
    its contiguous sphere range; rot (NB,3,3) rotation matrix and inv_inertia (NB,3,3) space-
    frame inverse inertia (derived); force, torque (NB,3) and roll (NB,) accumulators (roll:
    the summed type A rolling moment magnitude, applied by the integrator); asleep (NB,) sleep
    state (AWAKE / ASLEEP; WAKING and CANDIDATE only inside the sleep kernels) and calm_time
    (NB,) s, how long the body has been calm (engine/dem/sleep.py); anchor (NB,7) the pose
    (position, quaternion) at which its calm spell began (the ``speed`` rule only); hidden
    (NB,) 1 for a body felt only through its tether (a kernel inside a shell,
    engine/dem/cavity.py): left out of the pair list and the wall candidates; rot_quat (NB,4)
    the quaternion rot and inv_inertia were last computed from (NaN: none), so a free body
    whose quaternion has not changed since keeps them (engine/dem/kinematics.py).
Spheres (elements; capacity NS)
    local (NS,3) centre in the body frame; radius; type (material index); body; pos (NS,3)
    space position (derived); pos_build (NS,3) position at the last list build; wall_hist,
    wall_roll (NS*NW,3) tangential / rolling history against each wall (row s * NW + w).
Pairs (Verlet list; capacity NP), sorted by key = i * NS + j with i < j
    i, j, key; hist (NP,3) tangential displacement xi; roll (NP,3) rolling moment (type C only);
    live (NP,) int8, 0 only where both are zero (a separated pair reads one byte, not six
    numbers, to know it has no history to drop).
Walls (NW)
    kind 0 plane / 1 finite open cylinder; point (plane point, or cylinder base centre); axis
    (plane normal into the domain, or cylinder axis); radius (plane extent radius about its
    point, inf for unbounded; cylinder radius); length (cylinder length along the axis); vel
    (NW,3) prescribed velocity; type material; active; point_build (NW,3) point at the last
    candidate build; cand (NS*NW,) the sphere-wall candidate rows s * NW + w, ascending, the
    first stats[STAT_NWALLCAND] of them in use (engine/dem/walls.py).
Tethers (NK: kernels inside shells, engine/dem/cavity.py)
    shell (NK,) the shell's body; sphere (NK,) the kernel's (only) sphere; offset (NK,3) the
    cavity's centre in the shell's body frame; radius (NK,) the cavity's radius; type (NK,) the
    shell's material; hist, roll (NK,3) the contact's histories.
Tables (NT,NT): e_star, g_star, beta, mu_s, mu_r, k_coh (``materials.PairTables``).
Model: the variant id of each sub-model slot (``materials.MODEL_TABLE``) and the one float
    option (epsd_damping_ratio).
Config: dt, gravity (3 floats), skin, the used counts nb, ns, nw, and the sleep settings:
    sleep_speed (m/s, 0 = sleep off), sleep_time (s), sleep_check (steps between the passes
    that put calm bodies to sleep), sleep_wake (WAKE_EXACT / WAKE_SPEED).
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

from engine.dem.materials import MODEL_CHOICES, ModelSpec, PairTables

Bodies = namedtuple(
    "Bodies",
    ["state", "pos", "vel", "quat", "angmom", "omega", "invmass", "inertia", "bound", "first",
     "count", "rot", "inv_inertia", "force", "torque", "roll", "asleep", "calm_time", "anchor",
     "hidden", "rot_quat"],
)
Spheres = namedtuple(
    "Spheres", ["local", "radius", "type", "body", "pos", "pos_build", "wall_hist", "wall_roll"]
)
Pairs = namedtuple("Pairs", ["i", "j", "key", "hist", "roll", "live"])
Tethers = namedtuple("Tethers", ["shell", "sphere", "offset", "radius", "type", "hist", "roll"])
Walls = namedtuple("Walls", ["kind", "point", "axis", "radius", "length", "vel", "type", "active",
                             "point_build", "cand"])
Tables = namedtuple("Tables", ["e_star", "g_star", "beta", "mu_s", "mu_r", "k_coh"])
# one field per slot of materials.MODEL_TABLE, in its order, then the float option
Model = namedtuple("Model", [*MODEL_CHOICES, "epsd_damping_ratio"])
Config = namedtuple("Config", ["dt", "gravity", "skin", "nb", "ns", "nw", "sleep_speed",
                               "sleep_time", "sleep_check", "sleep_wake"])

# body states
BODY_INACTIVE, BODY_FREE, BODY_FIXED = 0, 1, 2
# sleep states (Bodies.asleep)
AWAKE, ASLEEP, WAKING, CANDIDATE = 0, 1, 2, 3
# what wakes a sleeper (SleepSettings.wake; the id is the position): "exact" = any moving
# partner; "speed" = only partners that moved more than the sleep speed allows (not exact,
# engine/dem/sleep.py)
SLEEP_WAKE_RULES = ("exact", "speed")
WAKE_EXACT, WAKE_SPEED = 0, 1
# wall kinds
WALL_PLANE, WALL_CYLINDER = 0, 1

# stats (int64 array the step loop reports through): slots and status codes
STAT_NPAIRS, STAT_REBUILDS, STAT_NEED_REBUILD, STAT_STATUS, STAT_NCONTACTS = 0, 1, 2, 3, 4
# sleepers now; steps since the last fall-asleep pass; sphere-wall candidate rows
STAT_NSLEEPING, STAT_SLEEP_CLOCK, STAT_NWALLCAND = 5, 6, 7
STATUS_OK, STATUS_PAIR_OVERFLOW = 0, 1
N_STATS = 8


def model_record(spec: ModelSpec) -> Model:
    """The kernels' model record of a resolved spec: ids as Python ints, the option a float."""
    ids = [MODEL_CHOICES[slot].index(getattr(spec, slot)) for slot in MODEL_CHOICES]
    return Model(*ids, float(spec.options["epsd_damping_ratio"]))


def tables_record(tables: PairTables) -> Tables:
    return Tables(tables.e_star, tables.g_star, tables.beta, tables.mu_s, tables.mu_r,
                  tables.k_coh)


def empty_stats() -> np.ndarray:
    stats = np.zeros(N_STATS, dtype=np.int64)
    stats[STAT_NEED_REBUILD] = 1
    return stats

"""The simulator's Python face: owns the state arrays, validates input, runs the jitted steps.

    sim = Simulation([nut, steel], {("nut", "nut"): PairProperties(...), ...}, dt=2e-5)
    sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
    b = sim.add_body(NUT_TEMPLATE, "nut", position=(0, 0, 0.05))
    sim.run(1000)

Arrays have a capacity and grow on demand (Python side, between calls); inside ``run`` no
Python runs between steps. SI units.

Why this module is longer than 500 lines: it is one class, the single owner of the state arrays
(storage and growth, building the scene, sleep control, running, views of the state); its
invariants (capacities, the pair-key stride, wall-history rows, the rebuild flag) tie those
parts together, and splitting the class would scatter them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from engine.dem import kinematics
from engine.dem import state as S
from engine.dem.integrate import kinetic_energy
from engine.dem.materials import Material, ModelSpec, PairProperties, build_pair_tables
from engine.dem.neighbours import build_pairs
from engine.dem.state import BODY_FIXED, BODY_FREE
from engine.dem.step import run_steps
from engine.dem.templates import ClumpTemplate
from engine.dem.walls import build_wall_candidates
from engine.params import TIME_STEP_FRACTION_RANGE, ParameterError


def rayleigh_time_step(radius: float, density: float, shear_modulus: float, poisson: float):
    """T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766), s (EDEM's Rayleigh time step)."""
    return math.pi * radius * math.sqrt(density / shear_modulus) / (0.1631 * poisson + 0.8766)


def hertz_contact_time(m_star: float, r_star: float, e_star: float, v: float) -> float:
    """Elastic Hertz contact duration t_c = 2.87 (m*^2 / (R* E*^2 v))^(1/5), s."""
    return 2.87 * (m_star**2 / (r_star * e_star**2 * v)) ** 0.2




def check_time_step_fraction(fraction: float) -> float:
    """The time step as a fraction of the Rayleigh step; refused outside [0.005, 0.5]."""
    f = float(fraction)
    lo, hi = TIME_STEP_FRACTION_RANGE
    if not (lo <= f <= hi) or not math.isfinite(f):
        raise ParameterError(
            "time_step_fraction",
            f"{fraction!r} outside the allowed range [0.005, 0.5] of the Rayleigh time step: "
            "above half of it a Hertz contact is resolved by too few steps and the "
            "integration becomes inaccurate or unstable; below 0.5 % runs are needlessly slow",
        )
    return f


def random_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """n uniformly distributed unit quaternions (w, x, y, z) (Shoemake's method)."""
    u = rng.random((3, n))
    q = np.empty((n, 4))
    for k in range(n):
        kinematics.uniform_quaternion(u[0, k], u[1, k], u[2, k], q[k])
    return q


def quat_to_matrix(q: Sequence[float] | np.ndarray) -> np.ndarray:
    out = np.empty((3, 3))
    kinematics.quat_to_matrix(np.asarray(q, dtype=np.float64), out)
    return out


@dataclass(frozen=True)
class SleepSettings:
    """Sleeping bodies (engine/dem/sleep.py): a free body whose speed and angular speed times
    its bounding radius stay below ``speed`` (m/s) for ``time`` (s) of continuous steps falls
    asleep when nothing moving can reach it, and wakes exactly when something moving can
    (``wake="exact"``). ``wake="speed"`` judges calm by how far the body moved (within speed x
    time of where its calm spell began) and wakes a sleeper only for partners that moved that
    far or are faster than ``speed``: not exact."""

    speed: float  # m/s
    time: float  # s
    # "exact": any moving body within reach wakes a sleeper; "speed": only bodies that moved
    # farther than speed x time in their calm spell or are faster than ``speed`` do (not
    # exact: see engine/dem/sleep.py)
    wake: str = "exact"

    def validate(self) -> None:
        if self.wake not in S.SLEEP_WAKE_RULES:
            raise ParameterError("sleep.wake", f"unknown rule {self.wake!r}; allowed: "
                                 + ", ".join(S.SLEEP_WAKE_RULES))
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ParameterError("sleep.speed", "must be a positive speed (m/s)")
        if not (self.time > 0 and math.isfinite(self.time)):
            raise ParameterError("sleep.time", "must be a positive duration (s)")


@dataclass
class Wall:
    kind: str  # "plane" or "cylinder"
    material: str
    index: int


class Simulation:
    """A DEM scene: materials, clump bodies, walls, contact model and time step."""

    def __init__(
        self,
        materials: Sequence[Material],
        pairs: Mapping[tuple[str, str], PairProperties],
        dt: float,
        model: ModelSpec | Mapping | None = None,
        gravity: Sequence[float] = (0.0, 0.0, -9.81),
        skin: float | None = None,
        body_capacity: int = 64,
        sleep: SleepSettings | None = None,
    ):
        self.materials = list(materials)
        self.material_index = {m.name: k for k, m in enumerate(self.materials)}
        if len(self.material_index) != len(self.materials):
            raise ParameterError("materials", "material names must be unique")
        self.pairs = dict(pairs)
        self.tables = build_pair_tables(self.materials, self.pairs)
        self.model = model if isinstance(model, ModelSpec) else ModelSpec.from_mapping(model)
        self.model_ids = self.model.ids()
        self._model_record = S.model_record(self.model)
        self._tables_record = S.tables_record(self.tables)
        if not (dt > 0 and math.isfinite(dt)):
            raise ParameterError("dt", "time step must be a positive number of seconds")
        self.dt = float(dt)
        self.gravity = np.asarray(gravity, dtype=np.float64).reshape(3)
        self._skin = skin
        self.time = 0.0
        self.steps = 0
        self.sphere_steps = 0  # sum over steps of the active sphere count
        self.nb = 0
        self.ns = 0
        self.nw = 0
        self.stats = S.empty_stats()
        self._alloc_bodies(body_capacity, body_capacity * 8)
        self._alloc_pairs(4 * body_capacity * 8)
        self._alloc_walls(0)
        self.t_shell = np.zeros(0, dtype=np.int64)  # kernels inside shells (engine/dem/cavity)
        self.t_sphere = np.zeros(0, dtype=np.int64)
        self.t_offset = np.zeros((0, 3))
        self.t_radius = np.zeros(0)
        self.t_type = np.zeros(0, dtype=np.int64)
        self.t_hist = np.zeros((0, 3))
        self.t_roll = np.zeros((0, 3))
        self.body_template: list[int] = []
        self.templates: list[ClumpTemplate] = []
        self.min_sphere_radius = math.inf
        self.sleep: SleepSettings | None = None
        self._wall_snapshot: tuple[bytes, bytes] | None = None
        self.set_sleep(sleep)

    # ------------------------------------------------------------------ storage
    def _alloc_bodies(self, nb_cap: int, ns_cap: int) -> None:
        def grow(old, shape, dtype=np.float64, fill=0):
            new = np.full(shape, fill, dtype=dtype)
            if old is not None:
                new[: old.shape[0]] = old
            return new

        g = getattr
        self.b_state = grow(g(self, "b_state", None), nb_cap, np.int64)
        self.b_pos = grow(g(self, "b_pos", None), (nb_cap, 3))
        self.b_vel = grow(g(self, "b_vel", None), (nb_cap, 3))
        self.b_quat = grow(g(self, "b_quat", None), (nb_cap, 4))
        self.b_angmom = grow(g(self, "b_angmom", None), (nb_cap, 3))
        self.b_omega = grow(g(self, "b_omega", None), (nb_cap, 3))
        self.b_invmass = grow(g(self, "b_invmass", None), nb_cap)
        self.b_mass = grow(g(self, "b_mass", None), nb_cap)
        self.b_inertia = grow(g(self, "b_inertia", None), (nb_cap, 3), fill=1.0)
        self.b_bound = grow(g(self, "b_bound", None), nb_cap)
        self.b_first = grow(g(self, "b_first", None), nb_cap, np.int64)
        self.b_count = grow(g(self, "b_count", None), nb_cap, np.int64)
        self.b_material = grow(g(self, "b_material", None), nb_cap, np.int64)
        self.b_rot = grow(g(self, "b_rot", None), (nb_cap, 3, 3))
        self.b_invI = grow(g(self, "b_invI", None), (nb_cap, 3, 3))
        self.b_force = grow(g(self, "b_force", None), (nb_cap, 3))
        self.b_torque = grow(g(self, "b_torque", None), (nb_cap, 3))
        self.b_roll = grow(g(self, "b_roll", None), nb_cap)
        self.b_asleep = grow(g(self, "b_asleep", None), nb_cap, np.int64)
        self.b_calm = grow(g(self, "b_calm", None), nb_cap)
        self.b_anchor = grow(g(self, "b_anchor", None), (nb_cap, 7))
        self.b_hidden = grow(g(self, "b_hidden", None), nb_cap, np.int64)
        self.b_rot_quat = grow(g(self, "b_rot_quat", None), (nb_cap, 4), fill=np.nan)
        old_ns_cap = int(g(self, "s_radius").shape[0]) if hasattr(self, "s_radius") else 0
        if ns_cap != old_ns_cap:
            self.s_local = grow(g(self, "s_local", None), (ns_cap, 3))
            self.s_radius = grow(g(self, "s_radius", None), ns_cap)
            self.s_type = grow(g(self, "s_type", None), ns_cap, np.int64)
            self.s_body = grow(g(self, "s_body", None), ns_cap, np.int64)
            self.s_pos = grow(g(self, "s_pos", None), (ns_cap, 3))
            self.s_pos_build = grow(g(self, "s_pos_build", None), (ns_cap, 3))
            if hasattr(self, "s_wall_hist"):
                self._alloc_walls(self.nw)
            if hasattr(self, "p_key"):  # keys are i * ns_cap + j: renumber for the new stride
                self.p_key[:] = self.p_i * ns_cap + self.p_j

    def _alloc_pairs(self, cap: int) -> None:
        n = int(self.stats[S.STAT_NPAIRS]) if hasattr(self, "p_i") else 0
        old = [getattr(self, a, None) for a in ("p_i", "p_j", "p_key", "p_hist", "p_roll",
                                                 "p_live")]
        self.p_i = np.zeros(cap, dtype=np.int64)
        self.p_j = np.zeros(cap, dtype=np.int64)
        self.p_key = np.full(cap, np.iinfo(np.int64).max, dtype=np.int64)
        self.p_hist = np.zeros((cap, 3))
        self.p_roll = np.zeros((cap, 3))
        self.p_live = np.zeros(cap, dtype=np.int8)
        if n > 0:
            for new, o in zip(
                (self.p_i, self.p_j, self.p_key, self.p_hist, self.p_roll, self.p_live), old,
                strict=True,
            ):
                if o is not None:
                    new[:n] = o[:n]

    def _alloc_walls(self, nw: int) -> None:
        ns_cap = self.s_radius.shape[0]
        old_h = getattr(self, "s_wall_hist", None)
        old_r = getattr(self, "s_wall_roll", None)
        old_nw = getattr(self, "_hist_nw", 0)
        self.s_wall_hist = np.zeros((ns_cap * max(nw, 1), 3))
        self.s_wall_roll = np.zeros((ns_cap * max(nw, 1), 3))
        if old_h is not None and old_nw == nw and nw > 0:
            n_old = old_h.shape[0]
            self.s_wall_hist[:n_old] = old_h
            self.s_wall_roll[:n_old] = old_r
        self._hist_nw = nw
        # the candidate rows index the histories: rebuilt before the next step
        self.w_cand = np.zeros(ns_cap * max(nw, 1), dtype=np.int64)
        self.stats[S.STAT_NWALLCAND] = 0
        self.stats[S.STAT_NEED_REBUILD] = 1
        if not hasattr(self, "w_kind"):
            self.w_kind = np.zeros(0, dtype=np.int64)
            self.w_point = np.zeros((0, 3))
            self.w_dir = np.zeros((0, 3))
            self.w_radius = np.zeros(0)
            self.w_length = np.zeros(0)
            self.w_vel = np.zeros((0, 3))
            self.w_type = np.zeros(0, dtype=np.int64)
            self.w_active = np.zeros(0, dtype=np.int64)
            self.w_point_build = np.zeros((0, 3))
            self.walls: list[Wall] = []

    @property
    def skin(self) -> float:
        if self._skin is not None:
            return self._skin
        # a fifth of the smallest element radius: lists rebuilt every ~10-40 steps in a pile
        return 0.4 * self.min_sphere_radius if math.isfinite(self.min_sphere_radius) else 1e-3

    # ------------------------------------------------------------------ building the scene
    def _material_id(self, name: str, field: str) -> int:
        if name not in self.material_index:
            raise ParameterError(
                field, f"unknown material {name!r}; known: " + ", ".join(self.material_index)
            )
        return self.material_index[name]

    def add_body(
        self,
        template: ClumpTemplate,
        material: str,
        position: Sequence[float] | np.ndarray,
        quaternion: Sequence[float] | np.ndarray = (1.0, 0.0, 0.0, 0.0),
        velocity: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        angular_velocity: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
        scale: float = 1.0,
        fixed: bool = False,
    ) -> int:
        """Add one rigid clump; returns its body index. Quaternion (w, x, y, z), body frame =
        the template's principal frame. A fixed body moves with its velocity and feels nothing.
        """
        mat = self._material_id(material, "material")
        if not (scale > 0 and math.isfinite(scale)):
            raise ParameterError("scale", "size scale must be a positive number")
        q = np.asarray(quaternion, dtype=np.float64)
        qn = float(np.linalg.norm(q))
        if q.shape != (4,) or not math.isfinite(qn) or qn == 0:
            raise ParameterError("quaternion", "expected 4 finite numbers (w, x, y, z), not all 0")
        q = q / qn
        k = len(template.sphere_radius)
        if self.nb + 1 > self.b_state.shape[0] or self.ns + k > self.s_radius.shape[0]:
            nb_cap = max(2 * self.b_state.shape[0], self.nb + 1)
            ns_cap = max(2 * self.s_radius.shape[0], self.ns + k)
            self._alloc_bodies(nb_cap, ns_cap)
        try:
            t_index = next(i for i, t in enumerate(self.templates) if t is template)
        except StopIteration:
            self.templates.append(template)
            t_index = len(self.templates) - 1
        b, s0 = self.nb, self.ns
        density = self.materials[mat].density
        mass = template.mass(density) * scale**3
        inertia = np.asarray(template.inertia(density)) * scale**5
        self.b_state[b] = BODY_FIXED if fixed else BODY_FREE
        self.b_pos[b] = position
        self.b_vel[b] = velocity
        self.b_quat[b] = q
        self.b_rot_quat[b] = np.nan  # its rotation matrix and inverse inertia are not made yet
        self.b_mass[b] = mass
        self.b_invmass[b] = 0.0 if fixed else 1.0 / mass
        self.b_inertia[b] = inertia
        self.b_bound[b] = template.bounding_radius * scale
        self.b_first[b] = s0
        self.b_count[b] = k
        self.b_material[b] = mat
        R = quat_to_matrix(q)
        w = np.asarray(angular_velocity, dtype=np.float64)
        # L = R diag(I) R^T omega (space frame)
        self.b_angmom[b] = R @ (inertia * (R.T @ w)) if not fixed else 0.0
        self.b_omega[b] = w
        self.s_local[s0 : s0 + k] = template.sphere_pos * scale
        self.s_radius[s0 : s0 + k] = template.sphere_radius * scale
        self.s_type[s0 : s0 + k] = mat
        self.s_body[s0 : s0 + k] = b
        self.s_pos[s0 : s0 + k] = np.asarray(position) + (template.sphere_pos * scale) @ R.T
        self.s_wall_hist[s0 * self.nw : (s0 + k) * self.nw] = 0.0
        self.s_wall_roll[s0 * self.nw : (s0 + k) * self.nw] = 0.0
        self.body_template.append(t_index)
        self.min_sphere_radius = min(self.min_sphere_radius, float(template.sphere_radius.min())
                                     * scale)
        self.nb += 1
        self.ns += k
        self.stats[S.STAT_NEED_REBUILD] = 1
        return b

    def _add_wall(self, kind, point, direction, radius, length, velocity, material) -> int:
        mat = self._material_id(material, "walls.material")
        d = np.asarray(direction, dtype=np.float64)
        norm = float(np.linalg.norm(d))
        if d.shape != (3,) or not math.isfinite(norm) or norm == 0:
            raise ParameterError("walls.direction", "expected a non-zero 3-vector")
        self.w_kind = np.append(self.w_kind, kind)
        self.w_point = np.vstack([self.w_point, np.asarray(point, dtype=np.float64)])
        self.w_dir = np.vstack([self.w_dir, d / norm])
        self.w_radius = np.append(self.w_radius, float(radius))
        self.w_length = np.append(self.w_length, float(length))
        self.w_vel = np.vstack([self.w_vel, np.asarray(velocity, dtype=np.float64)])
        self.w_type = np.append(self.w_type, mat)
        self.w_active = np.append(self.w_active, 1)
        self.w_point_build = np.vstack([self.w_point_build, self.w_point[-1]])
        self.nw += 1
        self._alloc_walls(self.nw)  # wall histories restart (walls are added before running)
        self.walls.append(Wall("plane" if kind == S.WALL_PLANE else "cylinder", material,
                               self.nw - 1))
        return self.nw - 1

    def add_plane(self, point, normal, material: str, extent: float = math.inf,
                  velocity=(0.0, 0.0, 0.0)) -> int:
        """A flat wall through ``point`` facing ``normal``; contact only within ``extent`` of
        the point (a finite round plate), infinite by default."""
        return self._add_wall(S.WALL_PLANE, point, normal, extent, 0.0, velocity, material)

    def add_cylinder(self, base, axis, radius: float, length: float, material: str,
                     velocity=(0.0, 0.0, 0.0)) -> int:
        """An open tube of zero wall thickness from ``base`` along ``axis``: its inner and outer
        surfaces and both rims are felt (nuts flowing out under a rising edge touch the rim)."""
        if not (radius > 0 and length > 0):
            raise ParameterError("walls.radius", "cylinder radius and length must be positive")
        return self._add_wall(S.WALL_CYLINDER, base, axis, radius, length, velocity, material)

    def set_wall_velocity(self, wall: int, velocity: Sequence[float]) -> None:
        self.w_vel[wall] = velocity

    def add_kernel(self, shell: int, radius: float, material: str, cavity_radius: float,
                   offset: Sequence[float] = (0.0, 0.0, 0.0)) -> int:
        """A kernel inside shell body ``shell``: a free sphere of ``radius`` (m) and
        ``material``, in a spherical cavity of ``cavity_radius`` centred at ``offset`` (the
        shell's body frame, m), touching only the cavity wall (engine/dem/cavity.py). It starts
        at the cavity's centre with the shell's velocity. Returns the kernel's body index. The
        shell's own mass is unchanged: give the shell's material the density that leaves the
        nut's total mass right. Not with sleeping bodies (a tether is no Verlet-list pair)."""
        if self.sleep is not None:
            raise ParameterError("kernel", "kernels and sleeping bodies do not combine")
        if not (0 <= shell < self.nb) or self.b_state[shell] == 0:
            raise ParameterError("kernel.shell", f"no such body {shell}")
        if not (radius > 0 and cavity_radius > radius and math.isfinite(cavity_radius)):
            raise ParameterError("kernel.cavity_radius",
                                 "the cavity must be larger than the kernel (both > 0)")
        from engine.dem.templates import make_template

        local = np.asarray(offset, dtype=np.float64).reshape(3)
        R = quat_to_matrix(self.b_quat[shell])
        centre = self.b_pos[shell] + R @ local
        tpl = make_template([(0.0, 0.0, 0.0, radius)], name="kernel", units="m")
        omega = self.b_omega[shell]
        vel = self.b_vel[shell] + np.cross(omega, centre - self.b_pos[shell])
        body = self.add_body(tpl, material, centre, self.b_quat[shell], velocity=vel)
        self.b_hidden[body] = 1
        self.t_shell = np.append(self.t_shell, shell)
        self.t_sphere = np.append(self.t_sphere, self.b_first[body])
        self.t_offset = np.vstack([self.t_offset, local])
        self.t_radius = np.append(self.t_radius, float(cavity_radius))
        self.t_type = np.append(self.t_type, self.s_type[self.b_first[shell]])
        self.t_hist = np.vstack([self.t_hist, np.zeros(3)])
        self.t_roll = np.vstack([self.t_roll, np.zeros(3)])
        return body

    # ------------------------------------------------------------------ sleeping bodies
    def set_sleep(self, sleep: SleepSettings | None) -> None:
        """Enable sleeping bodies with these thresholds, or disable them (None: every sleeper
        wakes). Off by default."""
        if sleep is not None:
            sleep.validate()
            if getattr(self, "t_shell", np.zeros(0)).size:
                raise ParameterError("sleep", "kernels and sleeping bodies do not combine")
        else:
            self.wake()
        self.sleep = sleep

    @property
    def n_sleeping(self) -> int:
        """How many bodies sleep now."""
        return int(self.stats[S.STAT_NSLEEPING])

    def sleeping(self) -> np.ndarray:
        """Indices of the sleeping bodies."""
        return np.flatnonzero(self.b_asleep[: self.nb] == S.ASLEEP)

    def wake(self, bodies: np.ndarray | Sequence[int] | None = None) -> None:
        """Wake the given bodies (default all). Needed after changing a body's state from Python
        (velocity, position): the kernels only see changes they make themselves, new bodies,
        removed bodies and wall changes."""
        idx = slice(0, self.nb) if bodies is None else np.asarray(bodies, dtype=np.int64)
        self.b_asleep[idx] = S.AWAKE
        self.b_calm[idx] = 0.0
        self.stats[S.STAT_NSLEEPING] = int(np.sum(self.b_asleep[: self.nb] == S.ASLEEP))

    def _wake_partners(self, bodies: np.ndarray) -> None:
        """Wake the sleepers in the Verlet list with any of these bodies (they lose a contact)."""
        n = int(self.stats[S.STAT_NPAIRS])
        bi, bj = self.s_body[self.p_i[:n]], self.s_body[self.p_j[:n]]
        gone = np.zeros(self.nb, dtype=bool)
        gone[bodies] = True
        partners = np.union1d(bj[gone[bi]], bi[gone[bj]])
        if partners.size:
            self.wake(partners)

    def _walls_changed(self) -> bool:
        """Did Python change a wall (moved it, (de)activated it) since the last run?"""
        snap = (self.w_point.tobytes(), self.w_active.tobytes())
        changed = self._wall_snapshot is not None and snap != self._wall_snapshot
        self._wall_snapshot = snap
        return changed

    def remove_bodies(self, bodies: np.ndarray) -> None:
        """Deactivate bodies (they leave the scene; their slots are not reused)."""
        bodies = np.asarray(bodies, dtype=np.int64)
        if bodies.size and self.t_shell.size:  # a shell's kernel leaves with it
            kernels = self.s_body[self.t_sphere[np.isin(self.t_shell, bodies)]]
            bodies = np.union1d(bodies, kernels)
        if bodies.size:
            if self.n_sleeping:
                self._wake_partners(bodies)
            self.wake(bodies)
            self.b_state[bodies] = 0
            self.b_vel[bodies] = 0.0
            self.b_angmom[bodies] = 0.0
            self.b_omega[bodies] = 0.0
            self.stats[S.STAT_NEED_REBUILD] = 1

    # ------------------------------------------------------------------ running
    def run(self, nsteps: int) -> None:
        """Advance nsteps time steps (grows the pair buffers when the kernel asks)."""
        done = 0
        if self._walls_changed():
            self.stats[S.STAT_NEED_REBUILD] = 1  # the sphere-wall candidates
            if self.n_sleeping:
                self.wake()  # a wall a sleeper rests on may have gone
        active_spheres = int(self.b_count[: self.nb][self.b_state[: self.nb] != 0].sum())
        while done < nsteps:
            got = run_steps(nsteps - done, self._config(), self._bodies(), self._spheres(),
                            self._pairs(), self._walls(), self._tethers(), self._tables_record,
                            self._model_record, self.stats)
            done += got
            self.steps += got
            self.time += got * self.dt
            self.sphere_steps += got * active_spheres
            if self.stats[S.STAT_STATUS] == S.STATUS_PAIR_OVERFLOW:
                needed = int(-self.stats[S.STAT_NPAIRS])
                self.stats[S.STAT_NPAIRS] = self._n_pairs_kept
                self._alloc_pairs(int(needed * 1.5) + 64)
                self.stats[S.STAT_NEED_REBUILD] = 1
            self._n_pairs_kept = int(self.stats[S.STAT_NPAIRS])
        self._walls_changed()  # the kernels moved the walls: that is no change from Python

    _n_pairs_kept = 0

    def rebuild_neighbours(self) -> None:
        """Rebuild the Verlet list now (normally done inside ``run`` when needed)."""
        self.refresh()
        while True:
            got = build_pairs(self._bodies(), self._spheres(), self._pairs(), self.nb,
                              self.skin, int(self.stats[S.STAT_NPAIRS]))
            if got >= 0:
                break
            self._alloc_pairs(int(-got * 1.5) + 64)
        self.stats[S.STAT_NPAIRS] = got
        self.stats[S.STAT_NWALLCAND] = build_wall_candidates(
            self._bodies(), self._spheres(), self._walls(), self.ns, self.nw, self.skin)
        self.stats[S.STAT_NEED_REBUILD] = 0
        self._n_pairs_kept = got
        self.s_pos_build[: self.ns] = self.s_pos[: self.ns]

    def verlet_pairs(self) -> set[tuple[int, int]]:
        """The sphere pairs currently in the Verlet list."""
        n = int(self.stats[S.STAT_NPAIRS])
        return set(zip(self.p_i[:n].tolist(), self.p_j[:n].tolist(), strict=True))

    def refresh(self) -> None:
        """Recompute derived state (sphere positions, omega) without stepping."""
        kinematics.update_kinematics(self._bodies(), self._spheres(), self.nb)

    # ------------------------------------------------------------------ the kernels' records
    # Built for each kernel call from the arrays (which are replaced when they grow); building
    # one costs microseconds.
    def _bodies(self) -> S.Bodies:
        return S.Bodies(self.b_state, self.b_pos, self.b_vel, self.b_quat, self.b_angmom,
                        self.b_omega, self.b_invmass, self.b_inertia, self.b_bound, self.b_first,
                        self.b_count, self.b_rot, self.b_invI, self.b_force, self.b_torque,
                        self.b_roll, self.b_asleep, self.b_calm, self.b_anchor,
                        self.b_hidden, self.b_rot_quat)

    def _spheres(self) -> S.Spheres:
        return S.Spheres(self.s_local, self.s_radius, self.s_type, self.s_body, self.s_pos,
                         self.s_pos_build, self.s_wall_hist, self.s_wall_roll)

    def _pairs(self) -> S.Pairs:
        return S.Pairs(self.p_i, self.p_j, self.p_key, self.p_hist, self.p_roll,
                       self.p_live)

    def _walls(self) -> S.Walls:
        return S.Walls(self.w_kind, self.w_point, self.w_dir, self.w_radius, self.w_length,
                       self.w_vel, self.w_type, self.w_active, self.w_point_build, self.w_cand)

    def _tethers(self) -> S.Tethers:
        return S.Tethers(self.t_shell, self.t_sphere, self.t_offset, self.t_radius, self.t_type,
                         self.t_hist, self.t_roll)

    def _config(self) -> S.Config:
        g = self.gravity
        speed, time, check, wake = 0.0, 0.0, 1, S.WAKE_EXACT
        if self.sleep is not None:
            wake = S.SLEEP_WAKE_RULES.index(self.sleep.wake)
            speed, time = float(self.sleep.speed), float(self.sleep.time)
            # calm bodies are put to sleep at most 10 % of the sleep time late; the pass costs
            # about as much as one sweep of the pair list
            check = max(1, int(0.1 * time / self.dt))
        return S.Config(self.dt, (float(g[0]), float(g[1]), float(g[2])), float(self.skin),
                        self.nb, self.ns, self.nw, speed, time, check, wake)

    # ------------------------------------------------------------------ views of the state
    def active(self) -> np.ndarray:
        return np.flatnonzero(self.b_state[: self.nb] != 0)

    def free(self) -> np.ndarray:
        return np.flatnonzero(self.b_state[: self.nb] == BODY_FREE)

    def kinetic_energy(self) -> tuple[float, float]:
        """(translational, rotational) kinetic energy of the free bodies, J."""
        return kinetic_energy(self._bodies(), self.nb)

    def sphere_state(self, bodies: np.ndarray | None = None):
        """(positions (n,3), radii (n,), body index (n,)) of the spheres of the given (default
        all active) bodies, with positions up to date."""
        self.refresh()
        if bodies is None:
            bodies = self.active()
        mask = np.isin(self.s_body[: self.ns], bodies)
        return self.s_pos[: self.ns][mask].copy(), self.s_radius[: self.ns][mask].copy(), \
            self.s_body[: self.ns][mask].copy()

    def body_states(self, bodies: Sequence[int] | np.ndarray) -> list[dict]:
        """Position, quaternion, velocity and angular velocity (SI, lists) and whether it is
        still in the scene, for each given body; one refresh for all."""
        self.refresh()
        idx = np.asarray(bodies, dtype=np.int64)
        columns = zip(self.b_pos[idx].tolist(), self.b_quat[idx].tolist(),
                      self.b_vel[idx].tolist(), self.b_omega[idx].tolist(),
                      (self.b_state[idx] != 0).tolist(), strict=True)
        return [{"position": p, "quaternion": q, "velocity": v, "angular_velocity": w,
                 "active": a} for p, q, v, w, a in columns]

    def body_state(self, b: int) -> dict:
        """The state of one body (see ``body_states``)."""
        return self.body_states([b])[0]

    def contact_pairs(self) -> set[tuple[int, int]]:
        """The sphere pairs in geometric contact now (from the Verlet list)."""
        self.refresh()
        n = int(self.stats[S.STAT_NPAIRS])
        i, j = self.p_i[:n], self.p_j[:n]
        d = np.linalg.norm(self.s_pos[i] - self.s_pos[j], axis=1)
        touching = d < self.s_radius[i] + self.s_radius[j]
        return set(zip(i[touching].tolist(), j[touching].tolist(), strict=False))


def warm_up() -> None:
    """Compile every kernel (or load it from the disk cache) on a two-body scene."""
    from engine.dem.templates import NUT_TEMPLATE

    nut = Material("nut", 875.0, 0.3, 7.5e6)
    steel = Material("steel", 7850.0, 0.3, 7.0e10)
    pp = PairProperties(0.4, 0.5, 0.3)
    for rolling in ("type_a", "relative", "epsd"):
        sim = Simulation([nut, steel], {("nut", "nut"): pp, ("nut", "steel"): pp,
                                        ("steel", "steel"): pp}, dt=2e-5,
                         model={"rolling": rolling})
        sim.add_plane((0, 0, 0), (0, 0, 1), "steel")
        sim.add_cylinder((0, 0, 0), (0, 0, 1), 0.04, 0.1, "steel")
        sim.add_body(NUT_TEMPLATE, "nut", (0, 0, 0.008))
        sim.add_body(NUT_TEMPLATE, "nut", (0.001, 0, 0.023))
        sim.run(5)
        sim.kinetic_energy()

"""The cylinder-lifting stacking-angle test (docs/study.md, docs/stacking.md) as ordered stages.

fill    the factory above the cylinder generates nuts (200/s in batches of 10) until the bed
        reaches the rim (or a set count), then waits until every nut has come down
settle  until the rms speed of the nuts is below a threshold (time cap)
lift    the cylinder rises at 0.05 m/s until its bottom rim clears the pile top (time cap)
settle  again, until at rest (time cap)
measure angle of repose by the surface and silhouette methods, atan(2H/D), profile, counts

Nuts that leave the plate (fall over its edge) are removed and counted. Everything inside is
SI; the preset settings use mm where users type them (names end in ``_mm``).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict
from pathlib import Path

import numpy as np

from engine import ENGINE_VERSION
from engine.dem.factory import CylinderRegion, Factory
from engine.dem.materials import Material, ModelSpec, PairProperties
from engine.dem.simulation import Simulation, SleepSettings, rayleigh_time_step
from engine.dem.templates import NUT_TEMPLATE, ClumpTemplate, template_from_spec
from engine.params import ParameterError, validate_parameters
from engine.result import Progress, StackingResult, StageRecord
from engine.scenes.presets import (  # noqa: F401  (re-exported)
    PRESETS,
    StackingSettings,
    protocol_of,
    resolve_settings,
)

# packing fraction the flush fill and the time estimate assume for nuts in the tube, to
# project the level of the nuts still falling (the bed's measured level ends the fill)
FLUSH_PACKING = 0.6


def materials_from_parameters(p: Mapping[str, float], cohesion_nut_nut: float = 0.0,
                              cohesion_nut_steel: float = 0.0):
    """Materials and pair properties of the nut / steel scene from the public parameters (and
    the cohesion energy densities, J/m3, read by the "sjkr" and "sjkr_net" cohesion models only)."""
    nut = Material("nut", p["nut.density"], p["nut.poisson_ratio"], p["nut.shear_modulus"])
    steel = Material("steel", p["steel.density"], p["steel.poisson_ratio"],
                     p["steel.shear_modulus"])
    nn = PairProperties(p["nut-nut.restitution"], p["nut-nut.static_friction"],
                        p["nut-nut.rolling_friction"], cohesion_nut_nut)
    ns = PairProperties(p["nut-steel.restitution"], p["nut-steel.static_friction"],
                        p["nut-steel.rolling_friction"], cohesion_nut_steel)
    # steel never touches steel here; the entry only completes the table
    return [nut, steel], {("nut", "nut"): nn, ("nut", "steel"): ns, ("steel", "steel"): ns}


def _bed_level(sim: Simulation, bodies: np.ndarray, n_sectors: int) -> float:
    """Median over azimuthal sectors of the highest sphere top of the given bodies, m."""
    if bodies.size == 0:
        return 0.0
    sp, sr, sb = sim.sphere_state(bodies)
    sector = ((np.arctan2(sp[:, 1], sp[:, 0]) + np.pi) / (2 * np.pi) * n_sectors).astype(int)
    tops = np.zeros(n_sectors)
    np.maximum.at(tops, np.clip(sector, 0, n_sectors - 1), sp[:, 2] + sr)
    return float(np.median(tops))


def simulated_time_estimate(settings, nut_volume: float) -> float:
    """Simulated seconds a run is expected to take (the progress fraction's denominator): the
    factory's generation window, about 0.4 s for the last nuts to land and 0.4 s to settle, the
    lift over 0.9 of the tube's height (0.74-0.98 measured on `quick` and `paper`) and 0.3 s
    of final settling. A run at the high-friction corners takes longer (the fill runs to its
    cap); the reported estimate then grows with the run."""
    rc = settings.cylinder_diameter_mm / 2000.0
    hc = settings.cylinder_height_mm / 1000.0
    if settings.fill_protocol == "overflow":
        n = settings.n_particles
    else:  # flush: the tube's capacity at the flush fill's packing fraction, at most the cap
        n = FLUSH_PACKING * math.pi * rc * rc * hc / nut_volume
        if settings.n_particles > 0:
            n = min(n, settings.n_particles)
    return n / settings.factory_rate + 0.4 + 0.4 + 0.9 * hc / settings.lift_speed + 0.3


class _Clock:
    """Runs a simulation in chunks, reports progress, removes nuts that leave the plate."""

    def __init__(self, sim: Simulation, plate_radius: float, progress, n_stages: int,
                 estimate: float):
        self.sim = sim
        self.plate_radius = plate_radius
        self.progress = progress
        self.n_stages = n_stages
        self.estimate = estimate
        self.removed = 0
        self.stage = ""
        self.stage_index = 0
        self.t_wall0 = time.perf_counter()
        self.last_report = -1.0
        self.chunk = max(1, int(round(0.005 / sim.dt)))

    def advance(self, steps: int | None = None) -> None:
        sim = self.sim
        sim.run(steps or self.chunk)
        act = sim.active()
        if act.size:
            p = sim.b_pos[act]
            gone = act[(p[:, 2] < -0.05) | (np.hypot(p[:, 0], p[:, 1]) > 2 * self.plate_radius)]
            if gone.size:
                sim.remove_bodies(gone)
                self.removed += int(gone.size)
        self.report()

    def report(self, force: bool = False) -> None:
        if self.progress is None:
            return
        now = time.perf_counter()
        if not force and now - self.last_report < 0.5:
            return
        self.last_report = now
        wall = now - self.t_wall0
        sim = self.sim
        self.progress(Progress(
            stage=self.stage, stage_index=self.stage_index, n_stages=self.n_stages,
            sim_time_s=sim.time, sim_time_estimate_s=max(self.estimate, sim.time),
            n_particles=int(sim.active().size),
            sphere_steps_per_s=sim.sphere_steps / wall if wall > 0 else 0.0,
            fraction=min(1.0, sim.time / max(self.estimate, 1e-9)),
        ))

    def rms_speed(self) -> float:
        sim = self.sim
        free = sim.free()
        if free.size == 0:
            return 0.0
        et, er = sim.kinetic_energy()
        return math.sqrt(2.0 * (et + er) / float(sim.b_mass[free].sum()))


def run_stacking(
    parameters: Mapping[str, float],
    preset: str = "quick",
    seed: int = 0,
    progress: Callable[[Progress], None] | None = None,
    out_dir: str | Path | None = None,
    model: Mapping | None = None,
    overrides: Mapping[str, object] | None = None,
    on_stage: Callable[[str, Simulation], None] | None = None,
) -> StackingResult:
    """Run the whole stacking-angle protocol; see ``engine.api.run_stacking_angle``.

    ``on_stage(name, sim)``, for benchmarks, is called as each stage ("fill", "settle", "lift",
    "settle2") starts, before anything of it runs; what it does to ``sim`` is its own affair
    (``benchmarks/bench_scatter.py`` kicks the bed before the lift)."""
    params = validate_parameters(parameters)
    settings = resolve_settings(preset, overrides)
    spec = ModelSpec.from_mapping(model)
    if not isinstance(seed, int) or seed < 0:
        raise ParameterError("seed", "must be a non-negative integer")
    template: ClumpTemplate = (
        NUT_TEMPLATE if settings.template == "nut" else template_from_spec(settings.template)
    )
    t_start = time.perf_counter()
    rng = np.random.default_rng(seed)
    materials, pairs = materials_from_parameters(params, settings.cohesion_nut_nut,
                                                 settings.cohesion_nut_steel)
    factory = Factory(template, "nut", CylinderRegion(0, 0, 0, 0, 0), size_sd=settings.size_sd)
    r_min = float(template.sphere_radius.min()) * factory.min_scale()
    dt = settings.time_step_fraction * rayleigh_time_step(
        r_min, params["nut.density"], params["nut.shear_modulus"], params["nut.poisson_ratio"]
    )
    sleep = (SleepSettings(settings.sleep_speed, settings.sleep_time, settings.sleep_rule)
             if settings.sleep_speed > 0 else None)
    sim = Simulation(materials, pairs, dt=dt, model=spec, body_capacity=256, sleep=sleep)
    rc = settings.cylinder_diameter_mm / 2000.0
    hc = settings.cylinder_height_mm / 1000.0
    plate_r = settings.plate_radius_mm / 1000.0
    sim.add_plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), "steel", extent=plate_r)
    cyl = sim.add_cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), rc, hc, "steel")
    region_z = hc + settings.factory_gap_mm / 1000.0
    factory.region = CylinderRegion(0.0, 0.0, settings.factory_radius_m(), region_z,
                                    region_z + settings.factory_depth_mm / 1000.0)
    factory.velocity = (0.0, 0.0, -settings.factory_speed)

    lift_cap = (hc + 0.05) / settings.lift_speed
    estimate = simulated_time_estimate(settings, template.volume)
    clock = _Clock(sim, plate_r, progress, 4, estimate)
    stages: list[StageRecord] = []

    def stage(name: str, index: int):
        clock.stage, clock.stage_index = name, index
        clock.report(force=True)
        if on_stage is not None:
            on_stage(name, sim)
        return sim.time, sim.steps, time.perf_counter()

    def close(name: str, reason: str, t0: float, s0: int, w0: float) -> None:
        stages.append(StageRecord(name=name, end_reason=reason, sim_time_s=sim.time - t0,
                                  wall_s=time.perf_counter() - w0, steps=sim.steps - s0))

    def sphere_tops(bodies: np.ndarray) -> np.ndarray:
        sp, sr, _ = sim.sphere_state(bodies)
        return sp[:, 2] + sr

    # ---- fill
    t0, s0, w0 = stage("fill", 0)
    per_batch = max(1, int(round(settings.factory_rate * settings.factory_interval)))
    overflow = settings.fill_protocol == "overflow"
    # overflow: exactly n_particles; flush: to the rim, at most n_particles (0: max_particles)
    target = settings.n_particles
    generated = 0
    generating = True
    next_batch = sim.time
    reason = "time cap"
    nut_volume = template.volume
    area = math.pi * rc * rc
    margin = settings.fill_margin_mm / 1000.0
    while sim.time - t0 < settings.fill_cap:
        if generating and sim.time >= next_batch - 1e-12:
            want = per_batch
            limit = target if target > 0 else settings.max_particles
            want = min(want, limit - generated)
            if not overflow:
                # fill to the rim: the bed level (median over azimuthal sectors of the highest
                # nut resting inside the cylinder; a median ignores one nut bouncing high) plus
                # the level the nuts still in the air will add at FLUSH_PACKING
                act = sim.active()
                inside = act[np.hypot(sim.b_pos[act, 0], sim.b_pos[act, 1]) < rc]
                speed = np.linalg.norm(sim.b_vel[inside], axis=1)
                slow = inside[speed < 0.1]
                level = _bed_level(sim, slow, settings.n_sectors)
                airborne = int(inside.size - slow.size)
                projected = level + airborne * nut_volume / (FLUSH_PACKING * area)
                room = (hc - margin - projected) * FLUSH_PACKING * area / nut_volume
                want = min(want, int(max(room, 0.0)))
                if level >= hc - margin or (airborne == 0 and room < 1.0):
                    generating = False  # full: the bed is at the rim
                    want = 0
            if want > 0:
                placed = factory.insert(sim, want, rng)
                generated += len(placed)
            if target > 0 and generated >= target or generated >= settings.max_particles:
                generating = False
            next_batch += settings.factory_interval
        clock.advance()
        # every nut has landed: the collisions of the fall are over
        if not generating and clock.rms_speed() < settings.landed_speed:
            reason = f"factory done, rms speed below {settings.landed_speed:g} m/s"
            break
    close("fill", reason, t0, s0, w0)
    act = sim.active()
    n_spilled = int(np.sum(np.hypot(sim.b_pos[act, 0], sim.b_pos[act, 1]) > rc)) + clock.removed

    def settle(name: str, index: int, cap: float, min_time: float) -> None:
        t0, s0, w0 = stage(name, index)
        reason = "time cap"
        while sim.time - t0 < cap:
            clock.advance()
            if sim.time - t0 >= min_time and clock.rms_speed() < settings.settle_speed:
                reason = f"rms speed below {settings.settle_speed:g} m/s"
                break
        close(name, reason, t0, s0, w0)

    settle("settle", 1, settings.settle_cap, settings.min_stage_time)

    # ---- lift
    t0, s0, w0 = stage("lift", 2)
    sim.set_wall_velocity(cyl, (0.0, 0.0, settings.lift_speed))
    reason = "time cap"
    clearance = settings.lift_clearance_mm / 1000.0
    def riding(act: np.ndarray) -> np.ndarray:
        # clumps lying across the tube's top rim (an overfilled tube leaves some there) rise
        # with it: their centre stays within a bounding radius of the top
        top_rim = sim.w_point[cyl, 2] + hc
        return sim.b_pos[act, 2] > top_rim - sim.b_bound[act]

    while sim.time - t0 < lift_cap:
        clock.advance()
        act = sim.active()
        act = act[~riding(act)]
        top = float(sphere_tops(act).max()) if act.size else 0.0
        if sim.w_point[cyl, 2] > top + clearance:
            reason = "rim cleared the pile"
            break
    sim.set_wall_velocity(cyl, (0.0, 0.0, 0.0))
    # the lab lifts the tube away with whatever lies on it; the tube leaves the scene
    act = sim.active()
    carried = act[riding(act)]
    sim.remove_bodies(carried)
    sim.w_active[cyl] = 0
    close("lift", reason, t0, s0, w0)

    settle("settle2", 3, settings.final_settle_cap,
           max(settings.min_stage_time, settings.final_settle_min))
    clock.stage = "measure"
    clock.report(force=True)

    # ---- measure
    from engine.measure.repose import measure_pile

    act = sim.active()
    on_plate = act[sim.b_pos[act, 2] > -0.01]
    sp, sr, sb = sim.sphere_state(on_plate)
    meas = measure_pile(sp, sr, sb, axis_xy=(0.0, 0.0), plate_z=0.0,
                        n_sectors=settings.n_sectors, n_views=settings.n_views,
                        flank_from=settings.flank_from)
    wall = time.perf_counter() - t_start
    headline = meas.silhouette if settings.angle_method == "silhouette" else meas.surface
    result = StackingResult(
        angle_deg=headline.mean_deg,
        angle_sd_deg=headline.sd_deg,
        angle_method=settings.angle_method,
        surface=meas.surface,
        silhouette=meas.silhouette,
        height_ratio_angle_deg=meas.height_ratio_angle_deg,
        pile_height_mm=meas.pile_height_mm,
        pile_base_radius_mm=meas.pile_base_radius_mm,
        profile=meas.profile,
        n_generated=generated,
        n_in_pile=meas.n_in_pile,
        n_loose=int(on_plate.size) - meas.n_in_pile,
        n_removed=clock.removed,
        n_on_tube=int(carried.size),
        n_spilled=n_spilled,
        stages=stages,
        steps=sim.steps,
        dt_s=dt,
        wall_s=wall,
        sphere_steps_per_s=sim.sphere_steps / wall if wall > 0 else 0.0,
        preset=preset,
        protocol=protocol_of(settings),
        preset_settings=asdict(settings),
        model_spec=spec.to_dict(),
        parameters=params,
        seed=seed,
        engine_version=ENGINE_VERSION,
    )
    if out_dir is not None:
        result.files = _write_outputs(Path(out_dir), sim, on_plate, sp, sr, sb, meas, result)
    return result


def _write_outputs(out: Path, sim: Simulation, bodies, sp, sr, sb, meas, result) -> dict:
    from engine.measure.output import plot_side_view, save_state_npz, write_vtp

    out.mkdir(parents=True, exist_ok=True)
    files = {
        "result": str(out / "result.json"),
        "side_view": str(out / "pile_side.png"),
        "state": str(out / "final_state.npz"),
        "vtp": str(out / "pile.vtp"),
    }
    plot_side_view(files["side_view"], sp, sr, meas,
                   title=f"stacking angle: silhouette {result.silhouette.mean_deg:.2f} deg, "
                         f"surface {result.surface.mean_deg:.2f} deg")
    save_state_npz(files["state"], sphere_pos=sp, sphere_radius=sr, sphere_body=sb,
                   body_pos=sim.b_pos[bodies], body_quat=sim.b_quat[bodies],
                   body_vel=sim.b_vel[bodies], body_omega=sim.b_omega[bodies])
    write_vtp(files["vtp"], sp, sr, sb)
    result.files = files
    Path(files["result"]).write_text(json.dumps(result.model_dump(), indent=2))
    return files

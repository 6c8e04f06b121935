"""Custom scenes from JSON (engine.scenes.custom): physics of small scenes and input checks."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from engine.dem.simulation import Simulation, rayleigh_time_step
from engine.params import ParameterError
from engine.scenes.custom import (
    SceneResult,
    build_simulation,
    load_scene,
    parse_scene,
    resolve_time_step,
    run_scene,
)

G = 9.81
GLASS = {"name": "glass", "density": 2800.0, "poisson_ratio": 0.2, "shear_modulus": 2.0e10}
STEEL = {"name": "steel", "density": 7850.0, "poisson_ratio": 0.3, "shear_modulus": 8.0e10}
PAIR = {"restitution": 0.5, "static_friction": 0.3, "rolling_friction": 0.0}


def drop_scene(z0: float = 0.5, dt: float = 1e-6, duration: float = 0.1) -> dict:
    """A 10 mm glass ball released from rest at z0 above a steel plane at z = 0."""
    return copy.deepcopy({
        "name": "drop",
        "materials": [GLASS, STEEL],
        "pairs": {"glass-glass": dict(PAIR), "glass-steel": dict(PAIR)},
        "templates": {"ball": "sphere:10"},
        "bodies": [{"template": "ball", "material": "glass", "position": [0.0, 0.0, z0]}],
        "walls": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 0, 1],
                   "material": "steel"}],
        "gravity": [0.0, 0.0, -G],
        "duration": duration,
        "dt": dt,
    })


def head_on_scene(speed: float, time_step_fraction: float = 0.1) -> dict:
    """Two equal 10 mm glass spheres 1 mm apart closing head-on at ``speed`` each, e = 1."""
    elastic = dict(PAIR, restitution=1.0)
    return copy.deepcopy({
        "materials": [GLASS],
        "pairs": {"glass-glass": elastic},
        "templates": {"ball": "sphere:10"},
        "bodies": [
            {"template": "ball", "material": "glass", "position": [-0.0105, 0, 0],
             "velocity": [speed, 0, 0]},
            {"template": "ball", "material": "glass", "position": [0.0105, 0, 0],
             "velocity": [-speed, 0, 0]},
        ],
        "gravity": [0, 0, 0],
        "duration": 0.002 / speed,
        "time_step_fraction": time_step_fraction,
    })


def test_free_fall_matches_leapfrog_and_analytic():
    dt, t, z0 = 1e-6, 0.1, 0.5
    result = run_scene(drop_scene(z0, dt, t))
    n = result.steps
    assert n == round(t / dt)
    assert result.time_s == pytest.approx(t, rel=1e-12)
    z = result.bodies[0].position[2]
    # kick-then-drift leapfrog from v(-dt/2) = 0: z_n = z0 - g dt^2 n (n + 1) / 2
    # = z0 - g t^2/2 - g t dt/2 (the half-step offset); exact up to rounding
    assert z == pytest.approx(z0 - G * dt * dt * n * (n + 1) / 2, abs=1e-9)
    assert abs(z - (z0 - G * t * t / 2 - G * t * dt / 2)) < 1e-9
    # and within 1e-6 m of the continuous answer because g t dt / 2 = 4.9e-7 m here
    assert abs(z - (z0 - G * t * t / 2)) < 1e-6
    assert result.bodies[0].velocity[2] == pytest.approx(-G * t, rel=1e-9)
    assert result.bodies[0].position[:2] == [0.0, 0.0]
    assert result.bodies[0].active


@pytest.mark.parametrize("speed", [0.5, 2.0])
def test_elastic_head_on_impact_exchanges_velocities(speed):
    result = run_scene(head_on_scene(speed))
    v0 = result.bodies[0].velocity
    v1 = result.bodies[1].velocity
    # equal masses, e = 1: the velocities swap
    assert v0[0] == pytest.approx(-speed, rel=0.01)
    assert v1[0] == pytest.approx(speed, rel=0.01)
    assert abs(v0[0] + v1[0]) < 1e-12 * speed  # momentum stays zero (symmetric forces)
    assert v0[1:] == [0.0, 0.0] and v1[1:] == [0.0, 0.0]
    assert result.bodies[0].position[0] < -0.0105  # they separated again
    m = 2800.0 * 4.0 / 3.0 * math.pi * 0.01**3
    assert result.kinetic_energy_J["translational"] == pytest.approx(m * speed**2, rel=0.02)


def test_bounce_on_plane_restitution():
    """Ball falling 5 mm onto the plate with e = 0.5: rebound speed = e * impact speed."""
    scene = drop_scene(z0=0.015, duration=0.08)
    del scene["dt"]
    scene["time_step_fraction"] = 0.1
    scene["output_every"] = 1e-4
    result = run_scene(scene)
    vz = np.array([f.bodies[0].velocity[2] for f in result.trajectory])
    impact = vz.min()
    assert impact == pytest.approx(-math.sqrt(2 * G * 0.005), rel=0.01)
    k = int(np.argmin(vz))
    rebound = vz[k:].max()
    assert rebound == pytest.approx(0.5 * -impact, rel=0.03)


def test_result_is_json_and_records_how_it_was_made(tmp_path):
    path = tmp_path / "drop.json"
    path.write_text(json.dumps(drop_scene(duration=0.01)))
    spec = load_scene(path)
    result = run_scene(spec)
    again = SceneResult.model_validate_json(result.model_dump_json())
    assert again.bodies[0].position == result.bodies[0].position
    assert result.model_spec["rolling"] == "type_a"
    assert result.engine_version
    assert result.scene["bodies"][0]["quaternion"] == [1.0, 0.0, 0.0, 0.0]
    assert result.n_bodies == 1 and result.n_spheres == 1
    t_r = rayleigh_time_step(0.01, 2800.0, 2.0e10, 0.2)
    assert result.rayleigh_time_step_s == pytest.approx(t_r)
    assert result.time_step_fraction == pytest.approx(1e-6 / t_r)


def test_build_simulation_steps_like_run_scene():
    scene = head_on_scene(1.0)
    sim, bodies = build_simulation(scene)
    assert isinstance(sim, Simulation) and bodies == [0, 1]
    dt, t_r = resolve_time_step(parse_scene(scene))
    assert sim.dt == pytest.approx(0.1 * t_r) and dt == sim.dt
    sim.run(round(scene["duration"] / sim.dt))
    by_hand = sim.body_state(0)
    assert by_hand["velocity"] == run_scene(scene).bodies[0].velocity  # bit for bit


def test_clump_templates_fixed_bodies_and_cylinder():
    """A nut resting inside a tube on a plate stays there; a fixed body does not move."""
    scene = {
        "materials": [{"name": "nut", "density": 875.4, "poisson_ratio": 0.3,
                       "shear_modulus": 7.5e6}, STEEL],
        "pairs": {"nut-nut": PAIR, "nut-steel": PAIR},
        "templates": {"dumbbell": [[-5, 0, 0, 5], [5, 0, 0, 5]]},
        "bodies": [
            {"template": "nut", "material": "nut", "position": [0, 0, 0.0076]},
            {"template": "dumbbell", "material": "nut", "position": [0.1, 0, 0.05],
             "fixed": True, "velocity": [0, 0, 0.1]},
        ],
        "walls": [
            {"type": "plane", "point": [0, 0, 0], "normal": [0, 0, 1], "material": "steel",
             "extent": 0.5},
            {"type": "cylinder", "base": [0, 0, 0], "axis": [0, 0, 1], "radius": 0.04,
             "length": 0.1, "material": "steel"},
        ],
        "duration": 0.05,
    }
    result = run_scene(scene)
    nut, fixed = result.bodies
    assert result.n_spheres == 7 + 2
    assert abs(nut.position[2] - 0.0075) < 5e-4  # resting on its 7.5 mm waist
    assert math.hypot(nut.position[0], nut.position[1]) < 1e-6
    assert fixed.position[2] == pytest.approx(0.05 + 0.1 * result.time_s, rel=1e-9)
    assert result.time_step_fraction == pytest.approx(0.2)  # the default


def test_trajectory_frames():
    scene = drop_scene(duration=0.01)
    scene["output_every"] = 0.002
    result = run_scene(scene)
    times = [f.time_s for f in result.trajectory]
    assert times == pytest.approx([0.0, 0.002, 0.004, 0.006, 0.008, 0.01])
    z = [f.bodies[0].position[2] for f in result.trajectory]
    assert all(a > b for a, b in zip(z, z[1:], strict=False))


def _error(mutate) -> ParameterError:
    scene = drop_scene()
    mutate(scene)
    with pytest.raises(ParameterError) as info:
        parse_scene(scene)
    return info.value


@pytest.mark.parametrize(
    ("mutate", "field", "says"),
    [
        (lambda s: s["materials"][0].update(poisson_ratio=0.7),
         "materials[0].poisson_ratio", "[0, 0.5]"),
        (lambda s: s["materials"][1].update(density=-1), "materials[1].density", "kg/m3"),
        (lambda s: s["pairs"]["glass-steel"].update(restitution=1.5),
         "pairs.glass-steel.restitution", "[0.01, 1]"),
        (lambda s: s["pairs"].pop("glass-steel"), "pairs.glass-steel", "restitution [0.01, 1]"),
        (lambda s: s["bodies"][0].update(material="wood"), "bodies[0].material", "glass"),
        (lambda s: s["bodies"][0].update(scale=0), "bodies[0].scale", "(0, 100]"),
        (lambda s: s["bodies"][0].update(quaternion=[0, 0, 0, 0]), "bodies[0].quaternion",
         "not all 0"),
        (lambda s: s["bodies"][0].update(velocity=[0, "fast", 0]), "bodies[0].velocity[1]",
         "m/s"),
        (lambda s: s["bodies"][0].update(template="cube"), "bodies[0].template", "sphere:R_mm"),
        (lambda s: s["bodies"][0].update(colour="red"), "bodies[0].colour", "allowed fields"),
        (lambda s: s["walls"][0].update(normal=[0, 0, 0]), "walls[0].normal", "non-zero"),
        (lambda s: s["walls"][0].update(type="sphere"), "walls[0].type", "plane, cylinder"),
        (lambda s: s["walls"].append({"type": "cylinder", "base": [0, 0, 0], "axis": [0, 0, 1],
                                      "radius": -0.04, "length": 0.1, "material": "steel"}),
         "walls[1].radius", "(0, 100] m"),
        (lambda s: s["templates"].update(ball="sphere:-3"), "templates.ball", "R > 0"),
        (lambda s: s.update(duration=0), "duration", "(0, 10000] s"),
        (lambda s: s.update(dt=0.5), "dt", "(0, 0.01] s"),
        (lambda s: s.update(dt=None, time_step_fraction=0.9), "time_step_fraction",
         "[0.005, 0.5]"),
        (lambda s: s.update(time_step_fraction=0.2), "dt", "not both"),
        (lambda s: s.update(model={"rolling": "sticky"}), "model.rolling", "type_a"),
        (lambda s: s.update(output_every=1e-9), "output_every", "dt"),
        (lambda s: s.update(duration=5000.0), "duration", "at most"),
    ],
)
def test_bad_fields_name_the_path_and_range(mutate, field, says):
    err = _error(mutate)
    assert err.field == field
    assert says in err.message


def test_unreadable_and_malformed_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"materials": [')
    with pytest.raises(ParameterError, match="not valid JSON") as info:
        load_scene(bad)
    assert info.value.field == str(bad)
    with pytest.raises(ParameterError, match="cannot read"):
        load_scene(tmp_path / "missing.json")
    with pytest.raises(ParameterError) as info:
        parse_scene([1, 2])  # type: ignore[arg-type]
    assert info.value.field == "scene"


def test_the_documented_example_runs():
    """The example in docs/scene-json.md is valid and behaves: everything lands on the plate."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "scene-json.md").read_text()
    example = json.loads(doc.split("```json", 1)[1].split("```", 1)[0])
    result = run_scene(example)
    assert len(result.trajectory) == 5  # t = 0, 0.05, 0.1, 0.15, 0.2
    assert result.n_spheres == 7 + 1 + 2
    for body in result.bodies:
        assert body.active
        assert 0.0 < body.position[2] < 0.02  # resting on or rolling over the plate
        assert math.hypot(body.position[0], body.position[1]) < 0.08  # inside the tube
    assert result.time_step_fraction == pytest.approx(0.2)


def test_explicit_time_step_is_checked_against_the_rayleigh_step():
    from engine.params import ParameterError
    from engine.scenes.custom import parse_scene, resolve_time_step

    scene = {
        "materials": [{"name": "glass", "density": 2500, "poisson_ratio": 0.25,
                       "shear_modulus": 2.5e10},
                      {"name": "steel", "density": 7850, "poisson_ratio": 0.3,
                       "shear_modulus": 7e10}],
        "pairs": {"glass-steel": {"restitution": 0.5, "static_friction": 0.3,
                                  "rolling_friction": 0.0},
                  "glass-glass": {"restitution": 0.5, "static_friction": 0.3,
                                  "rolling_friction": 0.0}},
        "bodies": [{"template": "sphere:10", "material": "glass", "position": [0, 0, 0.02]}],
        "walls": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 0, 1],
                   "material": "steel"}],
        "duration": 0.01, "dt": 1e-3,
    }
    with pytest.raises(ParameterError) as err:
        resolve_time_step(parse_scene(scene))
    assert err.value.field == "dt" and "Rayleigh" in err.value.message
    scene["dt"] = 1e-6
    dt, t_r = resolve_time_step(parse_scene(scene))
    assert dt == 1e-6 and 0.005 <= dt / t_r <= 0.5

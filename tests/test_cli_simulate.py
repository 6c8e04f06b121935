"""``demcal simulate`` and ``demcal scene run`` through the dispatcher (service.cli.main)."""

from __future__ import annotations

import json
import math

import pytest

from service.cli import main

SCENE = {
    "materials": [{"name": "glass", "density": 2800.0, "poisson_ratio": 0.2,
                   "shear_modulus": 2.0e10}],
    "pairs": {"glass-glass": {"restitution": 1.0, "static_friction": 0.3,
                              "rolling_friction": 0.0}},
    "templates": {"ball": "sphere:10"},
    "bodies": [
        {"template": "ball", "material": "glass", "position": [-0.0105, 0, 0],
         "velocity": [1.0, 0, 0]},
        {"template": "ball", "material": "glass", "position": [0.0105, 0, 0],
         "velocity": [-1.0, 0, 0]},
    ],
    "gravity": [0, 0, 0],
    "duration": 0.002,
    "time_step_fraction": 0.1,
}


def _one_error_line(err: str, *needles: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0]


def test_scene_run_writes_the_final_state(tmp_path, capsys):
    scene = tmp_path / "impact.json"
    scene.write_text(json.dumps(SCENE))
    out = tmp_path / "res" / "impact.result.json"
    assert main(["scene", "run", str(scene), "--out", str(out), "--quiet"]) == 0
    data = json.loads(out.read_text())
    assert data["kind"] == "custom_scene"
    assert len(data["bodies"]) == 2
    assert set(data["bodies"][0]) >= {"position", "quaternion", "velocity", "angular_velocity"}
    # the elastic head-on impact swapped the velocities
    assert data["bodies"][0]["velocity"][0] == pytest.approx(-1.0, rel=0.01)
    assert data["bodies"][1]["velocity"][0] == pytest.approx(1.0, rel=0.01)
    assert data["time_s"] == pytest.approx(0.002, rel=1e-3)
    assert "wrote" in capsys.readouterr().err


def test_scene_run_to_stdout_and_check(tmp_path, capsys):
    scene = tmp_path / "impact.json"
    scene.write_text(json.dumps(SCENE))
    assert main(["scene", "check", str(scene)]) == 0
    assert "valid; 2 bodies" in capsys.readouterr().out
    assert main(["scene", "run", str(scene), "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["steps"] > 0


def test_scene_run_bad_field_exits_2(tmp_path, capsys):
    bad = json.loads(json.dumps(SCENE))
    bad["bodies"][1]["scale"] = -2
    scene = tmp_path / "bad.json"
    scene.write_text(json.dumps(bad))
    assert main(["scene", "run", str(scene)]) == 2
    _one_error_line(capsys.readouterr().err, "bodies[1].scale", "(0, 100]")
    assert main(["scene", "run", str(tmp_path / "missing.json")]) == 2
    _one_error_line(capsys.readouterr().err, "missing.json", "cannot read")


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["--set", "nut-nut.bogus=1"], ["nut-nut.bogus", "unknown parameter",
                                        "nut-nut.static_friction"]),
        (["--set", "nut-nut.static_friction=3"], ["nut-nut.static_friction", "[0, 2]"]),
        (["--set", "nut.density"], ["--set", "NAME=VALUE"]),
        (["--preset", "huge"], ["preset", "paper, lab, quick"]),
        (["--model", "rolling=sticky"], ["model.rolling", "type_a"]),
        (["--seed", "-1"], ["--seed", ">= 0"]),
        (["--setting", "n_particles=-5"], ["settings.n_particles", "[0, 5000]"]),
    ],
)
def test_simulate_bad_input_exits_2_naming_the_field(argv, needles, capsys, tmp_path):
    assert main(["simulate", *argv, "--out", str(tmp_path / "o")]) == 2
    _one_error_line(capsys.readouterr().err, *needles)
    assert not (tmp_path / "o").exists()  # refused before anything ran


def test_simulate_bad_params_file(tmp_path, capsys):
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"nut-steel.restitution": 0.0}))
    assert main(["simulate", "--params", str(params)]) == 2
    _one_error_line(capsys.readouterr().err, "nut-steel.restitution", "[0.01, 1]")


def test_simulate_writes_result_and_png(tmp_path, capsys):
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"nut-nut.static_friction": 0.6}))
    out = tmp_path / "run"
    code = main(["simulate", "--preset", "lab", "--params", str(params),
                 "--set", "nut-nut.rolling_friction=0.3", "--seed", "3", "--out", str(out),
                 "--setting", "cylinder_height_mm=120", "--setting", "plate_radius_mm=200"])
    assert code == 0
    captured = capsys.readouterr()
    assert "stacking angle (surface)" in captured.out
    assert "sphere-steps/s" in captured.err  # the progress line
    result = json.loads((out / "result.json").read_text())
    assert result["preset"] == "lab" and result["seed"] == 3
    assert result["parameters"]["nut-nut.static_friction"] == 0.6
    assert result["parameters"]["nut-nut.rolling_friction"] == 0.3
    assert math.isfinite(result["angle_deg"]) and 15.0 < result["angle_deg"] < 65.0
    # what it prints is what it stored
    assert f"{result['surface']['mean_deg']:.2f}" in captured.out
    assert f"{result['silhouette']['mean_deg']:.2f}" in captured.out
    assert result["n_generated"] == (result["n_in_pile"] + result["n_loose"]
                                     + result["n_removed"] + result["n_on_tube"])
    assert result["n_generated"] > 80  # the 80 x 120 mm cylinder filled to the rim
    png = (out / "pile_side.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000

"""``demcal design`` -> fill the response column -> ``demcal analyse``, through the real
dispatcher (``service.cli.main``), and the one-line errors with exit code 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from engine.doe import read_design_csv
from engine.doe.study_data import STUDY_BBD_RUNS, STUDY_SCREENING_FACTORS
from service.cli import main

BBD_ARGS = [
    "design",
    "box-behnken",
    "--factor",
    "nut-nut.static_friction=0.4:0.6",
    "--factor",
    "nut-nut.rolling_friction=0.3:0.5",
    "--factor",
    "nut-steel.restitution=0.40:0.52",
    "--center",
    "5",
    "--seed",
    "11",
]


def fill_with_study_angles(path):
    """Write the study's angle into each run of a generated Box-Behnken run sheet, matching
    runs by their coded point (the five centre runs take the five centre angles)."""
    design = read_design_csv(path)
    centre = list(STUDY_BBD_RUNS[np.all(STUDY_BBD_RUNS[:, :3] == 0, axis=1), 3])
    angles = []
    for c in design.coded:
        if np.all(c == 0):
            angles.append(centre.pop())
        else:
            angles.append(STUDY_BBD_RUNS[np.all(STUDY_BBD_RUNS[:, :3] == c, axis=1), 3][0])
    design.with_response("angle", angles).write_csv(path)


def test_design_analyse_round_trip(tmp_path, capsys):
    sheet = tmp_path / "design.csv"
    assert main([*BBD_ARGS, "--out", str(sheet)]) == 0
    assert "17 runs" in capsys.readouterr().out
    # unfilled: a clear error naming the response column
    assert main(["analyse", str(sheet)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("demcal analyse: error: angle: no value for run(s) 1, 2")
    assert "\n" not in err
    fill_with_study_angles(sheet)
    out_dir = tmp_path / "report"
    rc = main(
        [
            "analyse",
            str(sheet),
            "--response",
            "angle",
            "--model",
            "quadratic",
            "--reduce",
            "backward",
            "--alpha",
            "0.05",
            "--target",
            "39.59",
            "--out",
            str(out_dir),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    for figure in (
        "51.15",
        "156.81",
        "0.2676",
        "0.9648",
        "0.9196",
        "40.25 + 2.28 A + 0.57 B + 0.44 C + 0.62 A^2 - 0.73 B^2",
    ):
        assert figure in text
    report = json.loads((out_dir / "analysis.json").read_text(), parse_constant=_no_nan)
    assert report["model"]["fit_statistics"]["r2"] == pytest.approx(0.9648, abs=5e-5)
    assert report["reduced_model"]["terms"] == ["Intercept", "A", "B", "C", "A^2", "B^2"]
    assert report["optimum"]["chosen"]["predicted"][0] == pytest.approx(39.59, abs=0.01)
    for name in ("pareto.png", "residuals_normal.png", "contour_AB.png", "surface_BC.png"):
        assert (out_dir / name).read_bytes()[:4] == b"\x89PNG"
        assert name in report["plots"]


def _no_nan(token: str) -> float:
    raise AssertionError(f"analysis.json holds {token}, which is not JSON")


def test_design_to_stdout_and_screening(tmp_path, capsys):
    args = ["design", "plackett-burman", "--runs", "12", "--seed", "2"]
    for f in STUDY_SCREENING_FACTORS:
        args += ["--factor", f"{f.name}={f.low!r}:{f.high!r}"]
    assert main(args) == 0
    csv_text = capsys.readouterr().out
    assert csv_text.startswith("# demcal design v1")
    sheet = tmp_path / "pb.csv"
    sheet.write_text(csv_text)
    design = read_design_csv(sheet)
    assert design.n_runs == 12 and design.dummy is not None
    c = design.coded
    y = 40 + 3 * c[:, 3] + 1.5 * c[:, 4] + 0.8 * c[:, 5] + 0.05 * c[:, 0] * c[:, 1]
    design.with_response("angle", y).write_csv(sheet)
    assert main(["analyse", str(sheet), "--out", str(tmp_path / "scr")]) == 0
    out = capsys.readouterr().out
    assert "Screening (main effects" in out
    rec = json.loads((tmp_path / "scr" / "analysis.json").read_text())
    assert rec["screening"]["significant"][:2] == [
        "nut-nut.static_friction",
        "nut-nut.rolling_friction",
    ]
    assert (tmp_path / "scr" / "pareto.png").exists()


def test_analyse_a_plain_table_from_another_program(tmp_path, capsys):
    # no metadata: factor columns in natural units, the response last (an EDEM export)
    lines = ["mu_s,mu_r,e_steel,angle"]
    for c1, c2, c3, y in STUDY_BBD_RUNS:
        lines.append(f"{0.5 + 0.1 * c1:g},{0.4 + 0.1 * c2:g},{0.46 + 0.06 * c3:g},{y}")
    sheet = tmp_path / "edem.csv"
    sheet.write_text("\n".join(lines) + "\n")
    assert main(["analyse", str(sheet), "--reduce", "backward", "--target", "39.59"]) == 0
    out = capsys.readouterr().out
    assert "41.77" in out and "0.2676" in out
    assert "40.25 + 2.28 A + 0.57 B + 0.44 C + 0.62 A^2 - 0.73 B^2" in out
    assert "Factors: A = mu_s, B = mu_r, C = e_steel" in out


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (
            [
                "design",
                "box-behnken",
                "--factor",
                "nut-nut.static_fricton=0.4:0.6",
                "--factor",
                "nut-nut.rolling_friction=0.3:0.5",
                "--factor",
                "nut-steel.restitution=0.4:0.5",
            ],
            "nut-nut.static_fricton",
        ),
        (
            ["design", "box-behnken", "--factor", "nut-nut.static_friction=0.6:0.4"],
            "nut-nut.static_friction",
        ),
        (
            [
                "design",
                "ccd",
                "--factor",
                "nut-nut.static_friction=0.4:0.6",
                "--factor",
                "nut-nut.rolling_friction=0:0.5",
                "--variant",
                "rotatable",
            ],
            "nut-nut.rolling_friction",
        ),
        (["design", "box-behnken", "--factor", "nut-nut.static_friction"], "--factor"),
        (["design", "hexagon", "--factor", "nut-nut.static_friction=0.4:0.6"], "KIND"),
        (
            [
                "design",
                "box-behnken",
                "--factor",
                "nut-nut.static_friction=0.4:0.6",
                "--center",
                "five",
            ],
            "--center",
        ),
        (["analyse", "/nonexistent/design.csv"], "/nonexistent/design.csv"),
    ],
)
def test_bad_input_is_one_line_naming_the_field(argv, field, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert f"error: {field}" in err
    assert "Traceback" not in err


def test_analyse_bad_options(tmp_path, capsys):
    sheet = tmp_path / "design.csv"
    assert main([*BBD_ARGS, "--out", str(sheet)]) == 0
    fill_with_study_angles(sheet)
    capsys.readouterr()
    for argv, field in [
        (["--alpha", "1.5"], "--alpha"),
        (["--reduce", "sideways"], "--reduce"),
        (["--model", "quadratik"], "model"),
        (["--response", "height"], "height"),
        (["--target", "x"], "--target"),
        (["--target", "39.59", "--reference", "nowhere"], "--reference"),
    ]:
        assert main(["analyse", str(sheet), *argv]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and f"error: {field}" in err, (argv, err)
    # argparse's own errors are one line too (no usage dump)
    with pytest.raises(SystemExit) as exc:
        main(["analyse"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1

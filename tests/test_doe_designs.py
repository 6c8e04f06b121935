"""Designs: structure (orthogonality, balance, run counts), run order, parameter sets, records."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from engine.doe import (
    Design,
    DoeError,
    Factor,
    box_behnken,
    central_composite,
    fit_model,
    fractional_factorial,
    full_factorial,
    latin_hypercube,
    plackett_burman,
    read_design_csv,
)
from engine.doe.designs import plackett_burman_matrix
from engine.doe.study_data import STUDY_SCREENING_FACTORS
from engine.doe.terms import model_matrix, model_terms
from engine.params import DEFAULT_PARAMETERS, PARAMETER_SPECS, ParameterError

NAMES = [
    "nut-nut.static_friction",
    "nut-nut.rolling_friction",
    "nut-steel.restitution",
    "nut-steel.static_friction",
    "nut-steel.rolling_friction",
    "nut-nut.restitution",
    "nut.poisson_ratio",
]


def factors(k: int) -> list[Factor]:
    return [Factor(n, 0.2, 0.4) for n in NAMES[:k]]


@pytest.mark.parametrize("n", [12, 20, 24])
def test_plackett_burman_orthogonal_and_balanced(n):
    m = plackett_burman_matrix(n)
    assert m.shape == (n, n - 1)
    assert set(np.unique(m)) == {-1.0, 1.0}
    assert np.all(m.sum(axis=0) == 0)  # balanced: n/2 runs at each level
    assert np.array_equal(m.T @ m, n * np.eye(n - 1))  # orthogonal columns


def test_plackett_burman_12_runs_8_factors_with_dummies():
    d = plackett_burman(STUDY_SCREENING_FACTORS, n_runs=12, seed=5)
    assert d.n_runs == 12 and d.coded.shape == (12, 8)
    assert d.dummy is not None and d.dummy.shape == (12, 3)
    full = np.column_stack([d.coded, d.dummy])
    assert np.array_equal(full.T @ full, 12 * np.eye(11))
    assert sorted(d.std_order.tolist()) == list(range(1, 13))
    # the run order is a permutation of the standard order, reproducible by seed
    assert not np.array_equal(d.std_order, np.arange(1, 13))
    again = plackett_burman(STUDY_SCREENING_FACTORS, n_runs=12, seed=5)
    assert np.array_equal(again.coded, d.coded)
    std = d.in_std_order()
    assert np.array_equal(std.coded, plackett_burman_matrix(12)[:, :8])
    with pytest.raises(DoeError, match="n_runs"):
        plackett_burman(STUDY_SCREENING_FACTORS, n_runs=16)


@pytest.mark.parametrize(("k", "edge"), [(3, 12), (4, 24), (5, 40), (6, 48), (7, 56)])
def test_box_behnken_run_counts_and_quadratic_estimable(k, edge):
    d = box_behnken(factors(k), center=5)
    assert d.n_runs == edge + 5
    c = d.coded
    assert set(np.unique(c)) == {-1.0, 0.0, 1.0}
    assert np.all(c.sum(axis=0) == 0)
    # main effects orthogonal to each other and to the two-factor interactions
    x = model_matrix(c, model_terms("2fi", k))
    gram = x.T @ x
    assert np.allclose(gram - np.diag(np.diag(gram)), 0.0)
    # the full quadratic is estimable
    xq = model_matrix(c, model_terms("quadratic", k))
    assert np.linalg.matrix_rank(xq) == xq.shape[1]
    assert sum(t == "center" for t in d.point_types) == 5


def test_box_behnken_three_factors_five_centres_is_seventeen_runs():
    assert box_behnken(factors(3), center=5).n_runs == 17
    assert box_behnken(factors(3), center=3).n_runs == 15
    with pytest.raises(DoeError, match="3 to 7"):
        box_behnken(factors(2))


@pytest.mark.parametrize(
    ("k", "variant", "center", "runs", "alpha"),
    [
        (2, "rotatable", None, 13, math.sqrt(2)),  # 4 + 4 + 5
        (3, "rotatable", None, 20, 8**0.25),  # 8 + 6 + 6 (Montgomery Table 11.x)
        (4, "rotatable", None, 31, 2.0),  # 16 + 8 + 7
        (3, "face", 6, 20, 1.0),
        (4, "face", 6, 30, 1.0),
        (5, "rotatable", 6, 32 + 10 + 6, 32**0.25),
    ],
)
def test_central_composite_run_counts(k, variant, center, runs, alpha):
    fs = [Factor(n, 0.3, 0.5) for n in NAMES[:k]]
    d = central_composite(fs, variant=variant, center=center)
    assert d.n_runs == runs
    assert d.info["alpha"] == pytest.approx(alpha)
    assert np.max(np.abs(d.coded)) == pytest.approx(alpha)
    assert d.point_types.count("axial") == 2 * k
    if variant == "rotatable":
        # rotatability: the pure fourth moment equals 3x the mixed one (Box & Hunter 1957)
        c = d.coded
        assert np.sum(c[:, 0] ** 4) == pytest.approx(3 * np.sum(c[:, 0] ** 2 * c[:, 1] ** 2))


def test_central_composite_half_fraction_and_inscribed():
    fs = [Factor(n, 0.3, 0.5) for n in NAMES[:5]]
    d = central_composite(fs, variant="rotatable", fraction=1, center=6)
    assert d.n_runs == 16 + 10 + 6 and d.info["alpha"] == pytest.approx(2.0)
    ins = central_composite(fs[:3], variant="inscribed", center=4)
    assert np.max(np.abs(ins.coded)) == pytest.approx(1.0)
    nat = ins.natural
    assert nat.min() >= 0.3 - 1e-12 and nat.max() <= 0.5 + 1e-12


def test_rotatable_axial_points_must_stay_in_the_engine_range():
    fs = [Factor("nut-nut.rolling_friction", 0.0, 0.5), Factor("nut-nut.static_friction", 0.4, 0.6)]
    with pytest.raises(ParameterError) as exc:
        central_composite(fs, variant="rotatable")
    assert exc.value.field == "nut-nut.rolling_friction"


def test_full_and_fractional_factorials():
    d = full_factorial(factors(3), center=2, replicates=2)
    assert d.n_runs == 2 * (8 + 2)
    assert sorted(d.std_order.tolist()) == list(range(1, 21))
    three = full_factorial(factors(2), levels=3)
    assert three.n_runs == 9 and set(np.unique(three.coded)) == {-1.0, 0.0, 1.0}
    half = fractional_factorial(factors(4), fraction=1)
    assert half.n_runs == 8 and half.info["resolution"] == 4
    c = half.coded
    assert np.array_equal(c[:, 3], c[:, 0] * c[:, 1] * c[:, 2])  # D = ABC
    assert half.info["defining_relation"] == ["I=ABCD"]
    q = fractional_factorial(factors(7), fraction=4)  # 2^(7-4) resolution III
    assert q.n_runs == 8 and q.info["resolution"] == 3
    assert np.array_equal(q.coded.T @ q.coded, 8 * np.eye(7))
    g = fractional_factorial(factors(5), generators=["E=-ABCD"])
    assert np.array_equal(g.coded[:, 4], -np.prod(g.coded[:, :4], axis=1))
    assert g.info["resolution"] == 5
    with pytest.raises(DoeError, match="generators"):
        fractional_factorial(factors(4), generators=["D=AXC"])


def test_latin_hypercube_stratified_and_deterministic():
    d = latin_hypercube(factors(3), n_runs=10, seed=4)
    assert d.n_runs == 10
    for j in range(3):
        strata = np.floor((d.coded[:, j] + 1) / 2 * 10).astype(int)
        assert sorted(strata.tolist()) == list(range(10))  # one point per stratum
    assert np.array_equal(latin_hypercube(factors(3), 10, seed=4).coded, d.coded)
    assert not np.array_equal(latin_hypercube(factors(3), 10, seed=5).coded, d.coded)


def test_factor_coding():
    f = Factor("nut.shear_modulus", 5e6, 10e6)
    assert f.to_coded(5e6) == -1.0 and f.to_coded(10e6) == 1.0 and f.to_coded(7.5e6) == 0.0
    assert f.to_natural(0.5) == pytest.approx(8.75e6)
    assert np.allclose(f.to_natural(f.to_coded(np.array([5e6, 6e6]))), [5e6, 6e6])
    with pytest.raises(DoeError, match="below high"):
        Factor("nut.shear_modulus", 10e6, 5e6)
    with pytest.raises(ParameterError):
        Factor("nut-nut.static_friction", -0.1, 0.5)  # outside the engine's range
    assert Factor.parse("nut.poisson_ratio=0.1:0.5") == Factor("nut.poisson_ratio", 0.1, 0.5)


def test_parameter_sets_are_full_and_hold_fixed_values():
    d = box_behnken(factors(3), center=1, fixed={"nut.poisson_ratio": 0.3})
    sets = d.parameter_sets()
    assert len(sets) == 13
    for s, run in zip(sets, d.runs(), strict=True):
        assert set(s) == set(PARAMETER_SPECS)
        assert s["nut.poisson_ratio"] == 0.3
        assert s["nut.density"] == DEFAULT_PARAMETERS["nut.density"]
        for name, value in run.items():
            assert s[name] == value
    assert {s["nut-nut.static_friction"] for s in sets} == {0.2, 0.3, 0.4}
    with pytest.raises(DoeError, match="cannot also be fixed"):
        box_behnken(factors(3), fixed={"nut-nut.static_friction": 0.5})
    with pytest.raises(ParameterError):
        box_behnken([Factor("nut-nut.static_fricton", 0.2, 0.4), *factors(3)[1:]])


def test_design_record_round_trip_json():
    d = central_composite(factors(3), variant="rotatable", center=3, seed=2)
    d2 = Design.from_dict(json.loads(json.dumps(d.to_dict())))
    assert np.array_equal(d2.coded, d.coded)
    assert np.array_equal(d2.std_order, d.std_order)
    assert d2.fixed == d.fixed and d2.point_types == d.point_types
    assert d2.parameter_sets() == d.parameter_sets()


def test_csv_round_trip_with_responses(tmp_path):
    d = plackett_burman(STUDY_SCREENING_FACTORS, n_runs=12, seed=3)
    path = d.write_csv(tmp_path / "pb.csv")
    back = read_design_csv(path)
    assert back.kind == "plackett-burman"
    assert np.array_equal(back.coded, d.coded)
    assert np.array_equal(back.dummy, d.dummy)
    assert [f.to_dict() for f in back.factors] == [f.to_dict() for f in d.factors]
    assert back.fixed == d.fixed
    assert "angle" in back.responses and np.all(np.isnan(back.responses["angle"]))
    with pytest.raises(DoeError, match="no value for run"):
        back.response("angle")
    filled = back.with_response("angle", np.arange(12.0))
    again = read_design_csv(filled.write_csv(tmp_path / "filled.csv"))
    assert np.array_equal(again.response("angle"), np.arange(12.0))


def test_csv_without_metadata_from_another_program(tmp_path):
    # an EDEM user's own table: factor columns in natural units and the response last
    rng = np.random.default_rng(0)
    d = box_behnken(factors(3), center=3)
    y = rng.normal(40, 1, d.n_runs)
    lines = ["mu_s,mu_r,e,angle"]
    for row, v in zip(d.natural, y, strict=True):
        lines.append(",".join(f"{x:g}" for x in row) + f",{v:.4f}")
    path = tmp_path / "edem.csv"
    path.write_text("\n".join(lines) + "\n")
    back = read_design_csv(path)
    assert back.factor_names == ["mu_s", "mu_r", "e"]
    assert np.allclose(back.coded, d.coded)
    m = fit_model(back, "angle", "quadratic")
    assert m.n == 15 and m.lack_of_fit is not None and m.pure_error.df == 2
    with pytest.raises(ParameterError):
        back.parameter_sets()  # names the engine does not know cannot make runs

"""The virtual bench tests return their input where theory says they must (docs/gap.md)."""

from __future__ import annotations

import math

import pytest

from engine.params import STUDY_MEASURED, ParameterError
from engine.scenes.bench import (
    BenchModel,
    bulk_density_test,
    drop_test,
    lab_drop_estimator_bias,
    roll_test,
    rolling_onset_tan,
    slide_test,
)

SPHERE = ((0.0, 0.0, 0.0, 7.5),)


def _model(**pairs: float) -> BenchModel:
    return BenchModel(parameters={**STUDY_MEASURED, **pairs})


@pytest.mark.parametrize("e", [0.32, 0.6])
def test_sphere_drop_returns_the_input_restitution(e):
    # a sphere falls from 200 mm onto steel; with a fine time step (1 % of the Rayleigh step:
    # about 250 steps per contact) the filmed rebound returns the input e. The time-step
    # resolution error at the scenes' 20 % is the subject of the next test.
    model = BenchModel(parameters={**STUDY_MEASURED, "nut-steel.restitution": e},
                       template_mm=SPHERE, template_name="sphere",
                       protocol={"drop_estimator": "corrected", "time_step_fraction": 0.01})
    r = drop_test(model, "steel", n=2, seed=3)
    assert r.n == 2 and r.extra["kept_fraction"] == 1.0  # a sphere never tips
    # 0.6 %: the remaining O(dt) discretisation of the damped Hertz contact
    assert r.mean == pytest.approx(e, rel=0.006)
    # the lab's estimator (mean velocity over each 5 ms window) is biased low by gravity
    lab = drop_test(model.updated(protocol={**model.protocol, "drop_estimator": "lab"}),
                    "steel", n=1, seed=3)
    v0 = math.sqrt(2 * 9.81 * 0.2)
    # the windows' nearest frames lie 0 to 1 frame (1.25 ms) from the contact
    low = lab_drop_estimator_bias(r.mean, v0, gap_out_s=1.25e-3)
    high = lab_drop_estimator_bias(r.mean, v0, gap_in_s=1.25e-3)
    assert low - 0.001 < lab.mean < high + 0.001
    assert lab.mean < r.mean


def test_realised_restitution_at_the_scene_time_step_is_low():
    # at the stacking scene's 20 % of the Rayleigh step a 7.5 mm sphere's contact spans about
    # 12 steps and the realised e comes out 5-10 % under the input: a numerical part of the gap
    model = BenchModel(parameters={**STUDY_MEASURED, "nut-steel.restitution": 0.32},
                       template_mm=SPHERE, template_name="sphere",
                       protocol={"drop_estimator": "corrected"})
    r = drop_test(model, "steel", n=1, seed=3)
    assert 0.28 < r.mean < 0.31


def test_nut_drops_on_steel_and_on_nuts_keep_flat_impacts():
    model = _model()
    steel = drop_test(model, "steel", n=6, seed=1)
    nuts = drop_test(model, "nut", n=4, seed=1)
    assert steel.n == 6 and nuts.n == 4
    # random orientations: some drops hit with a tip and are discarded, more on the bumpy plate
    assert steel.extra["kept_fraction"] > nuts.extra["kept_fraction"] > 0.1
    # e of the nut's centre of mass is at most the input (rotation takes energy), and the
    # kept drops are those within the direction rule
    assert 0.2 < steel.mean <= 0.33
    assert steel.extra["mean_turn_deg"] < 20.0


@pytest.mark.parametrize("mu", [0.4, 0.58])
def test_glued_group_slides_at_atan_mu(mu):
    # Coulomb: tan(theta) = mu. The observer's onset (speed above 1 mm/s at 2 deg/s tilting)
    # lags by sqrt(2 v w / (g (cos + mu sin))) = 0.15 deg: tan(theta) rises by < 0.005
    r = slide_test(_model(**{"nut-steel.static_friction": mu}), "steel", n=2, seed=2)
    assert r.n == 2 and set(r.extra["modes"]) == {"slid"}
    for v in r.values:
        assert mu - 0.001 < v < mu + 0.008


def test_a_loaded_group_slides_at_the_same_tilt_unless_its_contacts_adhere():
    # Coulomb's cap is proportional to the load, so a weight on the group (8 times its own)
    # leaves the tilt where it was (the replicates' headings are the same: same seed). With
    # sjkr cohesion the cap gains mu k pi R* d per contact, a share that falls with the load
    # (d ~ F^(2/3), so F_c / F ~ F^(-1/3)): the light group holds the steeper tilt. At
    # 2e4 J/m3 the light group's boost is about 10 %; the loaded one keeps about half of it.
    model = _model()
    light = slide_test(model, "steel", n=2, seed=2)
    loaded = slide_test(model, "steel", n=2, seed=2, load=8.0)
    assert loaded.conditions == {"plate": "steel", "load": 8.0}
    assert loaded.values == pytest.approx(light.values, abs=1e-3)
    sticky = model.updated(model={"cohesion": "sjkr"},
                           cohesion={"nut-nut": 2.0e4, "nut-steel": 2.0e4})
    light_c = slide_test(sticky, "steel", n=2, seed=2).mean
    loaded_c = slide_test(sticky, "steel", n=2, seed=2, load=8.0).mean
    assert light_c > 1.05 * light.mean
    assert light.mean + 0.005 < loaded_c < light_c - 0.01
    with pytest.raises(ParameterError, match="load"):
        slide_test(model, "steel", n=1, load=60.0)


@pytest.mark.parametrize("lever", ["com", "element"])
@pytest.mark.parametrize("mu_r", [0.2, 0.35])
def test_sphere_rolls_at_the_tilt_of_its_rolling_model(mu_r, lever):
    # type A with the limiter: a sphere at rest starts rolling when tan(theta) > mu_r L / R;
    # on a plate L = R for both levers (docs/gap.md derives it); mu_s high so it cannot slide
    model = BenchModel(parameters={**STUDY_MEASURED, "nut-steel.rolling_friction": mu_r,
                                   "nut-steel.static_friction": 0.9},
                       template_mm=SPHERE, template_name="sphere",
                       model={"rolling": "type_a", "rolling_lever": lever})
    r = roll_test(model, "steel", n=1, seed=0)
    assert r.extra["modes"] == ["rolled"]
    expected = rolling_onset_tan(mu_r, 0.0075, 0.0075)
    assert expected - 0.001 < r.values[0] < expected + 0.008


def test_nut_laid_flat_rolls_on_its_waist_at_mu_r():
    # the study's clump lies on its 7.5 mm middle sphere, which sits on the centre of mass:
    # the COM lever equals the element radius and the nut rolls at tan = mu_r like a sphere
    r = roll_test(_model(**{"nut-steel.rolling_friction": 0.46}), "steel", n=1, seed=0)
    assert r.extra["modes"] == ["rolled"]
    assert 0.459 < r.values[0] < 0.468


@pytest.mark.parametrize(("model", "lever_mm"), [
    ({"rolling": "type_a", "rolling_lever": "com"}, 12.4),  # the tip contact's COM distance
    ({"rolling": "type_a", "rolling_lever": "element"}, 4.0),  # the tip sphere's radius
    ({"rolling": "epsd"}, 4.0),  # type C's limit: mu_r R* F_n, R* the tip sphere's radius
])
def test_a_nut_stood_on_its_end_tips_at_the_tilt_its_lever_predicts(model, lever_mm):
    # stood on its 4 mm tip sphere, whose contact lies 8.4 + 4 = 12.4 mm below the centre of
    # mass: the friction that holds the nut on the slope has a moment about the centre of
    # 12.4 mm x F, and the rolling moment holds it up to mu_r N L, so it tips over at
    # tan = mu_r L / 12.4 mm (docs/gap.md, "A nut stood on its end"): mu_r under the
    # centre-of-mass lever, a third of it when the lever is the tip sphere's radius.
    # mu_s 0.58 > mu_r, so it cannot slide first. Tolerance as for the sphere: the tilt
    # overshoots by the ramp's resolution (+0.003 measured), never undershoots.
    mu_r = 0.46
    m = BenchModel(parameters={**STUDY_MEASURED, "nut-steel.rolling_friction": mu_r},
                   model=model)
    r = roll_test(m, "steel", n=2, seed=0, laid="length")
    assert r.conditions == {"plate": "steel", "laid": "length"}
    assert r.extra["modes"] == ["rolled", "rolled"]
    expected = rolling_onset_tan(mu_r, lever_mm * 1e-3, 12.4e-3)
    assert expected - 0.001 < min(r.values) and max(r.values) < expected + 0.006


def test_bulk_density_of_a_small_filled_tube():
    model = BenchModel(parameters=STUDY_MEASURED, protocol={"bulk_height_mm": 40.0})
    r = bulk_density_test(model, n=1, seed=1)
    # loose random packings of elongated clumps in a tube 3 nuts wide: solid fraction between
    # 0.25 (very loose, strong wall effect) and 0.6 (random close packing of spheres 0.64)
    fraction = r.mean / 875.4
    assert 0.25 < fraction < 0.6
    assert r.extra["n_inside"][0] > 15

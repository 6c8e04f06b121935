"""Presets say which test they are; settings are validated once, with the field named; adaptive
replication stops at its target standard error or at its cap."""

from __future__ import annotations

import math

import pytest

import engine.api as api
from engine.params import ParameterError
from engine.scenes.presets import PRESET_NAMES, PRESETS, protocol_of, resolve_settings

# a small overflowing scene: the 80 mm tube cut to 30 mm holds about 27 nuts and a heap of about
# 10 above its rim; 90 are generated
SMALL_OVERFLOW = {"cylinder_height_mm": 30.0, "n_particles": 90, "plate_radius_mm": 150.0}


def test_presets_are_the_three_tests():
    assert PRESET_NAMES == ("paper", "lab", "quick") == tuple(PRESETS)
    paper, lab, quick = (resolve_settings(p, None) for p in PRESET_NAMES)
    # paper: the study's simulated protocol, 500 generated at 200/s (2.5 s) at 0.5 m/s down
    assert paper.fill_protocol == "overflow" and paper.n_particles == 500
    assert paper.factory_rate == 200.0 and paper.factory_speed == 0.5
    assert paper.n_particles / paper.factory_rate == pytest.approx(2.5)
    assert (paper.cylinder_diameter_mm, paper.cylinder_height_mm) == (80.0, 150.0)
    assert paper.lift_speed == 0.05
    # lab: the same tube filled flush; quick: paper's protocol with fewer nuts
    assert lab.fill_protocol == "flush" and lab.cylinder_height_mm == 150.0
    assert quick.fill_protocol == "overflow" and 135 < quick.n_particles < paper.n_particles
    assert quick.lift_speed == 0.1  # docs/stacking.md: tracks paper's angle at 2/3 of the cost
    assert "overflow kept" in protocol_of(paper) and "flush" in protocol_of(lab)
    # paper puts calm nuts to sleep (the speed rule, 2 mm/s for 0.05 s: docs/stacking.md), and
    # says so; the others do not sleep
    assert (paper.sleep_speed, paper.sleep_time, paper.sleep_rule) == (0.002, 0.05, "speed")
    assert "calmer than 2 mm/s for 0.05 s sleep (speed rule)" in protocol_of(paper)
    assert lab.sleep_speed == quick.sleep_speed == 0.0
    assert "sleep" not in protocol_of(lab) + protocol_of(quick)


@pytest.mark.parametrize("override, field, words", [
    ({"factory_gap_mm": math.nan}, "settings.factory_gap_mm", "finite"),
    ({"lift_clearance_mm": math.inf}, "settings.lift_clearance_mm", "finite"),
    ({"fill_margin_mm": 1e308}, "settings.fill_margin_mm", "[0, 100]"),
    ({"min_stage_time": -1.0}, "settings.min_stage_time", "[0, 10]"),
    ({"n_particles": True}, "settings.n_particles", "integer"),
    ({"n_particles": 1.5}, "settings.n_particles", "integer"),
    ({"template": 5}, "settings.template", "string"),
    ({"template": "x" * 30_000}, "settings.template", "characters"),
    ({"fill_protocol": "poured"}, "settings.fill_protocol", "overflow"),
    ({"n_particles": 0}, "settings.n_particles", "overflow protocol"),
    ({"colour": "red"}, "settings.colour", "unknown setting"),
    # the factory region must hold the clump in every orientation (the nut: 24.8 mm long,
    # 26.7 mm at its largest size scale); 20 mm deep made 201 of 500 nuts in the fill's cap
    ({"factory_depth_mm": 20.0}, "settings.factory_depth_mm", "every orientation"),
    ({"template": "sphere:20", "cylinder_diameter_mm": 40.0}, "settings.cylinder_diameter_mm",
     "every orientation"),
    ({"template": "bogus"}, "settings.template", "unknown template"),
    ({"factory_radius_mm": 10.0}, "settings.factory_radius_mm", "every orientation"),
    ({"final_settle_min": 3.0}, "settings.final_settle_min", "final settle cap 2"),
])
def test_bad_settings_are_refused_with_the_field_named(override, field, words):
    with pytest.raises(ParameterError) as err:
        resolve_settings("paper", override)
    assert err.value.field == field and words in err.value.message


def test_a_longer_final_settle_is_part_of_the_protocol():
    longer = resolve_settings("paper", {"final_settle_min": 2.0})
    assert "after at least 2 s of final settling" in protocol_of(longer)
    assert "settling" not in protocol_of(resolve_settings("paper", None))


def test_the_factory_region_is_inside_the_tube_unless_its_radius_is_set():
    assert resolve_settings("paper", None).factory_radius_m() == pytest.approx(0.039)
    wide = resolve_settings("paper", {"factory_radius_mm": 55.0})
    assert wide.factory_radius_m() == pytest.approx(0.055)


PROGRESS: list = []


@pytest.fixture(scope="module")
def small_overflow():
    return api.run_stacking_angle(preset="paper", seed=2, overrides=SMALL_OVERFLOW,
                                  progress=PROGRESS.append)


def test_progress_estimate_is_near_the_simulated_time(small_overflow):
    from engine.dem.templates import NUT_TEMPLATE
    from engine.scenes.stacking import simulated_time_estimate

    simulated = sum(s.sim_time_s for s in small_overflow.stages)
    estimate = simulated_time_estimate(resolve_settings("paper", SMALL_OVERFLOW),
                                       NUT_TEMPLATE.volume)
    assert 0.6 < estimate / simulated < 1.5  # a fraction, not a promise
    fractions = [p.fraction for p in PROGRESS]
    assert fractions == sorted(fractions) and fractions[-1] >= 0.6
    # the study's protocols: paper 6.6 s and quick 3.7 s simulated (benchmarks/README.md)
    for preset, measured in (("paper", 6.61), ("quick", 3.68)):
        est = simulated_time_estimate(resolve_settings(preset, None), NUT_TEMPLATE.volume)
        assert abs(est / measured - 1.0) < 0.15, preset


def test_overflow_protocol_spills_round_the_tube_and_records_itself(small_overflow):
    r = small_overflow
    assert r.preset == "paper" and r.protocol.startswith("overflow: 80 x 30 mm tube, 90 generated")
    assert r.preset_settings["fill_protocol"] == "overflow"
    assert r.n_generated == 90  # exactly n_particles, whatever the tube holds
    # the tube and its heap hold under half of them: the rest spill round it
    assert r.n_spilled >= 20
    assert r.n_generated == r.n_in_pile + r.n_loose + r.n_removed + r.n_on_tube
    assert math.isfinite(r.angle_deg) and 15.0 < r.angle_deg < 65.0


def test_cohesion_settings_act_through_the_sjkr_law_only(small_overflow):
    coh = {**SMALL_OVERFLOW, "cohesion_nut_nut": 5.0e4, "cohesion_nut_steel": 5.0e4}
    r = api.run_stacking_angle(preset="paper", seed=2, model={"cohesion": "sjkr"},
                               overrides=coh)
    assert r.preset_settings["cohesion_nut_nut"] == 5.0e4
    assert r.angle_deg != small_overflow.angle_deg  # the attraction changed the pile
    # with the cohesion slot off the densities are not read: the same pile, bit for bit
    off = api.run_stacking_angle(preset="paper", seed=2, overrides=coh)
    assert off.angle_deg == small_overflow.angle_deg


def test_the_final_settle_lasts_at_least_final_settle_min(small_overflow):
    """The same run to the bit up to the final settle, which then lasts 0.4 s at least."""
    r = api.run_stacking_angle(preset="paper", seed=2,
                               overrides={**SMALL_OVERFLOW, "final_settle_min": 0.4})
    before = small_overflow.stages
    assert [s.steps for s in r.stages[:3]] == [s.steps for s in before[:3]]
    assert before[3].sim_time_s < 0.4 <= r.stages[3].sim_time_s
    assert "after at least 0.4 s of final settling" in r.protocol


def test_lab_protocol_fills_flush_without_spilling():
    r = api.run_stacking_angle(preset="lab", seed=2, overrides={"cylinder_height_mm": 40.0,
                                                                 "plate_radius_mm": 150.0})
    assert r.protocol.startswith("flush") and r.preset_settings["fill_protocol"] == "flush"
    assert r.n_spilled <= 1  # filled to the rim, not over it
    assert 25 <= r.n_generated <= 50  # about 135 x 40 / 150 = 36 nuts


def test_replicates_stop_at_the_target_or_the_cap(small_overflow, monkeypatch):
    angles = iter([40.0, 44.0, 41.0, 43.0, 42.0, 42.0, 42.0, 42.0])

    def fake_run(parameters, preset, seed, progress, out_dir, model, overrides):
        return small_overflow.model_copy(update={"angle_deg": next(angles), "seed": seed})

    monkeypatch.setattr(api, "run_stacking_angle", fake_run)
    # se after n runs: 2: 2.0, 3: 1.20, 4: 0.91 -> a target of 1.0 stops at 4 seeds
    s = api.run_replicates(seed=7, target_se_deg=1.0, max_replicates=8)
    assert s.n == 4 and s.seeds == [7, 8, 9, 10] and "<= target" in s.stop_reason
    assert s.angle_deg == pytest.approx(42.0) and s.se_deg == pytest.approx(s.sd_deg / 2)
    assert s.se_deg <= 1.0
    angles = iter([40.0, 44.0, 40.0, 44.0])
    s = api.run_replicates(seed=0, target_se_deg=0.1, max_replicates=4)
    assert s.n == 4 and "cap of 4" in s.stop_reason and s.se_deg > 0.1
    angles = iter([40.0, 44.0])
    s = api.run_replicates(seed=0, replicates=2)
    assert s.n == 2 and s.sd_deg == pytest.approx(math.sqrt(8.0))


def test_a_run_without_a_measurable_angle_stops_the_series(small_overflow, monkeypatch):
    monkeypatch.setattr(api, "run_stacking_angle", lambda *a, **k: small_overflow.model_copy(
        update={"angle_deg": math.nan}))
    with pytest.raises(ValueError, match="could not be measured"):
        api.run_replicates(replicates=3)


@pytest.mark.parametrize("kw, field", [
    ({"target_se_deg": 0.0}, "target_se_deg"),
    ({"target_se_deg": math.nan}, "target_se_deg"),
    ({"target_se_deg": 1.0, "replicates": 3}, "replicates"),
    ({"target_se_deg": 1.0, "max_replicates": 1}, "max_replicates"),
    ({"target_se_deg": 1.0, "min_replicates": 20, "max_replicates": 10}, "min_replicates"),
    ({"replicates": 0}, "replicates"),
])
def test_replicate_plan_refuses_bad_input(kw, field):
    with pytest.raises(ParameterError) as err:
        api.replicate_plan(kw.get("replicates"), kw.get("target_se_deg"),
                           kw.get("min_replicates"), kw.get("max_replicates"))
    assert err.value.field == field


def test_the_light_vocabulary_matches_the_measurement():
    from engine.measure.repose import FLANK_REFERENCES as MEASURED
    from engine.scenes.presets import FLANK_REFERENCES

    assert FLANK_REFERENCES == MEASURED


def test_the_sleep_rules_are_the_engines():
    from engine.dem.state import SLEEP_WAKE_RULES
    from engine.scenes.presets import SLEEP_RULES

    assert SLEEP_RULES == SLEEP_WAKE_RULES


def test_the_service_overrides_carry_the_engines_ranges() -> None:
    """One source: every numeric setting has its range in the engine's table, and the service's
    override schema shows exactly that range (minimum / maximum) in the OpenAPI."""
    from dataclasses import fields

    from engine.scenes.presets import SETTING_CHOICES, SETTING_RANGES, StackingSettings
    from service.schemas.core import StackingOverrides

    numeric = {f.name for f in fields(StackingSettings) if f.type in ("int", "float")}
    assert numeric == set(SETTING_RANGES)
    assert set(SETTING_CHOICES) | {"template"} == {
        f.name for f in fields(StackingSettings) if f.type == "str"}
    props = StackingOverrides.model_json_schema()["properties"]
    for name, allowed in SETTING_RANGES.items():
        shown = next(s for s in props[name]["anyOf"] if s.get("type") != "null")
        low_key = "exclusiveMinimum" if allowed.low_open else "minimum"
        assert (shown[low_key], shown["maximum"]) == (allowed.low, allowed.high), name
    for name, choices in SETTING_CHOICES.items():
        shown = next(s for s in props[name]["anyOf"] if s.get("type") != "null")
        assert tuple(shown["enum"]) == choices, name


def test_on_stage_sees_every_stage_start_and_a_hook_that_reads_changes_nothing(small_overflow):
    """The scene's hook for benchmarks (bench_scatter kicks the bed through it) is called as
    each stage starts, in order, and a hook that only reads leaves the run the same to the
    bit."""
    from engine.scenes.stacking import run_stacking

    seen: list[tuple[str, float]] = []
    r = run_stacking({}, preset="paper", seed=2, overrides=SMALL_OVERFLOW,
                     on_stage=lambda name, sim: seen.append((name, sim.time)))
    assert [name for name, _ in seen] == [s.name for s in r.stages] == \
        ["fill", "settle", "lift", "settle2"]
    for k, (_, t) in enumerate(seen):
        assert t == pytest.approx(sum(s.sim_time_s for s in r.stages[:k]), abs=1e-9)
    assert r.angle_deg == small_overflow.angle_deg

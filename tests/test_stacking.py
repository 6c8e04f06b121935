"""A lab-protocol stacking-angle run (80 x 120 mm tube filled flush): a cone forms, nuts are
accounted for, runs repeat bit for bit."""

from __future__ import annotations

import json
import math

import pytest

from engine.api import run_stacking_angle
from engine.params import ParameterError

SHORT_TUBE = {"cylinder_height_mm": 120.0, "plate_radius_mm": 200.0, "final_settle_cap": 1.0,
              "settle_cap": 1.0}


@pytest.fixture(scope="module")
def quick_pair():
    first = run_stacking_angle(preset="lab", seed=3, overrides=SHORT_TUBE)
    again = run_stacking_angle(preset="lab", seed=3, overrides=SHORT_TUBE)
    return first, again


def test_quick_run_forms_a_cone_and_accounts_for_every_nut(quick_pair):
    r, _ = quick_pair
    assert r.n_generated >= 80  # the 80 x 120 mm cylinder filled to the rim
    assert r.n_spilled == 0  # filled without spilling
    assert r.n_generated == r.n_in_pile + r.n_loose + r.n_removed + r.n_on_tube
    assert r.n_on_tube == 0  # a flush fill leaves nothing on the tube's top rim
    assert r.n_in_pile >= 0.9 * r.n_generated
    # a cone: the pile is several nuts high, narrower than the plate, with sloping flanks
    assert r.pile_height_mm > 40.0  # more than three nut thicknesses
    assert r.pile_base_radius_mm > 45.0  # wider than the cylinder it came out of
    for angle in (r.angle_deg, r.surface.mean_deg, r.silhouette.mean_deg,
                  r.height_ratio_angle_deg):
        assert math.isfinite(angle) and 15.0 < angle < 65.0
    assert r.surface.n == 8 and r.silhouette.n >= 8
    heights = r.profile.h_mm
    assert heights[0] > heights[-1] + 20.0  # the profile falls from the axis outwards
    assert [s.name for s in r.stages] == ["fill", "settle", "lift", "settle2"]
    assert r.stages[2].end_reason == "rim cleared the pile"
    assert r.engine_version and r.model_spec["rolling"] == "type_a"
    json.dumps(r.model_dump())  # the record is JSON-serialisable


def test_same_seed_repeats_bit_for_bit(quick_pair):
    a, b = quick_pair
    da, db = a.model_dump(), b.model_dump()
    for volatile in ("wall_s", "sphere_steps_per_s", "stages"):
        da.pop(volatile)
        db.pop(volatile)
    assert da == db
    assert [s.steps for s in a.stages] == [s.steps for s in b.stages]


def test_bad_input_is_refused_before_running():
    with pytest.raises(ParameterError) as err:
        run_stacking_angle({"nut-nut.static_friction": 5.0})
    assert err.value.field == "nut-nut.static_friction" and "[0, 2]" in err.value.message
    with pytest.raises(ParameterError) as err:
        run_stacking_angle({"nut-nut.friction": 0.5})
    assert err.value.field == "nut-nut.friction"
    with pytest.raises(ParameterError) as err:
        run_stacking_angle(overrides={"time_step_fraction": 0.9})
    assert err.value.field == "settings.time_step_fraction"
    with pytest.raises(ParameterError) as err:
        run_stacking_angle(preset="huge")
    assert err.value.field == "preset"

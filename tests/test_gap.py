"""The gap layer: effects are real model changes, the diagnosis finds a withheld effect."""

from __future__ import annotations

import json

import numpy as np
import pytest

from engine.gap.benchmark import CALIBRATE, run_benchmark
from engine.gap.diagnose import DiagnosisSettings, Observation, evaluate
from engine.gap.effects import EFFECTS, Effect, flattened_spheres, register_effect
from engine.params import STUDY_MEASURED
from engine.scenes.bench import BenchModel, _extent


def test_flattened_clump_has_the_measured_cross_section_and_is_not_axisymmetric():
    model = EFFECTS["flattened"].apply(BenchModel(parameters=STUDY_MEASURED), 1.0)
    tpl = model.template()
    assert tpl.n_spheres == 14
    # body axes: x long, y width, z thickness (principal moments I1 < I2 < I3)
    assert _extent(tpl, 0) * 1e3 == pytest.approx(24.8, abs=0.01)
    assert _extent(tpl, 1) * 1e3 == pytest.approx(15.1, abs=0.01)
    assert _extent(tpl, 2) * 1e3 == pytest.approx(12.8, abs=0.01)
    i1, i2, i3 = tpl.inertia_unit_density
    assert i2 < i3 * 0.97  # no longer axisymmetric
    # magnitude 0 is the study's clump
    assert len(flattened_spheres(0.0)) == 7


def test_effects_are_off_at_zero_and_change_the_model_otherwise():
    base = BenchModel(parameters=STUDY_MEASURED)
    for name, eff in EFFECTS.items():
        assert eff.apply(base, 0.0) is base, name
        changed = eff.apply(base)
        assert changed.to_dict() != base.to_dict(), name


def test_a_loaded_slide_is_the_light_one_weighted_same_headings():
    # With the element lever a glued group whose contact line lies across the slope rocks at
    # tan ~ mu_r (0.47) before it slides at mu_s (0.61); which heading a replicate gets
    # decides it. Drawn independently, a light slide that slid and a loaded one that rocked
    # read as a load dependence, which only cohesion has: a lever case of the blind benchmark
    # was once named "cohesion" that way. The two share their seeds, so they rock together.
    params = {**STUDY_MEASURED, "nut-steel.static_friction": 0.6065,
              "nut-steel.rolling_friction": 0.4727}
    model = EFFECTS["lever"].apply(BenchModel(parameters=params), 1.0)
    light = Observation("slide.tan_tilt", {"plate": "steel"}, 0.6, 0.028, 20)
    loaded = Observation("slide.tan_tilt", {"plate": "steel", "load": 20.0}, 0.6, 0.028, 20)
    out = evaluate(model, [light, loaded], DiagnosisSettings(replicates={"slide.tan_tilt": 2}),
                   seed=4)
    assert out[light.key][0] < 0.59  # one of the two headings rocked (seed 4: 0.577)
    assert out[loaded.key][0] == pytest.approx(out[light.key][0], abs=1e-3)


def test_shape_and_cohesion_effects_reach_the_stacking_scene():
    from engine.dem.templates import template_from_spec
    from engine.scenes.bench import stacking_overrides
    from engine.scenes.presets import resolve_settings

    base = BenchModel(parameters=STUDY_MEASURED)
    assert stacking_overrides(base) == {}
    flat = EFFECTS["flattened"].apply(base, 1.0)
    over = stacking_overrides(flat, preset_note="x")
    settings = resolve_settings("quick", {k: v for k, v in over.items() if k != "preset_note"})
    tpl = template_from_spec(settings.template)
    assert tpl.n_spheres == 14
    assert np.allclose(tpl.sphere_radius, flat.template().sphere_radius)
    assert stacking_overrides(EFFECTS["smoother"].apply(base, 3.0))["template"].count("[") == 14
    coh = stacking_overrides(EFFECTS["cohesion"].apply(base, 3.0e4))
    assert coh == {"cohesion_nut_nut": 3.0e4, "cohesion_nut_steel": 3.0e4}
    for name in ("flattened", "smoother", "cohesion"):
        assert "stacking.angle" in EFFECTS[name].reaches, name
    # a faster lift adds to the protocol's own speed (paper 0.05 m/s, quick 0.1 m/s)
    fast = EFFECTS["lift_speed"].apply(base, 0.03)
    assert stacking_overrides(fast, "paper")["lift_speed"] == pytest.approx(0.08)
    assert stacking_overrides(fast, "quick")["lift_speed"] == pytest.approx(0.13)


def test_users_can_register_an_effect():
    eff = Effect("heavier_nut", "denser nuts", "kg/m3", 50.0, (0.0, 500.0),
                 lambda m, a: m.updated(parameters={
                     "nut.density": m.resolved_parameters()["nut.density"] + a}))
    register_effect(eff)
    try:
        with pytest.raises(ValueError):
            register_effect(eff)
        m = EFFECTS["heavier_nut"].apply(BenchModel(parameters=STUDY_MEASURED))
        assert m.resolved_parameters()["nut.density"] == pytest.approx(925.4)
    finally:
        EFFECTS.pop("heavier_nut")


def test_observation_keys_and_round_trip():
    o = Observation("roll.tan_tilt", {"plate": "steel", "laid": "width"}, 0.46, 0.045, 20)
    assert o.key == "roll.tan_tilt[laid=width,plate=steel]"
    assert Observation.from_dict(json.loads(json.dumps(o.to_dict()))) == o
    assert o.se == pytest.approx(0.045 / np.sqrt(20))


def test_tiny_blind_benchmark_finds_the_flattening_and_blames_nothing_without_it():
    # two cases drawn from the seed: no effect, and the flattened cross-section; the
    # diagnosis gets the noisy observations (study sds, n = 20) and the nominal model only
    settings = DiagnosisSettings(calibrate=CALIBRATE["tiny"], mc_draws=100,
                                 replicates={"drop.restitution": 6, "roll.tan_tilt": 1})
    saved: list[dict] = []
    seen: list[float] = []
    result = run_benchmark(n_cases=2, seed=3, suite="tiny", effects=["flattened"],
                           settings=settings, progress=lambda what, f: seen.append(f),
                           checkpoint=lambda r: saved.append(r))
    # each finished case is handed out at once (a stopped run keeps it), and the progress
    # follows the diagnoses' own steps, rising to 1 at the end
    assert [r["cases_done"] for r in saved] == [1, 2] and saved[-1]["cases"] == result["cases"]
    assert len(seen) > 2 * 2 and seen == sorted(seen) and seen[-1] == 1.0
    cases = {r["effect"]: r for r in result["cases"]}
    assert set(cases) == {"none", "flattened"}
    assert cases["none"]["named"] == "none"
    # each row says where the gap lay: the baseline's z on the held-out observable
    assert set(cases["none"]["baseline_z"]) == {"roll.tan_tilt[laid=width,plate=steel]"}
    flat = cases["flattened"]
    assert flat["named"] == "flattened"
    # the magnitude (fraction of the measured flattening) recovered within 30 %
    assert flat["magnitude_recovered"] == pytest.approx(flat["magnitude"], rel=0.3)
    # once modelled, the held-out gap shrinks by at least half
    assert flat["held_out_rms_after"] <= 0.5 * flat["held_out_rms_before"]
    # the flattening leaves a gap beyond noise in the data, the no-effect draw none
    assert flat["baseline_p"] < 0.01 < cases["none"]["baseline_p"]
    assert (result["gap_seen"], result["gap_seen_correct"]) == (1, 1)
    assert result["gap_not_seen"] == ["none"]


def test_a_synthetic_observation_states_the_noise_its_mean_carries(monkeypatch):
    """The synthetic lab's mean scatters about the true model's expectation by the lab's
    noise and by the seed error of the simulated truth; its record's sd / sqrt(n) must say
    both, so the true model's standardised residual has unit variance (stand-in simulation:
    the expectation plus a seed error of known size)."""
    import engine.gap.benchmark as bm

    truth = {"stacking.angle": (45.0, 1.3), "drop.restitution": (0.3, 0.006)}
    rng = np.random.default_rng(11)

    def noisy(model, obs, settings, seed, **kw):  # type: ignore[no-untyped-def]
        return {o.key: (truth[o.observable][0] + truth[o.observable][1]
                        * rng.standard_normal(), truth[o.observable][1]) for o in obs}

    monkeypatch.setattr(bm, "evaluate", noisy)
    monkeypatch.setitem(bm.SUITES, "_two", (("stacking.angle", {"preset": "quick"}, 0.535),
                                            ("drop.restitution", {"plate": "steel"}, 0.022)))
    z = {k: [] for k in truth}
    for i in range(2000):
        case = bm.Case(i, None, 0.0, dict(STUDY_MEASURED), 1000 + i)
        for o in bm.synthesise(case, "_two", DiagnosisSettings()):
            z[o.observable].append((o.mean - truth[o.observable][0]) / o.se)
    # 2000 draws: the sd of a unit-variance sample is within 0.05 of 1 (3.2 se); stating the
    # lab's sd alone gave 10.9 for the angle and 1.6 for the drop
    for k, v in z.items():
        assert np.std(v) == pytest.approx(1.0, abs=0.05), k


def test_a_deterministic_tests_record_states_the_lab_sd_alone(monkeypatch):
    """A glued group slides at the same tilt at every heading (the headings differ, the tilt
    does not), so the simulated truth of the slide carries no seed error and its synthetic
    record must state the lab's 0.028 exactly, not the diagnosis' floor of 0.003 under the
    simulation's error (which made it 0.031 until session 23)."""
    import engine.gap.benchmark as bm

    monkeypatch.setitem(bm.SUITES, "_slides", (("slide.tan_tilt", {"plate": "steel"}, 0.028),
                                               ("slide.tan_tilt", {"plate": "steel",
                                                                   "load": 20.0}, 0.028)))
    case = bm.Case(0, None, 0.0, dict(STUDY_MEASURED), 5)
    obs = bm.synthesise(case, "_slides", DiagnosisSettings())
    assert [o.sd for o in obs] == [0.028, 0.028]
    # the lab's noise is drawn about the truth (tan 0.583 at mu_s 0.58): within 4 se of it
    assert all(abs(o.mean - 0.5834) < 4 * 0.028 / np.sqrt(20) for o in obs)


def test_a_case_run_alone_is_drawn_as_in_the_whole_run(monkeypatch):
    """--only-cases: the skipped cases are drawn all the same, so case 3 run alone has the
    effect, magnitude, parameters and seeds it has in a run of every case (stand-in
    synthesis and diagnosis: what is compared is the draw)."""
    import engine.gap.benchmark as bm

    def drawn(only):  # type: ignore[no-untyped-def]
        seen = []
        monkeypatch.setattr(bm, "synthesise", lambda case, suite, settings: seen.append(case))
        monkeypatch.setattr(bm, "diagnose", lambda obs, model, settings, progress=None: {
            "which": {"best": None, "magnitude": None, "not_told_apart": [], "verdict": "",
                      "candidates": [], "baseline_p": 1.0},
            "where": {"observables": []},
            "how_far": {"held_out_rms_before": 1.0, "held_out_rms_after": 1.0}})
        result = run_benchmark(n_cases=5, seed=6, suite="steel", only_cases=only)
        return seen, result

    every, _ = drawn(None)
    alone, result = drawn([3])
    assert alone == [every[3]] and result["cases_done"] == 1
    assert [r["case"] for r in result["cases"]] == [3]
    with pytest.raises(ValueError, match="only_cases"):
        run_benchmark(n_cases=5, seed=6, suite="steel", only_cases=[5])


def test_an_evaluation_in_two_processes_is_the_one_in_one():
    # every bench test and every stacking seed carries its own seed, so where it runs cannot
    # change what it returns: the same means and standard errors, to the bit
    obs = [Observation("drop.restitution", {"plate": "steel"}, 0.3, 0.02, 20),
           Observation("roll.tan_tilt", {"plate": "steel", "laid": "width"}, 0.3, 0.02, 20),
           Observation("stacking.angle", {"preset": "quick", "n_particles": 40}, 40.0, 0.5, 20),
           Observation("stacking.height", {"preset": "quick", "n_particles": 40}, 40.0, 1, 20),
           Observation("stacking.base_diameter", {"preset": "quick", "n_particles": 40}, 150.0,
                       10.0, 20)]
    model = BenchModel(parameters=dict(STUDY_MEASURED))
    reps = {"drop.restitution": 4, "roll.tan_tilt": 1, "stacking.angle": 2}
    one = evaluate(model, obs, DiagnosisSettings(replicates=reps, jobs=1), seed=5)
    two = evaluate(model, obs, DiagnosisSettings(replicates=reps, jobs=2), seed=5)
    assert one == two
    # the stacking seeds are those of one call over both replicates; the height comes from
    # the angle's runs (as many), and the angle reads the same with the height observed or not
    from engine.scenes.bench import seeded, stacking_observable
    r = stacking_observable(model, n=2, seed=seeded(5, obs[2].key), preset="quick",
                            n_particles=40)
    h = stacking_observable(model, n=2, seed=seeded(5, obs[2].key), preset="quick",
                            n_particles=40, observable="stacking.height")
    assert one[obs[2].key][0] == r.mean and one[obs[3].key][0] == h.mean
    assert h.unit == "mm" and 10.0 < h.mean < 150.0  # a heap of 40 nuts: one to several layers
    d = stacking_observable(model, n=2, seed=seeded(5, obs[2].key), preset="quick",
                            n_particles=40, observable="stacking.base_diameter")
    assert one[obs[4].key][0] == d.mean and 80.0 < d.mean < 500.0  # wider than the 80 mm tube
    # the mean pile profile of the two runs comes back beside them, the same from one process
    # or two: highest near the axis, the plate beyond the toe
    p1, p2 = {}, {}
    evaluate(model, obs, DiagnosisSettings(replicates=reps, jobs=1), seed=5, profiles=p1)
    evaluate(model, obs, DiagnosisSettings(replicates=reps, jobs=2), seed=5, profiles=p2)
    prof = p1[obs[2].key]
    assert p1 == p2 and prof["n"] == 2 and set(p1) == {obs[2].key}
    assert max(prof["h_mm"]) > 10.0 and prof["h_mm"][-1] < 0.5 * max(prof["h_mm"])
    assert np.allclose(np.diff(prof["r_mm"]), 2.5)
    alone = evaluate(model, obs[:3], DiagnosisSettings(replicates=reps, jobs=1), seed=5)
    assert alone[obs[2].key] == one[obs[2].key]


def test_the_study_request_holds_out_the_lab_angle_on_the_preset_asked_for():
    from engine.gap.report import study_request

    assert len(study_request()["observations"]) == 6
    paper = study_request(True)["observations"][-1]
    quick = study_request("quick")["observations"][-1]
    for o in (paper, quick):
        assert (o["observable"], o["mean"], o["role"]) == ("stacking.angle", 39.59, "held_out")
    assert (paper["conditions"]["preset"], quick["conditions"]["preset"]) == ("paper", "quick")


def test_kernel_rattling_keeps_the_nuts_mass_and_takes_energy_from_the_drop():
    """A kernel in a 1 mm gap (the effect at twice its reference): shell + kernel weigh what
    the nut weighs, the kernel stays in its cavity, and the rebound loses energy to the rattle:
    the drop test's restitution falls well beyond its replicate noise."""
    from engine.scenes.bench import _add_nut, _simulation, drop_test

    base = BenchModel(parameters=STUDY_MEASURED)
    model = EFFECTS["kernel"].apply(base, 1.0)
    tpl = model.template()
    sim = _simulation(model, float(tpl.sphere_radius.min()))
    body = _add_nut(sim, model, tpl, (0.0, 0.0, 0.05), (1.0, 0.0, 0.0, 0.0))
    nut_mass = STUDY_MEASURED["nut.density"] * tpl.volume
    assert sim.b_mass[: sim.nb].sum() == pytest.approx(nut_mass, rel=1e-12)
    assert sim.nb == body + 2 and sim.b_hidden[body + 1] == 1
    plain = drop_test(base, "steel", n=12, seed=1)
    rattled = drop_test(model, "steel", n=12, seed=1)
    se = np.hypot(np.std(plain.values), np.std(rattled.values)) / np.sqrt(12)
    assert np.mean(plain.values) - np.mean(rattled.values) > 3 * se


def stand_in_evaluate(angle, angle_sd, drop_ratio=lambda o: 0.8, drop_sd=0.003,
                      chaotic: list | None = None):
    """A stand-in for ``engine.gap.diagnose.evaluate`` with known answers: the stacking angle
    reads ``angle(model)`` deg (sd ``angle_sd``), a drop ``drop_ratio(observation)`` of the
    model's nut-steel restitution (sd ``drop_sd``). With ``chaotic`` (a list) the angle's piles
    are chaotic instead: each call draws its runs afresh, N(``angle(model)``, ``angle_sd``)
    per run, whatever model and seed (piles share no realisation), returns their mean and own
    standard error, feeds them to ``noise`` as ``evaluate`` does, and appends (fed to a pool,
    runs) to ``chaotic``."""
    rng = np.random.default_rng(11)

    def evaluate(model, observations, settings, seed, only=None, profiles=None, noise=None):
        e = model.resolved_parameters()["nut-steel.restitution"]
        out = {}
        for o in observations:
            if only is not None and o.observable not in only:
                continue
            if o.observable == "stacking.angle" and chaotic is not None:
                runs = angle(model) + angle_sd * rng.standard_normal(
                    settings.replicates["stacking.angle"])
                out[o.key] = (float(runs.mean()), float(runs.std(ddof=1) / np.sqrt(runs.size)))
                chaotic.append((noise is not None, runs))
                if noise is not None:
                    noise.add(o.key, runs)
            elif o.observable == "stacking.angle":
                out[o.key] = (angle(model), angle_sd)
                if profiles is not None:  # a cone at that angle, 100 mm to its toe
                    r = np.linspace(0.0, 100.0, 41)
                    profiles[o.key] = {"r_mm": list(r), "n": 1, "h_mm": list(
                        (100.0 - r) * np.tan(np.radians(angle(model))))}
            else:
                out[o.key] = (drop_ratio(o) * e, drop_sd)
        return out

    return evaluate


def _faster_lift(m) -> float:
    """The stacking scene's added lift speed (m/s) of a model: the lift_speed effect's."""
    return float(dict(m.stacking.get("added", {}) or {}).get("lift_speed", 0))


def _curved_lift_angle(m) -> float:
    """A stand-in angle: 40 deg + 100 deg/(m/s)^2 x (faster lift)^2, so the linear fit from
    the signature at 0.05 m/s overshoots a lab's 44 (true: 0.2 m/s) and a refinement must
    bring it back."""
    return 40.0 + 100.0 * _faster_lift(m) ** 2


def _diagnose_lift(lab_angle: float, progress=None):
    """The lab's drop as the model makes it and its angle ``lab_angle``, diagnosed against
    the lift_speed effect alone, on whatever ``evaluate`` the test put in place."""
    import engine.gap.diagnose as dg

    e = STUDY_MEASURED["nut-steel.restitution"]
    obs = [Observation("drop.restitution", {"plate": "steel"}, 0.8 * e, 0.022, 20),
           Observation("stacking.angle", {"preset": "quick"}, lab_angle, 0.535, 20)]
    return obs, dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)),
                            DiagnosisSettings(effects=["lift_speed"], mc_draws=20),
                            progress=progress)


def test_a_switch_is_verified_on_whatever_fraction_the_fit_took(monkeypatch):
    """The held-out angle shows 0.4 of the lever's signature: the fit's fraction is 0.4, and
    the verification must still simulate the lever on (it used to round 0.4 to off, which
    made the "verified" model the baseline). The simulator is a stand-in with known answers:
    the drops return 0.8 and 0.85 of the nut-steel restitution, the angle reads 40 deg, or
    30 with the element lever."""
    import engine.gap.diagnose as dg

    monkeypatch.setattr(dg, "evaluate", stand_in_evaluate(
        lambda m: 30.0 if m.model.get("rolling_lever") == "element" else 40.0, angle_sd=0.5,
        drop_ratio=lambda o: 0.85 if "height_m" in o.conditions else 0.8))
    e = STUDY_MEASURED["nut-steel.restitution"]
    obs = [Observation("drop.restitution", {"plate": "steel"}, 0.8 * e, 0.022, 20),
           Observation("drop.restitution", {"plate": "steel", "height_m": 0.05}, 0.85 * e,
                       0.022, 20),
           Observation("stacking.angle", {"preset": "quick"}, 36.0, 0.535, 20)]
    report = dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)),
                         DiagnosisSettings(effects=["lever"], mc_draws=20))
    (lever,) = report["which"]["candidates"]
    assert lever["magnitude"] == pytest.approx(0.4, abs=0.02)
    assert lever["verified"]["simulated"]["stacking.angle[preset=quick]"] == 30.0


def test_an_effect_seen_by_one_held_out_observable_alone_is_verified_by_its_evidence(
        monkeypatch):
    """Leave-one-out is blind to an effect whose signature lies in one held-out observable
    alone (here the angle; the second held-out drop sees no effect): with it left out nothing
    fits the magnitude, so all three stand-in effects tie and the two verified by
    leave-one-out are the first two listed. The third is the one that
    explains the angle (40 -> 36 deg); it has the best evidence and must be simulated too.
    The simulator is a stand-in with known answers (drops return 0.8 of the restitution)."""
    import engine.gap.diagnose as dg

    shift = {"wrong_a": +2.0, "wrong_b": +1.0, "right_c": -4.0}
    # the stand-in effects set size_sd to their magnitude
    monkeypatch.setattr(dg, "evaluate", stand_in_evaluate(
        lambda m: 40.0 + shift.get(m.template_name, 0.0) * m.size_sd, angle_sd=0.1))
    for name in shift:
        register_effect(Effect(name, "stand-in", "-", 1.0, (0.0, 2.0),
                               lambda m, a, name=name: m.updated(template_name=name,
                                                                 size_sd=a)),
                        replace=True)
    try:
        e = STUDY_MEASURED["nut-steel.restitution"]
        obs = [Observation("drop.restitution", {"plate": "steel"}, 0.8 * e, 0.022, 20),
               Observation("drop.restitution", {"plate": "steel", "height_m": 0.05}, 0.8 * e,
                           0.022, 20, role="held_out"),
               Observation("stacking.angle", {"preset": "quick"}, 36.0, 0.535, 20)]
        seen: list[tuple[str, float]] = []
        report = dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)),
                             DiagnosisSettings(effects=list(shift), mc_draws=20, n_verify=1),
                             progress=lambda what, f: seen.append((what, f)))
    finally:
        for name in shift:
            EFFECTS.pop(name)
    cands = {c["effect"]: c for c in report["which"]["candidates"]}
    assert all(c["identifiable"] for c in cands.values())
    assert len({round(c["loo_rms"], 9) for c in cands.values()}) == 1
    assert max(cands, key=lambda n: cands[n]["evidence_bic"]) == "right_c"
    assert cands["right_c"]["magnitude"] == pytest.approx(1.0, abs=0.05)
    assert "verified" in cands["right_c"]
    assert cands["right_c"]["verified"]["simulated"]["stacking.angle[preset=quick]"] == \
        pytest.approx(36.0, abs=0.2)
    # the progress count is exact: it rises at every step and reaches 1 at the report only
    # (it used to budget for evidence candidates already verified, and so ended below 1)
    fractions = [f for _, f in seen]
    assert all(b > a for a, b in zip(fractions[:-1], fractions[1:], strict=True))
    assert seen[-1] == ("report", 1.0) and max(fractions[:-1]) < 1.0


def test_a_model_without_an_unmodelled_effect_reads_a_held_out_chi_square_of_its_dof(
        monkeypatch):
    """The held-out prediction is made at parameters re-calibrated on noisy lab data, so it
    carries that noise too: a drop held out beside the drop that calibrates e differs from the
    prediction by both lab errors, variance 2 se^2. Over 2000 synthetic labs with no effect
    (a noiseless stand-in simulator: drops return 0.8 of e), the baseline's held-out
    chi-square (1 dof) must average 1 within 0.1 (its standard error is 0.032); with the lab
    noise alone in the denominator it averages 2."""
    import engine.gap.diagnose as dg

    monkeypatch.setattr(dg, "evaluate", stand_in_evaluate(None, None, drop_sd=1e-9))
    rng = np.random.default_rng(7)
    e_true, sd, n = 0.9 * STUDY_MEASURED["nut-steel.restitution"], 0.022, 20
    chi2 = []
    for _ in range(2000):
        y = 0.8 * e_true + rng.normal(scale=sd / np.sqrt(n), size=2)
        obs = [Observation("drop.restitution", {"plate": "steel"}, y[0], sd, n),
               Observation("drop.restitution", {"plate": "steel", "height_m": 0.05}, y[1], sd,
                           n, role="held_out")]
        report = dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)),
                             DiagnosisSettings(effects=[], mc_draws=2, ridge=0.0))
        chi2.append(report["which"]["baseline_held_out_chi2"])
    assert np.mean(chi2) == pytest.approx(1.0, abs=0.1)


def test_a_switch_under_the_noise_is_never_verified_nor_named(monkeypatch):
    """A switch's reference magnitude is all of it: if its signature is under the noise when
    on, no magnitude makes it identifiable, and a noisy simulation of it must not be named
    for landing near the lab. Stand-in: the angle reads 40 deg (sd 0.5), the lab 30 (a gap at
    p ~ 0); the flush fill reads 39.8 with sd 6, so verified it would 'explain' the gap by
    its own scatter (z -1.6 against -18); the lever (30 deg) is left out of the request."""
    import engine.gap.diagnose as dg

    def flush(m):
        return (m.stacking.get("overrides") or {}).get("fill_protocol") == "flush"

    def evaluate(model, observations, settings, seed, only=None, profiles=None, noise=None):
        e = model.resolved_parameters()["nut-steel.restitution"]
        return {o.key: ((39.8, 6.0) if flush(model) else (40.0, 0.5))
                if o.observable == "stacking.angle" else (0.8 * e, 0.003)
                for o in observations if only is None or o.observable in only}

    monkeypatch.setattr(dg, "evaluate", evaluate)
    e = STUDY_MEASURED["nut-steel.restitution"]
    obs = [Observation("drop.restitution", {"plate": "steel"}, 0.8 * e, 0.022, 20),
           Observation("stacking.angle", {"preset": "quick"}, 30.0, 0.535, 20)]
    report = dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)),
                         DiagnosisSettings(effects=["fill_protocol"], mc_draws=20))
    assert report["which"]["baseline_p"] < 1e-6
    (fill,) = report["which"]["candidates"]
    assert fill["reaches_held_out"] and not fill["identifiable"]
    assert "verified" not in fill
    assert report["which"]["best"] is None


def test_a_baseline_consistent_with_noise_simulates_no_candidate(monkeypatch):
    """The verdict names an effect only where the baseline's held-out chi-square has p below
    ``name_p`` (0.01): above it no candidate could be named, so none is simulated. Stand-in
    simulator: the angle reads 40 deg, the lab 40.1 (z about 0.1), the lever would move it to
    30; the lever's signature is taken (one evaluation) but it is never verified."""
    import engine.gap.diagnose as dg

    inner = stand_in_evaluate(
        lambda m: 30.0 if m.model.get("rolling_lever") == "element" else 40.0, angle_sd=0.5)
    calls = []
    monkeypatch.setattr(dg, "evaluate", lambda *a, **k: calls.append(1) or inner(*a, **k))
    e = STUDY_MEASURED["nut-steel.restitution"]
    obs = [Observation("drop.restitution", {"plate": "steel"}, 0.8 * e, 0.022, 20),
           Observation("stacking.angle", {"preset": "quick"}, 40.1, 0.535, 20)]
    report = dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)),
                         DiagnosisSettings(effects=["lever"], mc_draws=20))
    assert report["which"]["baseline_p"] > 0.5
    assert report["which"]["verdict"].startswith("no unmodelled effect detected")
    (lever,) = report["which"]["candidates"]
    assert lever["identifiable"] and "verified" not in lever
    # as given, one sensitivity (e nut-steel), the re-calibrated baseline and its piles
    # again with fresh seeds, the signature
    assert len(calls) == 5


@pytest.mark.parametrize(("type_c_angle", "told_apart"), [(30.0, False), (22.0, True)])
def test_two_effects_that_explain_the_gap_alike_are_reported_as_not_told_apart(
        monkeypatch, tmp_path, type_c_angle, told_apart):
    """A nut stood on its end reads the lever and type C alike (docs/gap.md): where two
    candidates explain the gap within the bar one must clear to be named over the baseline
    (chi2 9), the verdict names the better and says the observations do not tell it from the
    other. Stand-in simulator: the angle reads 40 deg, 30 with the element lever, and
    ``type_c_angle`` with type C; the lab reads 30 (sd 0.5 on each side)."""
    import engine.gap.diagnose as dg

    def angle(m):
        if m.model.get("rolling") == "epsd":
            return type_c_angle
        return 30.0 if m.model.get("rolling_lever") == "element" else 40.0

    monkeypatch.setattr(dg, "evaluate", stand_in_evaluate(angle, angle_sd=0.5))
    e = STUDY_MEASURED["nut-steel.restitution"]
    obs = [Observation("drop.restitution", {"plate": "steel"}, 0.8 * e, 0.022, 20),
           Observation("stacking.angle", {"preset": "quick"}, 30.0, 0.535, 20)]
    report = dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)),
                         DiagnosisSettings(effects=["lever", "rolling_form"], mc_draws=20))
    assert report["which"]["best"] == "lever"
    # the report's plots: residuals, parameter gap, and the pile profiles overlaid (as given,
    # re-calibrated, with the lever: the stand-in's 40 deg cone and its 30 deg one)
    from engine.gap.report import plot_report
    files = plot_report(report, tmp_path)
    assert set(files) == {"residuals", "parameter_gap", "pile_profiles"}
    assert all((tmp_path / f).stat().st_size > 1000 for f in map(str, files.values()))
    lever = next(c for c in report["which"]["candidates"] if c["effect"] == "lever")
    key = "stacking.angle[preset=quick]"
    assert lever["verified"]["pile_profiles"][key]["h_mm"][0] == pytest.approx(
        100.0 * np.tan(np.radians(30.0)))
    assert report["where"]["pile_profiles"]["recalibrated"][key]["h_mm"][0] == pytest.approx(
        100.0 * np.tan(np.radians(40.0)))
    if told_apart:
        assert report["which"]["not_told_apart"] == []
        assert "not told apart" not in report["which"]["verdict"]
    else:
        assert report["which"]["not_told_apart"] == ["rolling_form"]
        assert "not told apart from rolling_form" in report["which"]["verdict"]


@pytest.mark.parametrize("lab_angle, at_bound", [(44.0, False), (49.0, True)])
def test_a_magnitude_fitted_at_the_top_of_its_range_is_reported_as_a_lower_limit(
        monkeypatch, lab_angle, at_bound):
    """Stand-in simulator: the angle reads 40 deg plus 10 deg per m/s the lift is faster; the
    lift_speed effect's range ends at +0.5 m/s. A lab angle of 44 is fitted inside it (0.4),
    one of 49 at its top, and the verdict must then say the effect is at least that large."""
    import engine.gap.diagnose as dg

    def angle(m):
        return 40.0 + 10.0 * _faster_lift(m)

    monkeypatch.setattr(dg, "evaluate", stand_in_evaluate(angle, angle_sd=0.2))
    obs, report = _diagnose_lift(lab_angle)
    which = report["which"]
    assert which["best"] == "lift_speed" and which["magnitude_at_bound"] is at_bound
    if at_bound:
        assert which["magnitude"] == pytest.approx(0.5)
        assert "the top of its range" in which["verdict"]
    else:
        assert which["magnitude"] == pytest.approx(0.4, abs=0.02)
        assert "range" not in which["verdict"]


def test_the_edge_table_of_observables_matches_the_scenes():
    """engine.gap.observables is pure Python (the service checks a request with it before
    loading the engine), so it repeats what the scenes take: the ways a nut can be laid for
    the roll test and the stacking observables. They must agree."""
    from engine.gap.observables import BENCH_OBSERVABLES, OBSERVABLES
    from engine.scenes.bench import BENCH_TESTS, ROLL_LAID, STACKING_MEASURES

    assert OBSERVABLES["roll.tan_tilt"].condition("laid").choices == ROLL_LAID
    assert set(OBSERVABLES) == set(BENCH_TESTS) | set(STACKING_MEASURES)
    assert set(BENCH_OBSERVABLES) == set(BENCH_TESTS)
    for name, (_, _, unit) in STACKING_MEASURES.items():
        assert OBSERVABLES[name].unit == unit


def test_an_effect_the_fit_turned_off_is_not_simulated_again(monkeypatch):
    """A continuous effect fitted at magnitude 0, re-calibrated as the baseline was, is the
    re-calibrated baseline: its verification reads the baseline's simulation instead of
    running it again. Stand-in: the angle reads 40 deg plus 10 per m/s of faster lift; the
    lab reads 30, which no faster lift brings nearer."""
    import engine.gap.diagnose as dg

    def angle(m):
        return 40.0 + 10.0 * _faster_lift(m)

    inner = stand_in_evaluate(angle, angle_sd=0.2)
    models = []
    monkeypatch.setattr(dg, "evaluate", lambda m, *a, **k: models.append(m) or inner(m, *a, **k))
    obs, report = _diagnose_lift(30.0)
    (lift,) = report["which"]["candidates"]
    assert lift["magnitude"] == 0.0 and report["which"]["best"] is None
    # 10 deg per m/s against some 0.3 deg of noise: a lift within its range would show
    assert report["which"]["blind_to"] == []
    baseline_rms = report["how_far"]["held_out_rms_before"]
    assert lift["verified"]["held_out_rms"] == baseline_rms
    # as given, one sensitivity (e nut-steel), the re-calibrated baseline and its piles
    # again, the signature: nothing more (the lift at 0 is not simulated again)
    assert len(models) == 5
    assert sum(m.stacking.get("added") is None for m in models) == 4


def test_a_refinement_retakes_no_stacking_sensitivity_to_the_parameters(monkeypatch):
    """A refinement round re-takes the sensitivities at the candidate's own point: to its
    magnitude on every observation, and to each parameter on the bench tests alone (the
    stacking rows keep the global ones, a seed-noise-dominated difference on real piles).
    Stand-in: the angle reads 40 deg + 100 deg/(m/s)^2 x (faster lift)^2, so the linear fit
    from the signature at 0.05 m/s overshoots the lab's 44 (true: 0.2 m/s) and the
    refinement must bring it back."""
    import engine.gap.diagnose as dg

    angle = _curved_lift_angle

    inner = stand_in_evaluate(angle, angle_sd=0.2)
    calls = []
    monkeypatch.setattr(dg, "evaluate",
                        lambda m, obs, s, seed, only=None, profiles=None, noise=None:
                        calls.append(only) or inner(m, obs, s, seed, only=only, profiles=profiles))
    steps = []
    obs, report = _diagnose_lift(44.0, progress=lambda what, f: steps.append(what))
    (lift,) = report["which"]["candidates"]
    assert lift["refined_from"], "the stand-in's curvature must call for a refinement"
    assert lift["magnitude"] == pytest.approx(0.2, abs=0.03)
    # one parameter (e nut-steel): per round one sensitivity to it, on the drop alone
    rounds = steps.count("sensitivities with lift_speed")
    assert rounds >= len(lift["refined_from"])
    assert calls.count({"drop.restitution"}) == rounds
    # the report counts the rounds it tried and the steps it took, and times the stages
    assert lift["refinement"]["rounds"] == rounds
    assert lift["refinement"]["accepted"] == len(lift["refined_from"])
    assert set(report["stage_s"]) == {"where", "signatures", "verification", "refinement"}
    assert sum(report["stage_s"].values()) <= report["wall_s"]


def test_a_kept_refinement_steps_piles_are_read_afresh(monkeypatch):
    """A refinement step is kept because its evaluation read a lower held-out error; on
    chaotic piles that choice favours a realisation near the lab by chance. So a kept step's
    stacking rows are simulated again from fresh seeds, and the candidate's record reads
    those runs alone, while its bench rows stay the kept evaluation's. Stand-in as in the
    refinement test above (the angle 40 deg + 100 deg/(m/s)^2 x (faster lift)^2), its piles
    chaotic (0.2 deg a run)."""
    import engine.gap.diagnose as dg

    angle = _curved_lift_angle

    fed: list = []
    inner = stand_in_evaluate(angle, angle_sd=0.2, chaotic=fed)
    calls = []

    def spy(m, obs, s, seed, only=None, profiles=None, noise=None):
        out = inner(m, obs, s, seed, only=only, profiles=profiles, noise=noise)
        calls.append((only, out))
        return out

    monkeypatch.setattr(dg, "evaluate", spy)
    obs, report = _diagnose_lift(44.0)
    (lift,) = report["which"]["candidates"]
    assert lift["refined_from"], "the stand-in's curvature must call for a refinement"
    key = obs[1].key
    # the last evaluation is the kept step's piles afresh, and the record reads them alone
    only, fresh = calls[-1]
    assert only == {"stacking.angle"}
    assert lift["verified"]["simulated"][key] == fresh[key][0]
    kept = [out for only, out in calls if only is None][-1]
    assert kept[key][0] != fresh[key][0]
    assert lift["verified"]["simulated"][obs[0].key] == kept[obs[0].key][0]


def test_none_detected_names_the_effects_the_observations_cannot_show(monkeypatch):
    """An effect that moves no held-out observable anywhere in its range (stand-in: the angle
    reads 40 deg whatever the lift) cannot be told from the baseline by any diagnosis; the
    verdict "none detected" says so by name rather than implying it was ruled out."""
    import engine.gap.diagnose as dg

    monkeypatch.setattr(dg, "evaluate", stand_in_evaluate(lambda m: 40.0, angle_sd=0.2))
    e = STUDY_MEASURED["nut-steel.restitution"]
    obs = [Observation("drop.restitution", {"plate": "steel"}, 0.8 * e, 0.022, 20),
           Observation("stacking.angle", {"preset": "quick"}, 40.1, 0.535, 20)]
    report = dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)),
                         DiagnosisSettings(effects=["lift_speed", "lever"], mc_draws=20))
    which = report["which"]
    assert which["best"] is None and which["blind_to"] == ["lever", "lift_speed"]
    assert "cannot show lever, lift_speed" in which["verdict"]


def test_the_gate_counts_the_shared_calibration_error_once(monkeypatch):
    """Held-out rows that read the same re-calibrated parameter share its error: three drops
    from other heights move together with the calibration drop's lab noise. Stand-in: every
    drop reads 0.8 of e nut-steel with no seed noise, the calibration drop is known to a third
    of the held-out ones' precision, and the lab's means scatter by their stated noise about
    the truth. Over 300 labs the gate's chi-square (the covariance taken whole) exceeds its
    5 % point in 5 +- 3.2 % of them (2.5 binomial sigma; 6.0 % here); with the rows counted as
    independent the common part enters three times and the rate is 9.7 %."""
    import engine.gap.diagnose as dg

    monkeypatch.setattr(dg, "evaluate", stand_in_evaluate(lambda m: 40.0, angle_sd=0.2,
                                                          drop_sd=0.0))
    e = STUDY_MEASURED["nut-steel.restitution"]
    rng = np.random.default_rng(11)
    sd, n = 0.022, 20
    conds = [{"plate": "steel"}] + [{"plate": "steel", "height_m": h} for h in (0.05, 0.1, 0.15)]
    settings = DiagnosisSettings(effects=["lift_speed"], mc_draws=5,
                                 calibrate=("drop.restitution[plate=steel]",))
    hits = 0
    for _ in range(300):
        obs = [Observation("drop.restitution", c, 0.8 * e + rng.normal(0, s / n ** 0.5), s, n)
               for c, s in zip(conds, (3 * sd, sd, sd, sd), strict=True)]
        report = dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)), settings)
        hits += report["which"]["baseline_p"] < 0.05
    assert abs(hits / 300 - 0.05) <= 0.032


def _slope_effect(name: str = "slope") -> None:
    """A stand-in effect that sets size_sd to its magnitude (the stand-in simulators below
    read it as a shift of the drops from other heights, none of the 200 mm one)."""
    register_effect(Effect(name, "stand-in", "-", 1.0, (0.0, 10.0),
                           lambda m, a: m.updated(size_sd=a)), replace=True)


def _drops_with_slope(slope_per_m: float, drop_sd: float = 0.0):
    """Stand-in simulator: a drop from h reads (0.8 + size_sd x slope x (0.2 - h)) of e
    nut-steel, so the 200 mm drop never sees the stand-in effect and the others do, more
    the lower they start."""

    def evaluate(model, observations, settings, seed, only=None, profiles=None, noise=None):
        e = model.resolved_parameters()["nut-steel.restitution"]
        return {o.key: ((0.8 + model.size_sd * slope_per_m
                         * (0.2 - float(o.conditions.get("height_m", 0.2)))) * e, drop_sd)
                for o in observations if only is None or o.observable in only}

    return evaluate


def test_a_candidates_predicted_gain_with_no_effect_is_half_a_one_dof_chi_square(
        monkeypatch):
    """The gate's second arm reads the held-out chi-square drop a candidate's fit predicts.
    With no effect in the lab and the residuals' covariance right, that drop is a one-dof
    chi-square when the magnitude may take either sign, and half of one here (it cannot go
    negative): over 300 no-effect labs it exceeds 2.71 (the one-dof 90 % point) in 5 % of
    them, +- 3.2 % (2.5 binomial sigma). Stand-in: four drops, the 200 mm one calibrating e
    to a third of the others' precision, a stand-in effect shifting the others."""
    import engine.gap.diagnose as dg

    monkeypatch.setattr(dg, "evaluate", _drops_with_slope(1.0))
    _slope_effect()
    try:
        e = STUDY_MEASURED["nut-steel.restitution"]
        rng = np.random.default_rng(12)
        sd, n = 0.022, 20
        conds = [{"plate": "steel"}] + [{"plate": "steel", "height_m": h}
                                        for h in (0.05, 0.1, 0.15)]
        settings = DiagnosisSettings(effects=["slope"], mc_draws=5,
                                     calibrate=("drop.restitution[plate=steel]",))
        gains = []
        for _ in range(300):
            obs = [Observation("drop.restitution", c, 0.8 * e + rng.normal(0, s / n ** 0.5),
                               s, n) for c, s in zip(conds, (3 * sd, sd, sd, sd), strict=True)]
            report = dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)), settings)
            gains.append(report["which"]["candidates"][0]["predicted_gain"])
    finally:
        EFFECTS.pop("slope")
    gains = np.array(gains)
    assert gains.min() >= -1e-9
    assert abs(np.mean(gains > 2.71) - 0.05) <= 0.032


def test_a_gap_along_one_candidates_signature_is_looked_into_under_the_omnibus_bar(
        monkeypatch):
    """Eight held-out drops, one of which (from 50 mm) the lab reads low by what puts the
    baseline's held-out chi-square at 11.6: with eight dof its p is about 0.17, above the 0.01
    bar, but the one candidate whose signature lies along that drop predicts a chi-square
    drop of all of it, above the naming bar of 9, so it is simulated and named. The same lab
    without that candidate in the request is not looked into."""
    import engine.gap.diagnose as dg

    def evaluate(model, observations, settings, seed, only=None, profiles=None, noise=None):
        e = model.resolved_parameters()["nut-steel.restitution"]
        return {o.key: ((0.8 - 0.01 * model.size_sd * (o.conditions.get("height_m") == 0.05))
                        * e, 0.0)
                for o in observations if only is None or o.observable in only}

    monkeypatch.setattr(dg, "evaluate", evaluate)
    _slope_effect("low_drop")
    e = STUDY_MEASURED["nut-steel.restitution"]
    heights = (0.05, 0.08, 0.11, 0.14, 0.17, 0.25, 0.3, 0.35)
    settings = DiagnosisSettings(effects=["low_drop"], mc_draws=20, ridge=0.0,
                                 calibrate=("drop.restitution[plate=steel]",))

    def lab(low: float) -> list[Observation]:
        return [Observation("drop.restitution", {"plate": "steel"}, 0.8 * e, 0.022, 20)] + [
            Observation("drop.restitution", {"plate": "steel", "height_m": h},
                        0.8 * e - (low if h == 0.05 else 0.0), 0.022, 20) for h in heights]

    model = BenchModel(parameters=dict(STUDY_MEASURED))
    try:
        # the chi-square is quadratic in the 50 mm drop's shortfall: scale a probe's
        probe = dg.diagnose(lab(0.01), model, settings)["which"]
        low = 0.01 * np.sqrt(11.6 / probe["baseline_held_out_chi2_correlated"])
        report = dg.diagnose(lab(low), model, settings)
        without = dg.diagnose(lab(low), model,
                              DiagnosisSettings(**{**settings.__dict__, "effects": []}))
    finally:
        EFFECTS.pop("low_drop")
    which = report["which"]
    assert which["baseline_held_out_chi2_correlated"] == pytest.approx(11.6)
    assert 0.1 < which["baseline_p"] < 0.25
    assert which["best_predicted_gain"] == pytest.approx(11.6, rel=0.05)
    assert which["gated"] and which["best"] == "low_drop"
    assert not without["which"]["gated"] and without["which"]["best"] is None


def test_a_surrogates_miss_at_the_baseline_is_not_a_candidates_predicted_gain(monkeypatch):
    """The candidates' linear model starts from the simulated re-calibrated baseline, the one
    the gate reads. Stand-in: the 50 mm drop reads 0.8 e + 3 (e - e_given)^2, curved in the
    restitution, and the lab (no effect, no noise) holds the truth at e = 0.48 where the
    given point is 0.32. Re-calibration on the 200 mm drop lands on 0.48 and fits every drop
    exactly, but a line through the given point with the finite difference's slope misses the
    50 mm drop by about 10 of its lab standard errors. A stand-in effect that moves that drop
    alone must not read that miss as a predicted chi-square drop (anchored at the given
    point, until session 24, it did)."""
    import engine.gap.diagnose as dg

    e_g = STUDY_MEASURED["nut-steel.restitution"]

    def evaluate(model, observations, settings, seed, only=None, profiles=None, noise=None):
        e = model.resolved_parameters()["nut-steel.restitution"]
        low = {o.key: o.conditions.get("height_m") == 0.05 for o in observations}
        return {o.key: ((0.8 + 0.1 * model.size_sd * low[o.key]) * e
                        + 3.0 * (e - e_g) ** 2 * low[o.key], 0.0)
                for o in observations if only is None or o.observable in only}

    monkeypatch.setattr(dg, "evaluate", evaluate)
    _slope_effect("low_drop")
    e_true = 0.48
    obs = [Observation("drop.restitution", {"plate": "steel"}, 0.8 * e_true, 0.022, 20)] + [
        Observation("drop.restitution", {"plate": "steel", "height_m": h},
                    0.8 * e_true + 3.0 * (e_true - e_g) ** 2 * (h == 0.05), 0.022, 20)
        for h in (0.05, 0.1, 0.15)]
    settings = DiagnosisSettings(effects=["low_drop"], mc_draws=5, ridge=0.0,
                                 calibrate=("drop.restitution[plate=steel]",))
    try:
        report = dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)), settings)
    finally:
        EFFECTS.pop("low_drop")
    where = {o["key"]: o for o in report["where"]["observables"]}
    row = where["drop.restitution[height_m=0.05,plate=steel]"]
    lab_se = 0.022 / 20 ** 0.5
    # the line through the given point misses the re-calibrated drop by ~10 lab se
    assert abs(row["surrogate_error"]) > 8 * lab_se
    which = report["which"]
    assert which["baseline_held_out_chi2_correlated"] == pytest.approx(0.0, abs=1e-6)
    (cand,) = which["candidates"]
    # the linear model at magnitude 0 is the simulated baseline: its chi-square is the gate's
    assert cand["held_out_chi2"] + cand["predicted_gain"] == pytest.approx(
        which["baseline_held_out_chi2_correlated"], abs=1e-6)
    assert which["best_predicted_gain"] < 1e-6
    assert not which["gated"] and which["best"] is None


def _noisy_angle_case(j_se: float):
    """A calibration row reading a parameter p (sensitivity 1), a held-out bench row, and a
    held-out angle whose finite-difference sensitivity to p reads -300 +- ``j_se`` (seed
    noise: the angle does not depend on p). A stand-in effect shifts the calibration row by
    0.5 and the bench row by 1 per unit, so re-calibrating for it lowers p by 0.5 a, which the
    noisy sensitivity maps to +150 a on the angle. As in ``diagnose``, the linear model is
    anchored at the re-calibrated baseline, simulated at p = the calibration row's reading."""
    import engine.gap.diagnose as dg

    eff = Effect("stand_in", "stand-in", "unit", 0.03, (0.0, 0.2), lambda m, a: m)
    J = np.array([[1.0], [0.0], [-300.0]])
    args = dict(S=np.array([0.5, 1.0, 0.0]), S_se=np.zeros(3), se0=np.array([0.0, 0.0, 1.0]),
                lab_se=np.array([0.01, 0.01, 0.5]), C_par=np.zeros((2, 2)), J=J,
                w=1.0 / np.array([0.01, 0.01, 0.5]) ** 2, ridge=np.zeros(1),
                ic=np.array([0]), ih=np.array([1, 2]), params=["p"],
                settings=DiagnosisSettings(mc_draws=1))

    def fit(y, with_eiv=True, rng=None):
        delta0 = np.array([y[0]])  # the re-calibrated baseline's parameter change
        simulated = np.array([y[0], 0.0, 0.0])  # the baseline simulated there
        eiv = dg._Eiv(np.array([[0.0], [0.0], [j_se]]), np.zeros(3),
                      np.array([False, False, True]), delta0)
        return dg._fit_candidate(eff, y=y, s0=simulated - J @ delta0,
                                 rng=rng or np.random.default_rng(0),
                                 eiv=eiv if with_eiv else None, **args)

    return fit


def test_a_held_out_row_whose_sensitivity_is_seed_noise_does_not_hold_the_fit_to_it():
    """The lab: the effect at 0.03 with p lowered by 0.015 (calibration row unchanged, the
    bench row 3 lab se high, the angle unchanged). Read as exact, the angle's noisy
    sensitivity holds the magnitude at a third of it (seed 10's smoother: d angle / d e
    nut-steel -71 +- 75 deg per unit). With its seed error (320) in the covariance the
    magnitude is the weighted fit's fixed point, a = 0.03 / (1 + 150^2 sigma_b^2 / v(a))
    with v(a) = 1.25 + (160 a)^2, and the predicted gain is the likelihood ratio: the chi-square
    drop less the log-determinant's rise, both solved here independently."""
    from scipy.optimize import brentq

    fit = _noisy_angle_case(320.0)
    y = np.array([0.0, 0.03, 0.0])
    plain, eiv = fit(y, with_eiv=False), fit(y)
    assert plain["magnitude"] == pytest.approx(0.03 / 2.8, rel=1e-9)  # held to the noise
    sb2 = 0.01**2

    def v(a):
        return 1.25 + (160.0 * a) ** 2

    a_star = brentq(lambda a: a - 0.03 / (1.0 + 150.0**2 * sb2 / v(a)), 1e-6, 0.2)
    assert eiv["magnitude"] == pytest.approx(a_star, rel=1e-6)
    assert 0.85 * 0.03 < eiv["magnitude"] < 0.03
    gain = (9.0 + np.log(1.25)) - ((0.03 - a_star) ** 2 / sb2 + (150.0 * a_star) ** 2 / v(a_star)
                                   + np.log(v(a_star)))
    assert eiv["predicted_gain"] == pytest.approx(gain, rel=1e-6)
    assert eiv["predicted_gain"] > plain["predicted_gain"] + 1.5
    # a sensitivity without seed error is the plain fit
    exact = _noisy_angle_case(0.0)(y)
    assert exact["magnitude"] == pytest.approx(plain["magnitude"], rel=1e-12)
    assert exact["predicted_gain"] == pytest.approx(plain["predicted_gain"], rel=1e-9)


def test_the_noisy_rows_likelihood_ratio_with_no_effect_is_at_most_half_a_one_dof_chi_square():
    """With no effect the gain is a likelihood ratio with the magnitude bounded at 0: half a
    one-dof chi-square, or below it, since the variance it adds only costs. Over 400 no-effect
    labs (rows drawn with their noise) it exceeds 2.71 in at most 5 % of them + 2.7 %
    (2.5 binomial sigma). Where the reweighted fit's magnitude explains the lab worse than
    none (the log-determinant's rise above the chi-square's drop), the fit is none."""
    fit = _noisy_angle_case(320.0)
    rng = np.random.default_rng(3)
    sd = np.array([0.01, 0.01, np.sqrt(1.25)])
    gains = np.array([fit(rng.standard_normal(3) * sd, rng=rng)["predicted_gain"]
                      for _ in range(400)])
    assert gains.min() >= -1e-9
    assert np.mean(gains > 2.71) <= 0.05 + 0.027


def test_the_piles_seed_error_is_pooled_over_the_evaluations_and_the_baseline_run_twice(
        monkeypatch):
    """Every model's angle reads one per-run sd (4 deg, as the `quick` piles of seed 700's
    case 2 did), and each evaluation's 4 runs estimate it with 3 dof. The diagnosis reads the
    seed error of every stacking row from the runs pooled until the gate (as given, the
    sensitivity, the baseline twice, the signature: 5 evaluations, 15 dof), so the model as
    given carries sd / 2, and the baseline and a verified candidate, their runs twice over,
    sd / sqrt(8) at the mean of their 8 runs. 15 dof read the sd to about 18 %
    (1 / sqrt(30)); the stand-in's fixed draws read it within 2.2 of those sd. The angle's
    sensitivity to the restitution is seed noise alone, and its seed error joins the
    re-calibrated parameter's error on the row."""
    import engine.gap.diagnose as dg

    fed: list = []
    monkeypatch.setattr(dg, "evaluate", stand_in_evaluate(
        lambda m: 30.0 if m.model.get("rolling_lever") == "element" else 40.0, 4.0,
        chaotic=fed))
    e = STUDY_MEASURED["nut-steel.restitution"]
    obs = [Observation("drop.restitution", {"plate": "steel"}, 0.8 * e, 0.022, 20),
           Observation("stacking.angle", {"preset": "quick"}, 30.0, 0.535, 20)]
    report = dg.diagnose(obs, BenchModel(parameters=dict(STUDY_MEASURED)),
                         DiagnosisSettings(effects=["lever"], mc_draws=20,
                                           replicates={"drop.restitution": 4,
                                                       "stacking.angle": 4}))
    pooled = [runs for into_pool, runs in fed if into_pool]
    assert len(pooled) == 5 and not any(into_pool for into_pool, _ in fed[5:])
    sd = np.sqrt(sum(np.sum((r - r.mean()) ** 2) for r in pooled) / (5 * 3))
    assert abs(sd - 4.0) < 2.2 * 4.0 / np.sqrt(30)
    (angle,) = [o for o in report["where"]["observables"] if o["key"].startswith("stacking")]
    assert angle["sim_se_given"] == pytest.approx(sd / 2, rel=1e-12)
    assert angle["sim_se"] == pytest.approx(sd / np.sqrt(8), rel=1e-12)
    assert angle["simulated_recalibrated"] == pytest.approx(
        np.mean(np.concatenate(pooled[2:4])), rel=1e-12)
    # the re-calibrated restitution's error reaches the angle through a sensitivity known
    # only to its seed error (the stand-in's angle does not depend on it: J is noise alone)
    p = "nut-steel.restitution"
    (gap,) = report["where"]["parameter_gap"]
    j, j_se = angle["sensitivity"][p], angle["sensitivity_se"][p]
    assert j_se == pytest.approx(np.sqrt(2) * sd / 2 / abs(dg.FD_STEP["restitution"]))
    assert angle["parameter_se"] ** 2 == pytest.approx((j**2 + j_se**2) * gap["se"] ** 2)
    # the lever (30 deg against the lab's 30) is verified on piles of its own, twice over as
    # the baseline's: the mean of its 8 runs (the two evaluations after the gate, which
    # feed no pool), the pooled se over sqrt(8)
    (cand,) = report["which"]["candidates"]
    z, sim = cand["verified"]["z"][angle["key"]], cand["verified"]["simulated"][angle["key"]]
    after = [runs for into_pool, runs in fed[5:]]
    assert len(after) == 2
    assert sim == pytest.approx(np.mean(np.concatenate(after)), rel=1e-12)
    se_v = np.sqrt(((30.0 - sim) / z) ** 2 - angle["lab_se"] ** 2 - angle["parameter_se"] ** 2)
    assert se_v == pytest.approx(sd / np.sqrt(8), rel=1e-9)


def test_the_naming_bar_holds_a_no_effect_candidates_rate_where_its_piles_are_fresh():
    """A candidate with no effect, verified on piles of its own: the lab's angle y, the
    baseline's s_b and the candidate's s_c about one truth, the re-calibrated parameters'
    error shared by both models' predictions, lab variance L2, parameter P, seeds Vb (8 runs)
    and Vc (4 runs). The verified drop on the row is z_b^2 - z_c^2, and its fitted magnitude
    on the paired rows adds chi2 with 1 dof. Drawn 400 000 times: the bar for
    rho = (L2 + P) / sqrt((L2 + P + Vb)(L2 + P + Vc)) is passed at the rate chi2_1 passes 9,
    0.27 % (within 5 binomial sd), where the plain bar of 9 is passed far more often."""
    from scipy.stats import chi2

    from engine.gap.diagnose import _naming_bar

    rng = np.random.default_rng(5)
    n = 400_000
    # the angle and the width of seed 700's case 2: lab se 1.13 deg, 8.4 mm; per-run sd 4.0
    # deg, 18 mm; the parameters' error a tenth of the lab's variance
    L2, sd = np.array([1.13, 8.4]) ** 2, np.array([4.0, 18.0])
    P, Vb, Vc = 0.1 * L2, sd**2 / 8, sd**2 / 4
    y = rng.standard_normal((n, 2)) * np.sqrt(L2)
    par = rng.standard_normal((n, 2)) * np.sqrt(P)
    s_b = par + rng.standard_normal((n, 2)) * np.sqrt(Vb)
    s_c = par + rng.standard_normal((n, 2)) * np.sqrt(Vc)
    z_b, z_c = (y - s_b) / np.sqrt(L2 + P + Vb), (y - s_c) / np.sqrt(L2 + P + Vc)
    drop = rng.chisquare(1.0, n) + np.sum(z_b**2 - z_c**2, axis=1)
    rho = (L2 + P) / np.sqrt((L2 + P + Vb) * (L2 + P + Vc))
    bar = _naming_bar(9.0, rho)
    p = chi2.sf(9.0, 1)
    assert abs(np.mean(drop > bar) - p) < 5.0 * np.sqrt(p * (1 - p) / n)
    assert np.mean(drop > 9.0) > 3.0 * p
    # no unpaired row, or rows the two models share: the 1-dof bar
    assert _naming_bar(9.0, np.ones(0)) == 9.0 and _naming_bar(9.0, np.ones(2)) == 9.0

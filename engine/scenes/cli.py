"""``demcal simulate`` and ``demcal scene run``: the engine's sub-commands.

    demcal simulate [--preset paper|lab|quick] [--set NAME=VALUE ...] [--params FILE.json]
                    [--seed N] [--out DIR] [--model SLOT=VARIANT ...] [--setting NAME=VALUE ...]
    demcal scene run SCENE.json [--out FILE.json]
    demcal scene check SCENE.json

Bad input (unknown parameter, value out of range, unreadable file) is reported as one line on
stderr naming the field and its allowed range, with exit status 2 and no traceback. Progress goes
to stderr (rewritten in place on a terminal, a line per stage otherwise); results to stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from engine.params import ParameterError, file_error_reason, parse_assignment, validate_parameters
from engine.result import Progress
from engine.scenes.presets import PRESET_NAMES

EXIT_BAD_INPUT = 2


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``simulate`` and ``scene`` to the ``demcal`` dispatcher."""
    p = subparsers.add_parser(
        "simulate", help="run the stacking-angle (cylinder-lifting) test once",
        description="Run the stacking-angle test with the study's calibrated parameters unless "
                    "changed, print the angle and write result.json and pile_side.png to --out.",
    )
    p.add_argument("--preset", default="quick", metavar="|".join(PRESET_NAMES),
                   help="paper: the study's simulated test (500 nuts overflow the 80 x 150 mm "
                        "tube); lab: the tube filled flush; quick: 300 nuts (default)")
    p.add_argument("--set", dest="assignments", action="append", default=[],
                   metavar="NAME=VALUE",
                   help="a public parameter in SI units, e.g. nut-nut.static_friction=0.5 "
                        "(repeatable; overrides --params)")
    p.add_argument("--params", metavar="FILE.json",
                   help='a JSON object {"name": value} (or a result.json with "parameters")')
    p.add_argument("--seed", default="0", metavar="N", help="factory seed, integer >= 0")
    p.add_argument("--out", default="demcal-out", metavar="DIR",
                   help="output folder (default ./demcal-out/)")
    p.add_argument("--model", dest="model", action="append", default=[],
                   metavar="SLOT=VARIANT",
                   help="contact sub-model, e.g. rolling=relative (repeatable)")
    p.add_argument("--setting", dest="settings", action="append", default=[],
                   metavar="NAME=VALUE",
                   help="a preset setting, e.g. n_particles=60 (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_simulate)

    s = subparsers.add_parser("scene", help="custom scenes from JSON (bench tests)")
    ssub = s.add_subparsers(dest="scene_command", metavar="ACTION")
    r = ssub.add_parser("run", help="run a scene JSON, write the final state of every body",
                        description="Run a custom scene (docs/scene-json.md) and write its "
                                    "result JSON (final state of every body) to --out, or to "
                                    "stdout without --out.")
    r.add_argument("scene", metavar="SCENE.json")
    r.add_argument("--out", metavar="FILE.json", help="result file (default: stdout)")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.set_defaults(func=cmd_scene_run)
    c = ssub.add_parser("check", help="validate a scene JSON without running it")
    c.add_argument("scene", metavar="SCENE.json")
    c.set_defaults(func=cmd_scene_check)
    s.set_defaults(func=lambda args: _usage(s))


def _usage(parser: argparse.ArgumentParser) -> int:
    parser.print_help(sys.stderr)
    return EXIT_BAD_INPUT


def _fail(command: str, exc: ParameterError) -> int:
    print(f"demcal {command}: error: {exc.field}: {exc.message}", file=sys.stderr)
    return EXIT_BAD_INPUT


class ProgressLine:
    """Writes ``Progress`` reports to a stream: in place on a terminal, else a line per stage
    (and at most one every ``interval`` seconds)."""

    def __init__(self, stream: TextIO, unit: str = "nuts", interval: float = 10.0):
        self.stream = stream
        self.unit = unit
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.interval = interval
        self.last_stage: str | None = None
        self.last_line = -1e9

    def __call__(self, p: Progress) -> None:
        text = (f"[{p.stage_index + 1}/{p.n_stages} {p.stage:<8}] "
                f"t {p.sim_time_s:6.2f} of ~{p.sim_time_estimate_s:.2f} s  "
                f"{p.n_particles:5d} {self.unit}  "
                f"{p.sphere_steps_per_s / 1e6:6.2f} M sphere-steps/s")
        if self.tty:
            self.stream.write("\r" + text)
        else:
            now = time.monotonic()
            if p.stage == self.last_stage and now - self.last_line < self.interval:
                return
            self.last_line = now
            self.stream.write(text + "\n")
        self.last_stage = p.stage
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self.last_stage is not None:
            self.stream.write("\n")
            self.stream.flush()


def _pairs(items: list[str], field: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for text in items:
        name, sep, value = text.partition("=")
        if not sep or not name.strip():
            raise ParameterError(field, f"{text!r}: expected NAME=VALUE")
        out[name.strip()] = value.strip()
    return out


def _typed(text: str) -> int | float | str:
    """A command-line setting value as the number it spells, else the text itself."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _read_params(path: str) -> dict[str, Any]:
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ParameterError("--params", f"cannot read {path}: {file_error_reason(exc)}") from None
    except json.JSONDecodeError as exc:
        raise ParameterError("--params", f"{path} is not valid JSON: {exc.msg} at line "
                             f"{exc.lineno} column {exc.colno}") from None
    if isinstance(data, dict) and isinstance(data.get("parameters"), dict):
        data = data["parameters"]  # a result.json: rerun its parameter set
    if not isinstance(data, dict):
        raise ParameterError("--params", f'{path}: expected a JSON object {{"name": value}}')
    return data


def prepare_simulate(args: argparse.Namespace) -> dict[str, Any]:
    """Validate every input of ``simulate`` before anything runs; the keyword arguments of
    ``engine.api.run_stacking_angle``. Raises ParameterError."""
    from engine.dem.materials import ModelSpec
    from engine.scenes.presets import resolve_settings

    params: dict[str, Any] = {}
    if args.params:
        params.update(_read_params(args.params))
    params = validate_parameters(params, complete=False)
    for text in args.assignments:
        if "=" not in text:
            raise ParameterError("--set", f"{text!r}: expected NAME=VALUE, e.g. "
                                 "nut-nut.static_friction=0.5")
        name, value = parse_assignment(text)
        params[name] = value
    try:
        seed = int(args.seed)
    except ValueError:
        seed = -1
    if seed < 0:
        raise ParameterError("--seed", f"{args.seed!r}: allowed an integer >= 0")
    model = _pairs(args.model, "--model")
    ModelSpec.from_mapping(model)
    overrides = {k: _typed(v) for k, v in _pairs(args.settings, "--setting").items()}
    resolve_settings(args.preset, overrides)
    out_dir = Path(args.out)
    try:  # fail now, not after minutes of simulation
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".demcal-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ParameterError("--out", f"cannot write to {out_dir}: {exc.strerror or exc}") from None
    return {"parameters": params, "preset": args.preset, "seed": seed, "model": model,
            "overrides": overrides, "out_dir": out_dir}


def cmd_simulate(args: argparse.Namespace) -> int:
    from engine.api import run_stacking_angle

    try:
        kwargs = prepare_simulate(args)
    except ParameterError as exc:
        return _fail("simulate", exc)
    line = None if args.quiet else ProgressLine(sys.stderr)
    try:
        result = run_stacking_angle(progress=line, **kwargs)
    except ParameterError as exc:
        return _fail("simulate", exc)
    finally:
        if line is not None:
            line.close()
    r = result
    print(f"stacking angle (surface):    {r.surface.mean_deg:6.2f} +- {r.surface.sd_deg:.2f} deg"
          f" ({r.surface.n} sectors)")
    print(f"stacking angle (silhouette): {r.silhouette.mean_deg:6.2f} +- "
          f"{r.silhouette.sd_deg:.2f} deg ({r.silhouette.n} flanks)")
    print(f"atan(2H/D) bound:            {r.height_ratio_angle_deg:6.2f} deg")
    print(f"nuts: {r.n_generated} generated, {r.n_in_pile} in the pile, {r.n_spilled} spilled "
          f"during the fill, {r.n_removed} left the plate"
          + (f", {r.n_on_tube} lifted away on the tube's rim" if r.n_on_tube else ""))
    print(f"pile: height {r.pile_height_mm:.1f} mm, base radius {r.pile_base_radius_mm:.1f} mm")
    sim_time = sum(s.sim_time_s for s in r.stages)
    print(f"preset {r.preset}, seed {r.seed}: {sim_time:.2f} s simulated in {r.wall_s:.1f} s "
          f"wall, {r.steps} steps, {r.sphere_steps_per_s / 1e6:.2f} M sphere-steps/s")
    for key in ("result", "side_view"):
        if key in r.files:
            print(f"{key.replace('_', ' ')}: {r.files[key]}")
    return 0


def cmd_scene_run(args: argparse.Namespace) -> int:
    from engine.scenes.custom import load_scene, run_scene

    try:
        spec = load_scene(args.scene)
    except ParameterError as exc:
        return _fail("scene run", exc)
    line = None if args.quiet else ProgressLine(sys.stderr, unit="bodies")
    try:
        result = run_scene(spec, progress=line)
    except ParameterError as exc:
        return _fail("scene run", exc)
    finally:
        if line is not None:
            line.close()
    text = json.dumps(result.model_dump(mode="json"), indent=2)
    if args.out:
        out = Path(args.out)
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(text + "\n")
        except OSError as exc:
            return _fail("scene run", ParameterError("--out", f"cannot write {out}: "
                                                     f"{exc.strerror}"))
        print(f"{result.n_bodies} bodies, {result.steps} steps of {result.dt_s:.3g} s "
              f"({result.time_s:.4g} s simulated) in {result.wall_s:.2f} s wall; wrote {out}",
              file=sys.stderr)
    else:
        print(text)
    return 0


def cmd_scene_check(args: argparse.Namespace) -> int:
    from engine.scenes.custom import load_scene, resolve_time_step

    try:
        spec = load_scene(args.scene)
        dt, t_r = resolve_time_step(spec)
    except ParameterError as exc:
        return _fail("scene check", exc)
    print(f"{args.scene}: valid; {len(spec.bodies)} bodies, {len(spec.walls)} walls, dt "
          f"{dt:.4g} s ({dt / t_r:.3f} of the Rayleigh step {t_r:.4g} s), "
          f"{round(spec.duration / dt)} steps")
    return 0

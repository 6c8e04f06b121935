"""``demcal design`` and ``demcal analyse``: the statistics from the command line.

    demcal design box-behnken --factor nut-nut.static_friction=0.4:0.6 \\
        --factor nut-nut.rolling_friction=0.3:0.5 --factor nut-steel.restitution=0.40:0.52 \\
        --center 5 --seed 1 --out design.csv
    # ... run the 17 runs (here or in EDEM), fill the "angle" column ...
    demcal analyse design.csv --response angle --model quadratic --reduce backward \\
        --alpha 0.05 --target 39.59 --out report/

Factor levels are natural SI values (``nut.shear_modulus`` in Pa: ``=5e6:10e6``). Bad input
prints one line naming the field and exits with code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from engine.doe.designs import Design, make_design
from engine.doe.errors import DoeError
from engine.doe.factors import Factor
from engine.doe.jsonsafe import json_safe
from engine.params import BUILTIN_PARAMETER_SETS, ParameterError, parse_assignment

DESIGN_CHOICES = {
    "plackett-burman": "plackett-burman",
    "pb": "plackett-burman",
    "box-behnken": "box-behnken",
    "bbd": "box-behnken",
    "ccd": "central-composite",
    "central-composite": "central-composite",
    "full-factorial": "full-factorial",
    "fractional-factorial": "fractional-factorial",
    "latin-hypercube": "latin-hypercube",
    "lhs": "latin-hypercube",
}

# Default model by design kind: what the design is built to estimate.
_DEFAULT_MODEL = {
    "full-factorial": "2fi",
    "fractional-factorial": "linear",
    "plackett-burman": "linear",
}


def _one_line_error(prog: str):
    def error(message: str) -> NoReturn:
        print(f"{prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)

    return error


def register(subparsers: Any) -> None:
    """Add ``design`` and ``analyse`` to the ``demcal`` argparse sub-command set."""
    d = subparsers.add_parser(
        "design",
        help="write a design of experiments (run sheet CSV)",
        description="Write a design; factor levels in SI units. See engine/doe/cli.py.",
    )
    d.add_argument(
        "kind",
        metavar="KIND",
        help="|".join(k for k in DESIGN_CHOICES if "-" in k) + " (aliases pb, bbd, lhs)",
    )
    d.add_argument(
        "--factor",
        action="append",
        default=[],
        metavar="NAME=LOW:HIGH",
        help="a factor and its levels (repeat)",
    )
    d.add_argument("--center", metavar="N", help="centre points")
    d.add_argument("--seed", metavar="N", help="randomise the run order with this seed")
    d.add_argument("--runs", metavar="N", help="runs (Plackett-Burman 12/20/24, LHS)")
    d.add_argument("--replicates", metavar="N", default="1", help="copies of the design")
    d.add_argument("--variant", default="face", help="CCD: face, rotatable or inscribed")
    d.add_argument("--fraction", metavar="P", help="fractional factorial / CCD core 2^(k-p)")
    d.add_argument(
        "--generator",
        action="append",
        default=None,
        metavar="D=ABC",
        help="fractional factorial generator (repeat)",
    )
    d.add_argument("--levels", metavar="N", default="2", help="full factorial levels")
    d.add_argument(
        "--fixed",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="value of a parameter that is not a factor (repeat)",
    )
    d.add_argument(
        "--response",
        action="append",
        default=None,
        metavar="NAME",
        help="response column(s) to leave empty (default: angle)",
    )
    d.add_argument("--out", metavar="CSV", help="write the run sheet here (default: stdout)")
    d.add_argument("--json", metavar="PATH", help="also write the design record as JSON")
    d.set_defaults(func=cmd_design)
    d.error = _one_line_error("demcal design")  # type: ignore[method-assign]

    a = subparsers.add_parser(
        "analyse",
        aliases=["analyze"],
        help="analyse a filled run sheet: screening or ANOVA, reduction, optimum",
        description="Analyse a design CSV whose response column has been filled.",
    )
    a.add_argument("design", metavar="DESIGN.csv")
    a.add_argument("--response", metavar="NAME", help="response column (default: the only one)")
    a.add_argument(
        "--model",
        metavar="MODEL",
        help="linear, 2fi, quadratic, cubic, or terms 'A,B,C,A^2' (default by design kind)",
    )
    a.add_argument(
        "--screening",
        action="store_true",
        help="main-effects screening analysis (default for Plackett-Burman)",
    )
    a.add_argument("--reduce", default="none", metavar="RULE", help="backward or none")
    a.add_argument("--alpha", default="0.05", metavar="A", help="significance level")
    a.add_argument(
        "--hierarchy",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="keep model hierarchy while reducing (default yes)",
    )
    a.add_argument(
        "--ss-type",
        default="partial",
        metavar="TYPE",
        help="partial (Type III, default) or sequential",
    )
    a.add_argument("--target", metavar="T", help="find the settings predicting this response")
    a.add_argument(
        "--reference",
        action="append",
        default=None,
        metavar="SET|NAME=VALUE",
        help="tie-break point for the optimum: a built-in set "
        f"({', '.join(BUILTIN_PARAMETER_SETS)}) or NAME=VALUE (repeat)",
    )
    a.add_argument("--out", metavar="DIR", help="write analysis.json and plots here")
    a.add_argument("--no-plots", action="store_true", help="with --out, skip the PNGs")
    a.set_defaults(func=cmd_analyse)
    a.error = _one_line_error("demcal analyse")  # type: ignore[method-assign]


def _opt_int(field: str, text: str | None) -> int | None:
    """An optional integer option (None when not given)."""
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        raise DoeError(field, f"must be an integer, got {text!r}") from None


def _int(field: str, text: str | None, default: int) -> int:
    value = _opt_int(field, text)
    return default if value is None else value


def _float(field: str, text: str | None) -> float | None:
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        raise DoeError(field, f"must be a number, got {text!r}") from None


def _run(prog: str, body: Any, args: argparse.Namespace) -> int:
    try:
        return int(body(args))
    except (DoeError, ParameterError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
    except OSError as exc:
        print(f"{prog}: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
    return 2


# ---------------------------------------------------------------------------------------------
# design


def cmd_design(args: argparse.Namespace) -> int:
    return _run("demcal design", _design, args)


def build_design(args: argparse.Namespace) -> Design:
    """The :class:`Design` an argparse ``design`` namespace asks for."""
    kind = DESIGN_CHOICES.get(str(args.kind).lower())
    if kind is None:
        raise DoeError(
            "KIND",
            f"unknown design {args.kind!r}; use one of "
            + ", ".join(k for k in DESIGN_CHOICES if "-" in k),
        )
    if not args.factor:
        raise DoeError("--factor", "give at least one --factor NAME=LOW:HIGH")
    factors = [Factor.parse(t) for t in args.factor]
    fixed = dict(parse_assignment(t) for t in args.fixed)
    seed = _opt_int("--seed", args.seed)
    replicates = _int("--replicates", args.replicates, 1)
    runs = _opt_int("--runs", args.runs)
    if kind == "latin-hypercube" and runs is None:
        raise DoeError("--runs", "a Latin hypercube needs --runs N")
    return make_design(kind, factors, n_runs=runs, center=_opt_int("--center", args.center),
                       levels=_int("--levels", args.levels, 2), variant=args.variant,
                       fraction=_opt_int("--fraction", args.fraction),
                       generators=args.generator, seed=seed, fixed=fixed,
                       replicates=replicates)


def _design(args: argparse.Namespace) -> int:
    from engine.doe.csvio import design_csv_text, write_design_csv

    design = build_design(args)
    responses = args.response or ["angle"]
    if args.json:
        p = Path(args.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(design.to_dict(), indent=2), encoding="utf-8")
    if args.out:
        path = write_design_csv(design, args.out, responses=responses)
        print(design.to_text())
        print(
            f"\nwrote {path} ({design.n_runs} runs); fill the column(s) "
            f"{', '.join(responses)} and run: demcal analyse {path}"
        )
    else:
        sys.stdout.write(design_csv_text(design, responses=responses))
    return 0


# ---------------------------------------------------------------------------------------------
# analyse


def cmd_analyse(args: argparse.Namespace) -> int:
    return _run("demcal analyse", _analyse, args)


def _reference(items: Sequence[str] | None) -> dict[str, float] | None:
    if not items:
        return None
    out: dict[str, float] = {}
    for item in items:
        if "=" in item:
            name, value = parse_assignment(item)
            out[name] = value
        elif item in BUILTIN_PARAMETER_SETS:
            out.update(BUILTIN_PARAMETER_SETS[item])
        else:
            raise DoeError(
                "--reference",
                f"{item!r} is neither NAME=VALUE nor one of " + ", ".join(BUILTIN_PARAMETER_SETS),
            )
    return out


def _analyse(args: argparse.Namespace) -> int:
    from engine.doe.csvio import read_design_csv
    from engine.doe.model import fit_model
    from engine.doe.optimise import optimise_to_target
    from engine.doe.reduce import reduce_backward
    from engine.doe.screening import screening_analysis

    alpha = _float("--alpha", args.alpha)
    assert alpha is not None
    if not 0.0 < alpha < 1.0:
        raise DoeError("--alpha", f"must lie in (0, 1), got {args.alpha}")
    target = _float("--target", args.target)
    if args.reduce not in ("none", "backward"):
        raise DoeError("--reduce", f"use backward or none, not {args.reduce!r}")
    if args.ss_type not in ("partial", "sequential"):
        raise DoeError("--ss-type", f"use partial or sequential, not {args.ss_type!r}")
    reference = _reference(args.reference)
    design = read_design_csv(args.design, responses=[args.response] if args.response else None)
    if args.response:
        response = args.response
    elif len(design.responses) == 1:
        response = next(iter(design.responses))
    else:
        have = ", ".join(design.responses) or "none"
        raise DoeError("--response", f"name the response column (have: {have})")
    y = design.response(response)
    report: dict[str, Any] = {
        "source": str(args.design),
        "response": response,
        "design": design.to_dict(),
    }
    out = Path(args.out) if args.out else None
    plots: list[Path] = []
    screening = args.screening or (design.kind == "plackett-burman" and args.model is None)
    if screening:
        result = screening_analysis(design, y, alpha=alpha)
        print(result.to_text())
        report["screening"] = result.to_dict()
        if out is not None and not args.no_plots:
            from engine.doe.plots import half_normal_plot, pareto_chart

            plots += [
                pareto_chart(result, out / "pareto.png"),
                half_normal_plot(result, out / "half_normal.png"),
            ]
    else:
        model_spec = args.model or _DEFAULT_MODEL.get(design.kind, "quadratic")
        model = fit_model(
            design, y, model_spec, response=response, alpha=alpha, ss_type=args.ss_type
        )
        print(model.to_text())
        report["model"] = model.to_dict()
        final = model
        if args.reduce == "backward":
            final = reduce_backward(model, alpha=alpha, hierarchy=args.hierarchy)
            print("\n" + "=" * 78 + "\n")
            print(final.to_text())
            report["reduced_model"] = final.to_dict()
        optimum = None
        if target is not None:
            optimum = optimise_to_target(final, target, reference=reference)
            print("\n" + optimum.to_text())
            report["optimum"] = optimum.to_dict()
        if out is not None and not args.no_plots:
            from engine.doe.plots import model_plots

            plots += model_plots(
                final, out, target=target, optimum=None if optimum is None else optimum.coded
            )
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        report["plots"] = [p.name for p in plots]
        (out / "analysis.json").write_text(
            json.dumps(json_safe(report), indent=2, allow_nan=False), encoding="utf-8"
        )
        print(f"\nwrote {out / 'analysis.json'}" + (f" and {len(plots)} plots" if plots else ""))
    return 0

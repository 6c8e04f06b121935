"""``demcal gap``: sim-to-real gap diagnosis and its blind benchmark (docs/gap.md).

    demcal gap effects                          # the effect library
    demcal gap diagnose OBS.json --out report.json --plots plots/
    demcal gap diagnose --study [--with-stacking [quick]] [--parameter-set study-measured]
    demcal gap diagnose OBS.json --url http://127.0.0.1:8000   # queued on a server
    demcal gap benchmark --cases 8 --seed 1 [--suite steel] [--jobs 2] [--out bench.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    gap = sub.add_parser("gap", help="sim-to-real gap diagnosis (bench tests, effects)")
    gsub = gap.add_subparsers(dest="gap_command", metavar="GAP_COMMAND")

    p = gsub.add_parser("effects", help="list the effect library")
    p.set_defaults(func=_effects)

    p = gsub.add_parser("diagnose", help="diagnose observations against a model")
    p.add_argument("request", nargs="?", help="request JSON (observations, model, split)")
    p.add_argument("--study", action="store_true",
                   help="the study's own bench measurements against a built-in set")
    p.add_argument("--with-stacking", nargs="?", const="paper", default=None,
                   choices=("paper", "quick"), metavar="PRESET",
                   help="with --study: hold out the lab's 39.59 deg, simulated on PRESET "
                   "(paper, the study's protocol, by default; quick: about half the cost)")
    p.add_argument("--parameter-set", default="study-calibrated",
                   help="with --study: the model's parameters (study-calibrated)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--jobs", type=int, default=_default_jobs(), help="processes each "
                   "evaluation's simulations run in, here (default: the CPUs, at most 8); "
                   "the report does not depend on it")
    p.add_argument("--out", help="write the report JSON here (default stdout)")
    p.add_argument("--plots", help="write the plots into this folder")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    p.add_argument("--url", default=None, help="queue it on this server and wait for the "
                   "report (default: run it here, no server)")
    p.add_argument("--token", default=None, help="with --url: bearer token (DEMCAL_API_TOKEN)")
    p.set_defaults(func=_diagnose)

    p = gsub.add_parser("benchmark", help="blind check on synthetic data with hidden effects")
    p.add_argument("--cases", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--suite", default="steel", help="observation suite: tiny, steel, bench, "
                   "steel+stacking, bench+stacking")
    p.add_argument("--effects", help="comma-separated subset of the library")
    p.add_argument("--jobs", type=int, default=_default_jobs(), help="processes each "
                   "evaluation's simulations run in (default: the CPUs, at most 8)")
    p.add_argument("--stacking-seeds", type=int, default=None, help="seeds per stacking "
                   "evaluation (default 4; the synthetic lab data take twice as many)")
    p.add_argument("--only-cases", default=None, help="comma-separated case numbers to run "
                   "alone, each drawn as in the whole run of --cases (e.g. 4,10)")
    p.add_argument("--out", help="write the benchmark JSON here")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=_benchmark)
    gap.set_defaults(func=lambda args: (gap.print_help(), 2)[1])


def _default_jobs() -> int:
    return max(1, min(8, os.cpu_count() or 1))


def _jobs_ok(args: argparse.Namespace, command: str) -> bool:
    if not 1 <= args.jobs <= 64:
        print(f"demcal gap {command}: error: --jobs in [1, 64]", file=sys.stderr)
        return False
    return True


def _progress(quiet: bool):
    if quiet:
        return None

    def report(what: str, fraction: float) -> None:
        print(f"[{fraction * 100:5.1f} %] {what}", file=sys.stderr, flush=True)

    return report


def _effects(args: argparse.Namespace) -> int:
    from engine.gap.effects import EFFECTS

    for e in EFFECTS.values():
        print(f"{e.name:14s} reference {e.reference:g} ({e.unit}); reaches "
              f"{', '.join(sorted(e.reaches))}\n    {e.description}")
    return 0


def _request(args: argparse.Namespace) -> dict | None:
    """The request of the command line (None, with the error printed, when unreadable)."""
    if args.study == bool(args.request):
        print("demcal gap diagnose: error: give a request file or --study", file=sys.stderr)
        return None
    if args.study:
        from engine.gap.report import study_request

        req = study_request(args.with_stacking or False, args.parameter_set)
    else:
        try:
            req = json.loads(Path(args.request).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            print(f"demcal gap diagnose: error: {exc}", file=sys.stderr)
            return None
        if isinstance(req, list):  # the observations alone
            req = {"observations": req}
    if args.seed is not None:
        req["seed"] = args.seed
    return req


def _local_report(args: argparse.Namespace, req: dict) -> dict | None:
    from engine.gap.report import run_request
    from engine.params import ParameterError

    try:
        return run_request(req, progress=_progress(args.quiet), jobs=args.jobs)
    except ParameterError as exc:
        print(f"demcal gap diagnose: error: {exc}", file=sys.stderr)
        return None


def _served_report(args: argparse.Namespace, req: dict) -> dict | None:
    """The report of a diagnosis queued on the server at ``--url`` (progress on stderr)."""
    from service.client import ApiError, Client
    from service.schemas.gap import GapDiagnosisPublic

    step = _progress(args.quiet)
    shown: list[str] = []

    def show(d: GapDiagnosisPublic) -> None:  # a line per step the diagnosis finished
        if step is not None and d.progress is not None and shown[-1:] != [d.progress.stage]:
            shown.append(d.progress.stage)
            step(d.progress.stage, d.progress.fraction)

    with Client(args.url, token=args.token, timeout=60.0) as client:
        try:
            d = client.create_gap_diagnosis(req)
            print(f"gap diagnosis {d.id} on {client.url}", file=sys.stderr)
            d = client.wait_gap_diagnosis(d.id, progress=False, on_progress=show)
        except ApiError as exc:
            print(f"demcal gap diagnose: error: {exc}", file=sys.stderr)
            return None
    if d.state != "done" or d.report is None:
        print(f"demcal gap diagnose: error: diagnosis {d.id} failed: {d.error}",
              file=sys.stderr)
        return None
    return d.report


def _diagnose(args: argparse.Namespace) -> int:
    from engine.gap.report import plot_report, summary_text

    req = _request(args)
    if req is None or not _jobs_ok(args, "diagnose"):
        return 2
    report = _served_report(args, req) if args.url else _local_report(args, req)
    if report is None:
        return 2
    if args.plots:
        report["plots"] = plot_report(report, args.plots)
    text = json.dumps(report, indent=1, default=float)
    if args.out:
        Path(args.out).write_text(text)
        print(summary_text(report))
    else:
        print(text)
        print(summary_text(report), file=sys.stderr)
    return 0


def _benchmark(args: argparse.Namespace) -> int:
    from engine.gap.benchmark import SUITES, run_benchmark, table_markdown

    if args.suite not in SUITES:
        print(f"demcal gap benchmark: error: unknown suite {args.suite!r}; known: "
              + ", ".join(SUITES), file=sys.stderr)
        return 2
    if not 1 <= args.cases <= 100:
        print("demcal gap benchmark: error: --cases in [1, 100]", file=sys.stderr)
        return 2
    if not _jobs_ok(args, "benchmark"):
        return 2
    effects = args.effects.split(",") if args.effects else None
    only = None
    if args.only_cases:
        try:
            only = sorted({int(k) for k in args.only_cases.split(",")})
        except ValueError:
            only = [-1]
        if not all(0 <= k < args.cases for k in only):
            print(f"demcal gap benchmark: error: --only-cases: integers in [0, {args.cases - 1}]"
                  " (below --cases), comma-separated", file=sys.stderr)
            return 2
    settings = None
    if args.stacking_seeds is not None:
        if not 1 <= args.stacking_seeds <= 50:
            print("demcal gap benchmark: error: --stacking-seeds in [1, 50]", file=sys.stderr)
            return 2
        from engine.gap.benchmark import suite_settings

        settings = suite_settings(args.suite, args.jobs)
        settings.replicates = {**settings.replicates, "stacking.angle": args.stacking_seeds}

    def save(result: dict) -> None:  # after every case, so a stopped run keeps its cases
        if args.out:
            part = Path(args.out).with_name(Path(args.out).name + ".part")
            part.write_text(json.dumps(result, indent=1, default=float))
            part.replace(args.out)

    result = run_benchmark(args.cases, args.seed, args.suite, effects=effects,
                           settings=settings, progress=_progress(args.quiet), jobs=args.jobs,
                           checkpoint=save, only_cases=only)
    save(result)
    print(table_markdown(result))
    return 0

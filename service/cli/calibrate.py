"""``demcal calibrate``: the study's whole workflow against a server, with a report folder.

Without ``--url`` an embedded server (uvicorn in this process plus the local worker pool) is
started on a free port and stopped at the end. The command submits one calibration, shows a
progress bar per stage, prints each stage's tables in the study's form as it completes, and
writes ``--out`` (default ``demcal-report-<time>``): ``report.txt``, ``report.json``,
``decisions.json``, ``settings.json``, one CSV per stage, PNG plots, and where the SQLite file is.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
import uuid
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from engine.scenes.presets import PRESET_NAMES
from service.cli.bayes import add_bayes_arguments, bayes_body, write_bayes_files
from service.config import Settings


def add_calibrate_arguments(p: argparse.ArgumentParser) -> None:
    """Flags of ``demcal calibrate`` (every value lands in the report's settings.json)."""
    p.add_argument("--preset", choices=PRESET_NAMES, default="quick")
    p.add_argument("--target", type=float, default=39.59, help="measured angle, degrees")
    p.add_argument("--out", default=None, help="report folder (default demcal-report-<time>)")
    p.add_argument("--parameter-set", default="study-measured",
                   help="values of the parameters that are not factors")
    p.add_argument("--seed", type=int, default=0, help="first simulation seed")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level")
    p.add_argument("--screening-replicates", type=int, default=1)
    p.add_argument("--steps", type=int, default=6, help="steepest-ascent steps")
    p.add_argument("--center", type=int, default=5, help="Box-Behnken centre points")
    p.add_argument("--confirmation-replicates", type=int, default=5)
    p.add_argument("--demo", action="store_true",
                   help="smaller workflow for a demo on 2 cores: 5 steps, 3 centre points, "
                        "3 confirmation runs (12 + 5 + 15 + 3 = 35 runs instead of 40)")
    p.add_argument("--reference", default=None,
                   help="tie-break the optimum towards this parameter set (e.g. study-measured)")
    p.add_argument("--scene", action="append", default=[], metavar="SETTING=VALUE",
                   help="change a preset setting of the engine's scene (e.g. "
                        "cylinder_height_mm=60 for a smaller, faster pile); repeatable")
    p.add_argument("--target-se-deg", type=float, default=None,
                   help="rsm: every design run adds seeds until the standard error of its mean "
                        "angle is at most this (deg); the replicate scatter is the pure error")
    p.add_argument("--max-replicates", type=int, default=None,
                   help="cap of --target-se-deg (default 10)")
    p.add_argument("--resume", type=int, default=None, help="follow an existing calibration")
    p.add_argument("--workers", type=int, default=None,
                   help="embedded server: local worker processes (DEMCAL_WORKERS; 2)")
    p.add_argument("--db", dest="db_path", default=None,
                   help="embedded server: SQLite file (default <out>/demcal.sqlite)")
    p.add_argument("--lease-seconds", type=float, default=None)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_bayes_arguments(p)


def calibration_body(args: argparse.Namespace) -> dict[str, Any]:
    """The ``POST /v1/calibrations`` body for the flags."""
    steps, center, conf = args.steps, args.center, args.confirmation_replicates
    if args.demo:
        steps, center, conf = min(steps, 5), min(center, 3), min(conf, 3)
    return {
        "name": f"demcal calibrate {args.preset} {args.target:g}",
        "target": args.target, "preset": args.preset, "parameter_set": args.parameter_set,
        "seed": args.seed,
        "screening": {"alpha": args.alpha, "replicates": args.screening_replicates},
        "ascent": {"n_steps": steps},
        "box_behnken": {"center": center, "alpha": args.alpha},
        "optimum": {"reference": args.reference},
        "confirmation": {"replicates": conf},
        "overrides": scene_overrides(args.scene) or None,
        **({"target_se_deg": args.target_se_deg, "max_replicates": args.max_replicates}
           if args.target_se_deg is not None else {}),
        **bayes_body(args),
    }


def scene_overrides(items: list[str]) -> dict[str, Any]:
    """``["cylinder_height_mm=60", ...]`` -> ``{"cylinder_height_mm": 60.0}`` (numbers where
    they parse; the engine checks names and ranges when the scene is built)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise SystemExit(f"demcal calibrate: --scene expects SETTING=VALUE, got {item!r}")
        try:
            value: Any = float(raw) if any(c in raw for c in ".eE") else int(raw)
        except ValueError:
            value = raw
        out[key.strip()] = value
    return out


def calibrate_main(args: argparse.Namespace) -> int:
    from service.cli.server import running_server
    from service.client import Client
    from service.config import get_settings
    from service.domain.reports import decision_line

    out = Path(args.out or time.strftime("demcal-report-%Y%m%d-%H%M%S")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    body = calibration_body(args)
    server_settings: Settings | None = None
    with ExitStack() as stack:
        url = args.url
        if url is None:
            quiet_logs = None if "DEMCAL_LOG_LEVEL" in os.environ else "warning"
            server_settings = get_settings(db_path=args.db_path or out / "demcal.sqlite",
                                           workers=args.workers, port=0,
                                           lease_seconds=args.lease_seconds,
                                           log_level=quiet_logs)
            print(f"starting an embedded server: {server_settings.workers} worker(s), "
                  f"database {server_settings.db_path.resolve()}", file=sys.stderr)
            url = stack.enter_context(running_server(server_settings))
        client = stack.enter_context(Client(url, token=args.token))
        health = client.wait_until_up()
        if args.resume is not None:
            cal = client.get_calibration(args.resume)
        else:
            cal = client.create_calibration(body, idempotency_key=uuid.uuid4().hex)
        print(f"calibration {cal.id} on {url} (target {args.target:g} deg, preset "
              f"{args.preset})", file=sys.stderr)
        printed: set[int] = set()

        def show(c: Any) -> None:
            for d in client.calibration_decisions(c.id):
                if d.superseded or d.id in printed:
                    continue
                printed.add(d.id)
                print(f"{d.stage} ({d.source}): {decision_line(d.stage, d.value)}",
                      file=sys.stderr, flush=True)

        try:
            cal = client.wait_calibration(cal.id, progress=not args.quiet, on_stage=show)
        except KeyboardInterrupt:
            db = server_settings.db_path if server_settings else "the server's database"
            print(f"\ninterrupted; continue with: demcal calibrate --resume {cal.id} "
                  f"--db {db} --out {out}", file=sys.stderr)
            raise
        show(cal)
        text = write_report(client, cal.id, out, body, args, server_settings,
                            health.database)
        print(text)
    status = cal.status
    print(f"\ncalibration {cal.id}: {status}" + (f" ({cal.error})" if cal.error else ""))
    print(f"report: {out}")
    return 0 if status == "succeeded" else 1


def write_report(client: Any, calibration_id: int, out: Path, body: dict[str, Any],
                 args: argparse.Namespace, server: Settings | None, database: str) -> str:
    """Write the report folder (text, JSON, CSV per stage, plots, settings, the database's
    location); returns the report text."""
    report = client.calibration_report(calibration_id)
    (out / "report.txt").write_text(report.text + "\n")
    (out / "report.json").write_text(report.model_dump_json(indent=2))
    decisions = client.calibration_decisions(calibration_id)
    (out / "decisions.json").write_text(json.dumps(
        [d.model_dump(mode="json") for d in decisions], indent=2))
    cal = report.calibration
    settings = {
        "command": sys.argv, "calibration_request": cal.request, "submitted_body": body,
        "flags": {k: v for k, v in vars(args).items() if k not in ("func", "token")},
        "server": client.url, "database": database,
        "server_settings": None if server is None else {
            k: v for k, v in server.model_dump(mode="json").items() if k != "api_token"},
        "health": client.health().model_dump(mode="json"),
    }
    (out / "settings.json").write_text(json.dumps(settings, indent=2, default=str))
    (out / "database.txt").write_text(f"{database}\n")
    files = []
    for stage, study_id in cal.studies.items():
        rows = client.study_rows(study_id)
        files.append(_csv(out / f"{stage}_runs.csv", rows))
    conf = cal.progress.get("confirmation", {}).get("confirmation_id")
    if conf is not None and "box_behnken" in cal.studies:
        c = client.get_confirmation(cal.studies["box_behnken"], conf)
        files.append(_csv(out / "confirmation_runs.csv",
                          [{"replicate": i + 1, "job_id": j, "angle_deg": a}
                           for i, (j, a) in enumerate(zip(c.jobs, c.angles_deg, strict=False))]))
        if c.jobs:
            _try_write(out / "confirmation_pile.png", lambda: client.job_png(c.jobs[0]))
    _plots(client, cal, out, args.target)
    if cal.request.get("method") == "bayes":
        files += write_bayes_files(client, calibration_id, out)
    print(f"wrote {len(list(out.iterdir()))} files to {out}", file=sys.stderr)
    return report.text + f"\n\nDatabase: {database}\nReport folder: {out}"


def _csv(path: Path, rows: list[dict[str, Any]]) -> Path:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    return path


def _try_write(path: Path, fetch: Any) -> None:
    try:
        path.write_bytes(fetch())
    except Exception as exc:  # a missing plot must not lose the rest of the report
        print(f"(no {path.name}: {exc})", file=sys.stderr)


def _plots(client: Any, cal: Any, out: Path, target: float) -> None:
    studies = cal.studies
    if "screening" in studies:
        for kind in ("pareto", "half-normal"):
            _try_write(out / f"screening_{kind}.png",
                       lambda k=kind: client.study_plot(studies["screening"], k))
    if "steepest_ascent" in studies:
        _try_write(out / "steepest_ascent_path.png",
                   lambda: client.study_plot(studies["steepest_ascent"], "path", target=target))
    terms = cal.summary.get("terms")
    if "box_behnken" in studies and terms is not None:
        sid, model = studies["box_behnken"], ",".join(terms) or "mean"
        for kind in ("predicted-vs-actual", "residuals-normal", "residuals-vs-predicted",
                     "residuals-vs-run"):
            _try_write(out / f"box_behnken_{kind}.png",
                       lambda k=kind: client.study_plot(sid, k, model=model))
        for x, y in ((0, 1), (0, 2), (1, 2)):
            for kind in ("contour", "surface"):
                _try_write(out / f"box_behnken_{kind}_{x}{y}.png",
                           lambda k=kind, a=x, b=y: client.study_plot(
                               sid, k, model=model, target=target, x=a, y=b))

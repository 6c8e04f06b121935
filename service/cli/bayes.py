"""``demcal calibrate --method bayes``: its flags' request settings and its report files."""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path
from typing import Any


def add_bayes_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--method", choices=("rsm", "bayes"), default="rsm",
                   help="rsm: the study's recipe (default); bayes: Gaussian-process sequential "
                        "design to the target (docs/calibration.md)")
    p.add_argument("--tolerance", type=float, default=None,
                   help="bayes: half-width (deg) of a match (default 0.535, the lab's repeat sd)")
    p.add_argument("--max-simulations", type=int, default=None,
                   help="bayes: budget of runs, confirmations included (default 24)")


def bayes_body(args: argparse.Namespace) -> dict[str, Any]:
    """The ``method``/``bayes`` part of the calibration body for the flags."""
    if getattr(args, "method", "rsm") != "bayes":
        return {}
    settings: dict[str, Any] = {"reference": args.reference}
    if args.tolerance is not None:
        settings["tolerance"] = args.tolerance
    if args.max_simulations is not None:
        settings["max_simulations"] = args.max_simulations
    if args.demo:  # a demo confirms with 3 runs whatever the noise (at most 3, not 3 to 5)
        settings["confirmation_runs"] = settings["max_confirmation_runs"] = min(
            args.confirmation_replicates, 3)
    return {"method": "bayes", "bayes": settings}


def write_bayes_files(client: Any, calibration_id: int, out: Path) -> list[Path]:
    """bayes_result.json (with the sample of equivalent settings), bayes_sample.csv,
    bayes_runs.csv (every run with its purpose and batch) and the three plots."""
    from engine.calib.plots import save_all

    calib = client.bayes_calibration(calibration_id)
    result = calib.result()
    files = [out / "bayes_result.json", out / "bayes_sample.csv", out / "bayes_runs.csv"]
    files[0].write_text(json.dumps(result.to_dict(), indent=2))
    names = [f.name for f in calib.factors]
    with files[1].open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=names)
        w.writeheader()
        w.writerows(result.sample)
    with files[2].open("w", newline="") as fh:
        targets = [t.name for t in calib.targets]
        w = csv.DictWriter(fh, fieldnames=["run", "purpose", "batch", *names, *targets])
        w.writeheader()
        for i, o in enumerate(calib.observations):
            w.writerow({"run": i + 1, "purpose": o.purpose, "batch": o.batch,
                        **calib.natural(o.coded), **o.values})
    try:
        ref = calib.settings.reference
        files += save_all(calib, result, out, reference=dict(ref) if ref else None)
    except Exception as exc:  # a missing plot must not lose the rest of the report
        print(f"(no bayes plots: {exc})", file=sys.stderr)
    return files

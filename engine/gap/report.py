"""Gap-diagnosis requests and reports: parse a request (JSON), run it, plot the report.

A request (``demcal gap diagnose OBS.json``, ``POST /v1/gap-diagnoses``):

    {"observations": [{"observable": "slide.tan_tilt", "conditions": {"plate": "steel"},
                       "mean": 0.58, "sd": 0.028, "n": 20, "role": "calibration"}, ...],
     "parameter_set": "study-calibrated",        # or "parameters": {public names: SI values}
     "model": {"rolling": "type_a"},             # contact sub-models (optional)
     "calibrate": ["slide.tan_tilt[plate=steel]"],  # optional: default split otherwise
     "effects": ["flattened", "lever"],          # optional: default every registered effect
     "seed": 0}

``python -m engine.gap.report`` reads a request on stdin and writes the report on stdout (a
diagnosis outside the service; the service queues it as a job and its worker calls
:func:`run_request`, so the API process never loads numba).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from engine.gap.diagnose import (
    STUDY_OBSERVATIONS,
    STUDY_STACKING,
    DiagnosisSettings,
    Observation,
    diagnose,
)
from engine.gap.observables import validate_observation
from engine.params import BUILTIN_PARAMETER_SETS, ParameterError
from engine.scenes.bench import BenchModel

MAX_OBSERVATIONS = 24


def parse_request(req: Mapping[str, Any] | list) -> tuple[list[Observation], BenchModel,
                                                              DiagnosisSettings]:
    """Validate a request; raises ParameterError naming the field."""
    if isinstance(req, list):
        req = {"observations": req}
    raw = req.get("observations")
    if not isinstance(raw, list) or not raw:
        raise ParameterError("observations", "a non-empty list is needed")
    if len(raw) > MAX_OBSERVATIONS:
        raise ParameterError("observations", f"at most {MAX_OBSERVATIONS}")
    for i, o in enumerate(raw):
        if not isinstance(o, Mapping):
            raise ParameterError(f"observations.{i}", "an object: observable, conditions, "
                                 "mean, sd, n, role")
    obs = [Observation.from_dict(validate_observation(f"observations.{i}", o))
           for i, o in enumerate(raw)]
    params: dict[str, float] = {}
    set_name = req.get("parameter_set", "study-calibrated")
    if set_name is not None:
        if set_name not in BUILTIN_PARAMETER_SETS:
            raise ParameterError("parameter_set", "known: " + ", ".join(BUILTIN_PARAMETER_SETS))
        params.update(BUILTIN_PARAMETER_SETS[str(set_name)])
    params.update({str(k): float(v) for k, v in dict(req.get("parameters") or {}).items()})
    model = BenchModel(parameters=params, model=dict(req.get("model") or {}))
    model.resolved_parameters()
    settings = DiagnosisSettings(
        calibrate=list(req["calibrate"]) if req.get("calibrate") else None,
        effects=list(req["effects"]) if req.get("effects") else None,
        seed=int(req.get("seed", 0) or 0),
    )
    if "replicates" in req:
        settings.replicates = {**settings.replicates, **dict(req["replicates"])}
    return obs, model, settings


def study_request(with_stacking: bool | str = False,
                  parameter_set: str = "study-calibrated") -> dict:
    """The study's own bench measurements (section 2) against a built-in parameter set.

    The six bench tests calibrate the six contact parameters; with ``with_stacking`` the
    lab's 39.59 deg is held out: which effect lets bench-mapped parameters reproduce it. It is
    simulated on the study's protocol (``paper``), or on the preset ``with_stacking`` names
    (``quick``: its angle tracks paper's, +1.3 deg over the Box-Behnken points, docs/stacking.md).
    """
    obs = [o.to_dict() for o in STUDY_OBSERVATIONS]
    if with_stacking:
        stacking = {**STUDY_STACKING.to_dict(), "role": "held_out"}
        if isinstance(with_stacking, str):
            stacking["conditions"] = {**stacking["conditions"], "preset": with_stacking}
        obs.append(stacking)
    return {"observations": obs, "parameter_set": parameter_set}


def run_request(req: Mapping[str, Any] | list, progress=None, jobs: int = 1) -> dict:
    """Diagnose a request here; ``jobs`` processes run each evaluation's simulations (the
    report does not depend on it, so it is not part of the request)."""
    obs, model, settings = parse_request(req)
    settings.jobs = jobs
    return diagnose(obs, model, settings, progress=progress)


def plot_report(report: Mapping, out_dir: str | Path) -> dict[str, str]:
    """Standardised residuals per observable before / after, the parameter-space gap and, where
    the stacking test was simulated, the mean pile profiles overlaid (as given, re-calibrated,
    with the named effect)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {}

    def save(fig, name: str, filename: str) -> None:
        fig.tight_layout()
        files[name] = str(out / filename)
        fig.savefig(files[name], dpi=110)
        plt.close(fig)
    rows = report["where"]["observables"]
    best = report["which"]["best"]
    after = None
    if best:
        cand = next(c for c in report["which"]["candidates"] if c["effect"] == best)
        after = cand["verified"]["z"]
    fig, ax = plt.subplots(figsize=(8, 0.5 * len(rows) + 1.5))
    ypos = np.arange(len(rows))
    ax.barh(ypos - 0.25, [r["z_given"] for r in rows], 0.25, label="model as given")
    ax.barh(ypos, [r["z_recalibrated"] for r in rows], 0.25, label="re-calibrated baseline")
    if after is not None:
        ax.barh(ypos + 0.25, [after[r["key"]] for r in rows], 0.25,
                label=f"with {best}, re-calibrated")
    ax.set_yticks(ypos, [f"{r['key']} ({r['role'][0]})" for r in rows], fontsize=7)
    ax.axvline(-2, color="grey", lw=0.5, ls="--")
    ax.axvline(2, color="grey", lw=0.5, ls="--")
    ax.set_xlabel("standardised residual (observed - simulated) / noise")
    ax.legend(fontsize=7)
    save(fig, "residuals", "gap_residuals.png")
    gap = report["where"]["parameter_gap"]
    if gap:
        fig, ax = plt.subplots(figsize=(7, 0.5 * len(gap) + 1.5))
        ypos = np.arange(len(gap))
        ax.scatter([g["given"] for g in gap], ypos, marker="s", label="given")
        ax.errorbar([g["bench_mapped"] for g in gap], ypos, xerr=[2 * g["se"] for g in gap],
                    fmt="o", label="bench-mapped (+-2 se)")
        gap_after = report["how_far"].get("parameter_gap_after")
        if gap_after:
            ax.scatter([g["given"] + gap_after[g["parameter"]] for g in gap], ypos,
                       marker="x", label=f"with {best}")
        ax.set_yticks(ypos, [g["parameter"] for g in gap], fontsize=8)
        ax.set_xlabel("value")
        ax.legend(fontsize=7)
        save(fig, "parameter_gap", "gap_parameters.png")
    profiles = report["where"].get("pile_profiles", {})
    if profiles.get("recalibrated"):
        keys = sorted(profiles["recalibrated"])
        fig, axes = plt.subplots(len(keys), 1, figsize=(7, 3.2 * len(keys)), squeeze=False)
        shown = [("model as given", profiles.get("given", {}), "--"),
                 ("re-calibrated baseline", profiles["recalibrated"], "-")]
        if best:
            shown.append((f"with {best}, re-calibrated",
                          cand["verified"].get("pile_profiles", {}), "-"))
        for ax, key in zip(axes[:, 0], keys, strict=True):
            for label, prof, ls in shown:
                if key in prof:
                    ax.plot(prof[key]["r_mm"], prof[key]["h_mm"], ls=ls,
                            label=f"{label} ({prof[key]['n']} runs)")
            ax.set_title(key, fontsize=8)
            ax.set_xlabel("distance from the tube's axis (mm)")
            ax.set_ylabel("surface height (mm)")
            ax.legend(fontsize=7)
        save(fig, "pile_profiles", "gap_pile_profiles.png")
    return files


def summary_text(report: Mapping) -> str:
    """A few lines a person reads: verdict, where, parameter gap."""
    lines = [f"verdict: {report['which']['verdict']}"]
    for r in report["where"]["observables"]:
        lines.append(f"  {r['key']:45s} {r['role']:11s} observed {r['observed']:.4g}  "
                     f"given {r['simulated_given']:.4g} (z {r['z_given']:+.1f})  "
                     f"re-calibrated {r['simulated_recalibrated']:.4g} "
                     f"(z {r['z_recalibrated']:+.1f})")
    for g in report["where"]["parameter_gap"]:
        lines.append(f"  {g['parameter']:28s} given {g['given']:.3f}  bench-mapped "
                     f"{g['bench_mapped']:.3f} +- {g['se']:.3f}")
    for c in report["which"]["candidates"]:
        v = c.get("verified", {}).get("held_out_rms")
        lines.append(f"  effect {c['effect']:14s} identifiable {str(c['identifiable']):5s} "
                     f"magnitude {c['magnitude']:.3g} +- {c['magnitude_sd']:.2g}  "
                     f"loo RMS {c['loo_rms']:.2f} +- {c['loo_rms_sd']:.2f}"
                     + (f"  verified {v:.2f}" if v is not None else ""))
    return "\n".join(lines)


def main() -> int:
    """Read a request on stdin, write the report (or the refusal) as one JSON document on
    stdout. Whatever the run itself prints, from Python or below it (a first compile, a
    library's notice), goes to stderr, so stdout holds the answer and nothing else."""
    import os

    answer = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    try:
        req = json.load(sys.stdin)
        report = run_request(req)
    except ParameterError as exc:
        json.dump({"error": str(exc), "field": exc.field}, answer)
        answer.flush()
        return 2
    json.dump(report, answer, default=float)
    answer.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())

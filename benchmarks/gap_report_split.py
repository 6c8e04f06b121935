"""Where a stored diagnosis report's held-out chi-squares lie: the bench rows, the stacking rows,
and their coupling through the re-calibrated parameters' shared error.

    python benchmarks/gap_report_split.py REPORT.json [REPORT.json ...]

A file holds one whole report (``{"report": ...}``, as the session scripts keep it) or several
(``{"cases": [{"report": ...}, ...]}``). For the gate (the re-calibrated baseline) and each
verified candidate it prints the held-out chi-square and each candidate's drop from the gate
three ways: over the bench rows alone, over the stacking rows alone (each block of the
covariance taken whole) and over all of them; the last less the first two is the coupling.
The covariance is rebuilt from the report as the diagnosis builds it since session 26 (lab and
seed variance per row; J_h Cov J_h' with the stacking rows' sensitivity seed error on their
diagonal), so an older report's figures differ from what it stored by that term. A verified
candidate's seed errors are backed out of its z, so the figures match the report's to rounding.
docs/gap.md section 3 (session 26) reads seed 700's case 2 this way.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np

from engine.gap.diagnose import FD_STEP, DiagnosisSettings, _parameter_cov


def reports(path: str) -> list[dict]:
    d = json.load(open(path))
    if "report" in d:
        return [d["report"]]
    return [c["report"] for c in d.get("cases", []) if "report" in c]


def split(rep: dict) -> list[tuple[str, float, float, float]]:
    obs = rep["where"]["observables"]
    keys = [o["key"] for o in obs]
    y = np.array([o["observed"] for o in obs])
    lab = np.array([o["lab_se"] for o in obs])
    se_given = np.array([o["sim_se_given"] for o in obs])
    s0 = np.array([o["simulated_recalibrated"] for o in obs])
    se0 = np.array([o["sim_se"] for o in obs])
    par_se = np.array([o["parameter_se"] for o in obs])
    params = rep["parameters"]
    J = np.array([[o["sensitivity"][p] for p in params] for o in obs])
    J_se = np.array([[o["sensitivity_se"][p] for p in params] for o in obs])
    ic = np.array([i for i, o in enumerate(obs) if o["role"] == "calibration"])
    ih = np.array([i for i, o in enumerate(obs) if o["role"] != "calibration"])
    steps = np.array([FD_STEP[p.split(".")[1]] for p in params])
    w = 1.0 / (lab**2 + se_given**2)
    cov = np.linalg.inv(J[ic].T @ (w[ic, None] * J[ic])
                        + np.diag(DiagnosisSettings().ridge / steps**2))
    piles = np.array([keys[i].startswith("stacking.") for i in ih])
    C_par = _parameter_cov(J[ih], J_se[ih], cov, piles)

    def chi2(s: np.ndarray, se: np.ndarray) -> tuple[float, float, float]:
        r = (y - s)[ih]
        C = np.diag(lab[ih] ** 2 + se[ih] ** 2) + C_par
        out = []
        for m in (~piles, piles, np.ones(ih.size, dtype=bool)):
            out.append(float(r[m] @ np.linalg.solve(C[np.ix_(m, m)], r[m])) if m.any() else 0.0)
        return out[0], out[1], out[2]

    gate = chi2(s0, se0)
    rows = [("gate (baseline)", *gate)]
    for c in rep["which"]["candidates"]:
        if "verified" not in c:
            continue
        v = c["verified"]
        sv = np.array([v["simulated"][k] for k in keys])
        sev = se0.copy()
        for i, k in enumerate(keys):
            z = v["z"][k]
            if z:
                sev[i] = math.sqrt(max(((y[i] - sv[i]) / z) ** 2 - lab[i] ** 2 - par_se[i] ** 2,
                                       0.0))
        mine = chi2(sv, sev)
        rows.append((f"drop, {c['effect']}", *(g - m for g, m in zip(gate, mine, strict=True))))
    return rows


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    for path in argv:
        for rep in reports(path):
            print(f"== {path}: {rep['which']['verdict'][:120]}")
            print(f"   {'':24s} {'bench':>9s} {'stacking':>9s} {'all':>9s} {'coupling':>9s}")
            for name, b, s, a in split(rep):
                print(f"   {name:24s} {b:9.2f} {s:9.2f} {a:9.2f} {a - b - s:9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

"""Run sheets as CSV: written for the runs (here or in EDEM), read back with responses filled
(the writer is ``engine.doe.csvwrite``, re-exported here).

Format (plain CSV, opens in a spreadsheet; lines starting with ``#`` carry the metadata)::

    # demcal design v1
    # kind: box-behnken
    # factor: A nut-nut.static_friction low=0.4 high=0.6
    # fixed: nut.poisson_ratio=0.3
    # info: {"center": 5, ...}
    run,std,type,nut-nut.static_friction,...,angle
    1,7,edge,0.5,...,

Factor columns are natural (SI) values. A sheet without the ``# factor`` lines (made by hand or
by another program) can still be read: every column that is not ``run``/``std``/``type`` or a
named response is a factor, and its low/high are the column's minimum/maximum.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from engine.doe.csvwrite import _META_COLUMNS, design_csv_text, write_design_csv
from engine.doe.designs import Design, plackett_burman_matrix
from engine.doe.errors import DoeError
from engine.doe.factors import Factor, coded_matrix
from engine.params import file_error_reason


def _number(text: str, column: str, row: int) -> float:
    s = text.strip()
    if s == "" or s.lower() in ("na", "nan", "none", "-"):
        return math.nan
    try:
        return float(s)
    except ValueError:
        raise DoeError(column, f"row {row}: {text!r} is not a number") from None


def read_design_csv(path: str | Path, responses: Sequence[str] | None = None) -> Design:
    """Read a run sheet written by :func:`write_design_csv` (or a plain table of runs).

    ``responses`` names the response columns of a sheet without metadata (default: the last
    column). Empty response cells become NaN; :meth:`Design.response` then names the runs
    still missing a value.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise DoeError(str(path), f"cannot read the design: {file_error_reason(exc)}") from None
    return parse_design_csv(text, responses=responses, source=str(path))


def parse_design_csv(
    text: str, responses: Sequence[str] | None = None, source: str = "design"
) -> Design:
    """Parse the text of a run sheet (see :func:`read_design_csv`)."""
    meta_factors: list[Factor] = []
    fixed: dict[str, float] = {}
    kind = "custom"
    info: dict[str, Any] = {}
    body: list[str] = []
    for raw in text.splitlines():
        line = raw.strip()
        # A spreadsheet may have quoted the comment or padded it with separators.
        stripped = line.strip('"').rstrip(",").strip().strip('"')
        if stripped.startswith("#"):
            key, _, value = stripped.lstrip("#").strip().partition(":")
            key, value = key.strip(), value.strip()
            if key == "kind":
                kind = value
            elif key == "factor":
                meta_factors.append(_parse_factor_line(value))
            elif key == "fixed":
                name, _, v = value.partition("=")
                fixed[name.strip()] = _number(v, name.strip(), 0)
            elif key == "info":
                try:
                    info = json.loads(value) if value else {}
                except json.JSONDecodeError:
                    raise DoeError("info", "metadata line is not valid JSON") from None
            continue
        if line:
            body.append(raw)
    rows = list(csv.reader(body))
    if not rows:
        raise DoeError(source, "no header row")
    header = [h.strip() for h in rows[0]]
    data = [r for r in rows[1:] if any(c.strip() for c in r)]
    if not data:
        raise DoeError(source, "no runs")
    for name in header:
        if header.count(name) > 1:
            raise DoeError(name, "column appears more than once")
    index = {name: i for i, name in enumerate(header)}
    for r, row in enumerate(data, start=1):
        if len(row) > len(header) and any(c.strip() for c in row[len(header) :]):
            raise DoeError(source, f"row {r}: more cells than header columns")

    def column(name: str) -> list[str]:
        i = index[name]
        return [row[i] if i < len(row) else "" for row in data]

    if meta_factors:
        factors = meta_factors
        for f in factors:
            if f.name not in index:
                raise DoeError(f.name, "factor column missing from the table")
        response_names = [
            h for h in header if h not in _META_COLUMNS and h not in {f.name for f in factors}
        ]
    else:
        candidates = [h for h in header if h not in _META_COLUMNS]
        if responses is None:
            response_names = candidates[-1:]
        else:
            response_names = list(responses)
            for name in response_names:
                if name not in index:
                    raise DoeError(name, "no such column in the table")
        factor_names = [h for h in candidates if h not in response_names]
        if not factor_names:
            raise DoeError(source, "no factor columns")
        factors = []
        for name in factor_names:
            values = [_number(v, name, i + 1) for i, v in enumerate(column(name))]
            if any(math.isnan(v) for v in values):
                raise DoeError(name, "a factor column needs a value in every row")
            lo, hi = min(values), max(values)
            if lo == hi:
                raise DoeError(name, "factor column is constant; remove it or fix it")
            factors.append(Factor(name, lo, hi))
    natural = np.array(
        [[_number(v, f.name, i + 1) for i, v in enumerate(column(f.name))] for f in factors]
    ).T
    for j, f in enumerate(factors):
        if np.isnan(natural[:, j]).any():
            bad = int(np.flatnonzero(np.isnan(natural[:, j]))[0]) + 1
            raise DoeError(f.name, f"row {bad}: factor value missing")
    # Snap binary noise so that replicated points compare equal (pure error groups).
    coded = np.round(coded_matrix(factors, natural), 10) + 0.0
    n = coded.shape[0]
    def order_column(name: str) -> np.ndarray:
        """A run / std order column: whole numbers 1..n, each once."""
        if name not in index:
            return np.arange(1, n + 1)
        values = []
        for i, v in enumerate(column(name)):
            x = _number(v, name, i + 1)
            if not np.isfinite(x) or x != int(x) or x < 1:
                raise DoeError(name, f"row {i + 1}: {v!r} is not a whole number >= 1")
            values.append(int(x))
        if len(set(values)) != len(values):
            raise DoeError(name, "each run number must appear once")
        return np.array(values)

    run = order_column("run")
    std = order_column("std")
    types = [t.strip() for t in column("type")] if "type" in index else []
    resp = {
        name: np.array([_number(v, name, i + 1) for i, v in enumerate(column(name))])
        for name in response_names
    }
    dummy = None
    if kind == "plackett-burman" and info.get("dummy_columns"):
        if "n_runs_base" not in info:
            raise DoeError("info", "a Plackett-Burman sheet with dummy columns needs n_runs_base")
        base = plackett_burman_matrix(int(info["n_runs_base"]))
        dummy = base[(std - 1) % base.shape[0]][:, len(factors) :]
    order = np.argsort(run, kind="stable")
    return Design(
        kind=kind,
        factors=factors,
        coded=coded[order],
        std_order=std[order],
        run_order=run[order],
        fixed=fixed,
        dummy=None if dummy is None else dummy[order],
        point_types=[types[i] for i in order] if types and all(types) else [],
        info=info,
        responses={k: v[order] for k, v in resp.items()},
    )


def _parse_factor_line(value: str) -> Factor:
    parts = value.split()
    try:
        kv = dict(p.split("=", 1) for p in parts if "=" in p)
        names = [p for p in parts if "=" not in p]
        name = names[-1]
        return Factor(name, float(kv["low"]), float(kv["high"]))
    except (KeyError, IndexError, ValueError):
        raise DoeError("factor", f"bad metadata line 'factor: {value}'") from None


__all__ = ["design_csv_text", "read_design_csv", "write_design_csv"]

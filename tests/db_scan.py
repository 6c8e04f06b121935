"""Scan a demcal database for values that must never be stored: NaN and infinities.

Every column of every table is read back through SQLite itself: REAL columns are tested for
NaN and +-inf, text (JSON) columns are parsed and walked, and JSON text holding a ``NaN`` or
``Infinity`` token (which SQLite's JSON functions refuse) is reported even if Python parses it.
"""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path
from typing import Any


def _bad_json(value: Any) -> bool:
    if isinstance(value, float):
        return not math.isfinite(value)
    if isinstance(value, dict):
        return any(_bad_json(v) for v in value.values())
    if isinstance(value, list):
        return any(_bad_json(v) for v in value)
    return False


def non_finite_cells(db_path: Path) -> list[tuple[str, str, int]]:
    """(table, column, rowid) of every stored non-finite number."""
    out: list[tuple[str, str, int]] = []
    con = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)
    try:
        tables = [r[0] for r in con.execute(
            "SELECT name FROM sqlite_master WHERE type='table' AND name NOT LIKE 'sqlite_%'")]
        for table in tables:
            cols = [r[1] for r in con.execute(f'PRAGMA table_info("{table}")')]
            for col in cols:
                for rowid, value in con.execute(f'SELECT rowid, "{col}" FROM "{table}"'):
                    if isinstance(value, float) and not math.isfinite(value):
                        out.append((table, col, rowid))
                    elif isinstance(value, str) and value[:1] in "[{":
                        try:
                            parsed = json.loads(value)
                        except ValueError:
                            continue
                        if _bad_json(parsed):
                            out.append((table, col, rowid))
    finally:
        con.close()
    return out

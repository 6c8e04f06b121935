"""Strict-JSON form of the statistics' records: numpy to Python, NaN and inf to None; numbers
without binary noise (:func:`tidy`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy arrays and scalars turned into Python values and every non-finite
    float into None, recursively (dict keys become strings), so ``json.dumps(...,
    allow_nan=False)`` accepts it."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def tidy(x: float) -> float:
    """Round away binary noise (0.30000000000000004 -> 0.3) keeping 12 significant digits."""
    return float(f"{float(x):.12g}")

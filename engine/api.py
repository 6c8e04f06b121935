"""The engine's public Python API: what the service, the worker and notebooks call.

    from engine.api import run_stacking_angle, validate_parameters
    result = run_stacking_angle({"nut-nut.static_friction": 0.5}, preset="quick", seed=1)
    print(result.angle_deg)

Everything returned is a typed, JSON-serialisable record (``engine.result``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

from engine import ENGINE_VERSION
from engine.params import (
    BUILTIN_PARAMETER_SETS,
    DEFAULT_PARAMETERS,
    PARAMETER_SPECS,
    ParameterError,
    validate_parameters,
)
from engine.result import Progress, StackingResult

PRESETS = ("paper", "quick")

__all__ = [
    "ENGINE_VERSION",
    "PRESETS",
    "PARAMETER_SPECS",
    "BUILTIN_PARAMETER_SETS",
    "DEFAULT_PARAMETERS",
    "ParameterError",
    "validate_parameters",
    "run_stacking_angle",
    "warm_up",
    "Progress",
    "StackingResult",
]


def run_stacking_angle(
    parameters: Mapping[str, float] | None = None,
    preset: str = "quick",
    seed: int = 0,
    progress: Callable[[Progress], None] | None = None,
    out_dir: str | Path | None = None,
    model: Mapping[str, str] | None = None,
    overrides: Mapping[str, object] | None = None,
) -> StackingResult:
    """Run the cylinder-lifting stacking-angle test and measure the pile.

    ``parameters``: public names (``engine.params``), SI units; missing names take the defaults.
    ``preset``: "quick" or "paper". ``seed``: the factory's random seed (replicates differ by
    seed only). ``out_dir``: when given, the result JSON, a side-view PNG, the final state
    (.npz) and a VTP file are written there. ``model``: contact sub-model names
    (``engine.dem.materials.MODEL_CHOICES``). ``overrides``: preset settings to change.
    Raises ``ParameterError`` (with ``.field``) for bad input before anything runs.
    """
    from engine.scenes.stacking import run_stacking

    return run_stacking(
        parameters=parameters or {},
        preset=preset,
        seed=seed,
        progress=progress,
        out_dir=out_dir,
        model=model,
        overrides=overrides,
    )


def warm_up() -> None:
    """Compile (or load from numba's disk cache) every kernel, so a first job is not slow."""
    from engine.dem.simulation import warm_up as _warm

    _warm()

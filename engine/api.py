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
from engine.result import Progress, ReplicateSummary, StackingResult
from engine.scenes.presets import PRESET_NAMES as PRESETS  # noqa: E402

__all__ = [
    "ENGINE_VERSION",
    "PRESETS",
    "PARAMETER_SPECS",
    "BUILTIN_PARAMETER_SETS",
    "DEFAULT_PARAMETERS",
    "ParameterError",
    "validate_parameters",
    "run_stacking_angle",
    "run_replicates",
    "ReplicateSummary",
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
    ``preset``: "paper" (the study's simulated protocol), "lab" or "quick" (docs/stacking.md).
    ``seed``: the factory's random seed (replicates differ by seed only). ``out_dir``: when
    given, the result JSON, a side-view PNG, the final state (.npz) and a VTP file are written
    there. ``model``: contact sub-model names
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


#: Bounds of adaptive replication (``run_replicates``).
TARGET_SE_RANGE_DEG = (0.05, 10.0)
MAX_REPLICATES = 50


def replicate_plan(replicates: int | None, target_se_deg: float | None,
                   min_replicates: int | None, max_replicates: int | None) -> tuple[int, int]:
    """The (min, max) number of seeds to run, validated (``ParameterError`` names the field).

    A fixed ``replicates`` runs exactly that many; ``target_se_deg`` runs at least
    ``min_replicates`` (default 3: the sd of two runs is too unsteady to stop on) and at most
    ``max_replicates`` (default 10)."""
    import math

    def need_int(name: str, value: object, lo: int, hi: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise ParameterError(name, f"{value!r} outside the allowed range [{lo}, {hi}]")
        return value

    if target_se_deg is None:
        n = need_int("replicates", 1 if replicates is None else replicates, 1, MAX_REPLICATES)
        return n, n
    if replicates is not None:
        raise ParameterError("replicates", "give replicates or target_se_deg, not both")
    lo, hi = TARGET_SE_RANGE_DEG
    if isinstance(target_se_deg, bool) or not isinstance(target_se_deg, int | float) or \
            not math.isfinite(target_se_deg) or not lo <= target_se_deg <= hi:
        raise ParameterError("target_se_deg",
                             f"{target_se_deg!r} outside the allowed range [{lo}, {hi}] deg")
    n_max = need_int("max_replicates", 10 if max_replicates is None else max_replicates,
                     2, MAX_REPLICATES)
    n_min = need_int("min_replicates", 3 if min_replicates is None else min_replicates, 2, n_max)
    return n_min, n_max


def run_replicates(
    parameters: Mapping[str, float] | None = None,
    preset: str = "quick",
    seed: int = 0,
    *,
    replicates: int | None = None,
    target_se_deg: float | None = None,
    min_replicates: int | None = None,
    max_replicates: int | None = None,
    progress: Callable[[Progress], None] | None = None,
    out_dir: str | Path | None = None,
    model: Mapping[str, str] | None = None,
    overrides: Mapping[str, object] | None = None,
) -> ReplicateSummary:
    """Run one setting with seeds ``seed, seed+1, ...``: ``replicates`` of them, or until the
    standard error of the mean angle is at most ``target_se_deg`` (between ``min_replicates``
    and ``max_replicates`` runs). Each run's files go to ``out_dir/seed-<seed>``.

    A run whose angle cannot be measured (an empty or too small pile gives NaN) stops the
    series with ``ValueError``: a mean over the others would hide it.
    """
    import math

    import numpy as np

    n_min, n_max = replicate_plan(replicates, target_se_deg, min_replicates, max_replicates)
    runs: list[StackingResult] = []
    reason = (f"{n_max} replicates run" if target_se_deg is None else
              f"cap of {n_max} replicates reached before the target standard error")
    while len(runs) < n_max:
        s = seed + len(runs)
        r = run_stacking_angle(parameters, preset=preset, seed=s, progress=progress,
                               out_dir=None if out_dir is None else Path(out_dir) / f"seed-{s}",
                               model=model, overrides=overrides)
        if not math.isfinite(r.angle_deg):
            raise ValueError(f"seed {s}: the pile's angle could not be measured "
                             f"({r.n_in_pile} nuts in the pile)")
        runs.append(r)
        angles = np.array([x.angle_deg for x in runs])
        if target_se_deg is not None and len(runs) >= n_min:
            se = float(angles.std(ddof=1) / math.sqrt(len(runs)))
            if se <= target_se_deg:
                reason = f"standard error {se:.3g} deg <= target {target_se_deg:g} deg"
                break
    angles = np.array([x.angle_deg for x in runs])
    sd = float(angles.std(ddof=1)) if len(runs) > 1 else math.nan
    values = {
        "angle_deg": [float(x.angle_deg) for x in runs],
        "silhouette_deg": [float(x.silhouette.mean_deg) for x in runs],
        "surface_deg": [float(x.surface.mean_deg) for x in runs],
        "height_ratio_angle_deg": [float(x.height_ratio_angle_deg) for x in runs],
    }
    return ReplicateSummary(
        values_deg=values, means_deg={k: float(np.mean(v)) for k, v in values.items()},
        angle_deg=float(angles.mean()), sd_deg=sd,
        se_deg=sd / math.sqrt(len(runs)) if len(runs) > 1 else math.nan, n=len(runs),
        angles_deg=[float(a) for a in angles], seeds=[x.seed for x in runs],
        target_se_deg=target_se_deg, min_replicates=n_min, max_replicates=n_max,
        stop_reason=reason, runs=runs,
    )


def warm_up() -> None:
    """Compile (or load from numba's disk cache) every kernel and load the measurement's
    libraries (scipy's graph, tree and statistics modules: about 0.7 s the first time in a
    process), so a first job is not slow."""
    import numpy as np
    from scipy.stats import theilslopes  # noqa: F401  (the silhouette's flank fit)

    import engine.measure.repose  # noqa: F401
    from engine.dem.factory import CylinderRegion, Factory
    from engine.dem.materials import Material, PairProperties
    from engine.dem.simulation import Simulation
    from engine.dem.simulation import warm_up as _warm
    from engine.dem.templates import NUT_TEMPLATE

    _warm()
    sim = Simulation([Material("nut", 875.0, 0.3, 7.5e6)],
                     {("nut", "nut"): PairProperties(0.4, 0.5, 0.3)}, dt=2e-5)
    Factory(NUT_TEMPLATE, "nut", CylinderRegion(0.0, 0.0, 0.04, 0.2, 0.25)).insert(
        sim, 1, np.random.default_rng(0))  # the factory's placement kernel

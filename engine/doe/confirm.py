"""Confirmation runs: do n replicate runs at the chosen point agree with the model?

Prediction interval of the mean of n new runs at x0 (Montgomery eq. 10.42 generalised;
Design-Expert "Confirmation" node):
``yhat0 +- t(alpha/2, n_E) * s * sqrt(1/n + x0'(X'X)^-1 x0)`` with s^2 the residual mean square
on n_E df. The observed mean inside the interval confirms the model; outside it is a
"failure to confirm".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from engine.doe.errors import DoeError
from engine.doe.jsonsafe import json_safe
from engine.doe.model import FittedModel


def confirmation_half_width(sd: float, n: int, alpha: float = 0.05) -> float:
    """Half-width of an ``n``-run Student-t ``100 (1 - alpha)`` % interval of the mean when the
    runs scatter with sd ``sd`` (the sample sd taken at that value)."""
    return float(stats.t.ppf(1.0 - alpha / 2.0, n - 1)) * sd / math.sqrt(n)


@dataclass(frozen=True)
class Confirmation:
    """Result of :func:`confirm` (all values in response units except where noted)."""

    point_coded: list[float]
    point_natural: dict[str, float] | None
    n: int
    predicted: float
    pi_low: float
    pi_high: float
    t: float
    df: int
    alpha: float
    observed_mean: float
    observed_sd: float
    passed: bool
    target: float | None
    relative_error_percent: float | None
    relative_error_to_prediction_percent: float

    @property
    def verdict(self) -> str:
        return "confirmed" if self.passed else "failure to confirm"

    def mean_interval(self) -> tuple[float, float] | None:
        """The runs' own Student-t interval of their mean (None for a single run)."""
        if self.n < 2 or not math.isfinite(self.observed_sd):
            return None
        half = confirmation_half_width(self.observed_sd, self.n, self.alpha)
        return self.observed_mean - half, self.observed_mean + half

    @property
    def reading(self) -> str:
        """The verdict in words, naming both checks: the model's (is the observed mean inside
        the prediction interval?) and the target's (how far is it, and do the runs' own
        interval cover it?)."""
        level = f"{100 * (1 - self.alpha):g} %"
        where = "inside" if self.passed else "outside"
        out = (f"{self.verdict}: the mean of {self.n} run(s), {self.observed_mean:.2f}, lies "
               f"{where} the model's {level} prediction interval "
               f"[{self.pi_low:.2f}, {self.pi_high:.2f}]")
        if self.target is None:
            return out
        gap = self.observed_mean - self.target
        out += f"; it is {gap:+.2f} from the target {self.target:g}"
        if self.relative_error_percent is not None and math.isfinite(self.relative_error_percent):
            out += f" ({self.relative_error_percent:.2f} %)"
        own = self.mean_interval()
        if own is None:
            return out + " (one run: no interval of its own)"
        covers = own[0] <= self.target <= own[1]
        return out + (f", and the runs' own {level} interval of their mean "
                      f"[{own[0]:.2f}, {own[1]:.2f}] {'covers' if covers else 'misses'} it")

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["verdict"] = self.verdict
        d["reading"] = self.reading
        return json_safe(d)

    def to_text(self) -> str:
        lines = [
            f"Confirmation at {self.point_natural or self.point_coded}",
            f"  predicted mean of {self.n} run(s): {self.predicted:.4f}, "
            f"{100 * (1 - self.alpha):g} % PI [{self.pi_low:.4f}, {self.pi_high:.4f}]",
            f"  observed mean {self.observed_mean:.4f}, sd "
            + ("n/a" if not math.isfinite(self.observed_sd) else f"{self.observed_sd:.4f}"),
            f"  verdict: {self.verdict}",
            f"  reading: {self.reading}",
        ]
        if self.target is not None and self.relative_error_percent is not None:
            lines.append(
                f"  relative error to the target {self.target:g}: "
                f"{self.relative_error_percent:.2f} %"
            )
        return "\n".join(lines)


def confirm(
    model: FittedModel,
    point: Mapping[str, float] | ArrayLike,
    observations: Sequence[float] | NDArray[np.float64],
    target: float | None = None,
    alpha: float = 0.05,
) -> Confirmation:
    """Check ``observations`` (n replicate responses) at ``point`` against ``model``.

    ``point``: coded (k,) or natural by factor name (needs the model's factors). Returns the
    prediction interval of the mean of n runs, the observed mean and sd (ddof 1), pass/fail,
    and the relative error |mean - target| / |target| in per cent.
    """
    obs = np.asarray(observations, dtype=float).reshape(-1)
    if obs.size == 0 or not np.all(np.isfinite(obs)):
        raise DoeError("observations", "give at least one finite observation")
    if not 0.0 < alpha < 1.0:
        raise DoeError("alpha", f"must lie in (0, 1), got {alpha!r}")
    if model.df_resid <= 0:
        raise DoeError("model", "no residual df: the model cannot give a prediction interval")
    if isinstance(point, Mapping):
        x0 = model.to_coded(point)
    else:
        x0 = np.asarray(point, dtype=float).reshape(1, -1)
        if x0.shape[1] != model.k:
            raise DoeError("point", f"expected {model.k} coded values")
    n = int(obs.size)
    y0, lo, hi = model.interval(x0, n_runs=n, alpha=alpha)
    mean = float(obs.mean())
    sd = float(obs.std(ddof=1)) if n > 1 else math.nan
    passed = bool(lo[0] <= mean <= hi[0])
    rel = None
    if target is not None:
        target = float(target)
        rel = abs(mean - target) / abs(target) * 100.0 if target != 0 else math.nan
    return Confirmation(
        point_coded=[float(v) for v in x0[0]],
        point_natural=model.to_natural(x0)[0] if model.factors is not None else None,
        n=n,
        predicted=float(y0[0]),
        pi_low=float(lo[0]),
        pi_high=float(hi[0]),
        t=float(stats.t.ppf(1.0 - alpha / 2.0, model.df_resid)),
        df=model.df_resid,
        alpha=alpha,
        observed_mean=mean,
        observed_sd=sd,
        passed=passed,
        target=target,
        relative_error_percent=rel,
        relative_error_to_prediction_percent=abs(mean - float(y0[0])) / abs(float(y0[0])) * 100
        if y0[0] != 0
        else math.nan,
    )

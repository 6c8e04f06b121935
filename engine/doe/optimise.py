"""Optimisation to a target: the settings inside the design region whose prediction hits it.

A target defines a whole contour (a (k-1)-dimensional surface) of equally good settings, so the
answer is a *set*, sampled, and one member chosen by a stated rule:

1. desirability (Derringer & Suich 1980, Design-Expert's "target" goal): for a response with
   limits L < T < U, ``d = ((y - L)/(T - L))^s`` for L <= y <= T, ``((U - y)/(U - T))^t`` for
   T <= y <= U, 0 outside; several responses combine as the weighted geometric mean
   ``D = (prod d_i^w_i)^(1/sum w_i)``. Default limits are the observed response range (widened
   to include the target), as Design-Expert sets them.
2. among the settings of maximal D (all of the contour when it is reachable: D = 1), the one
   nearest, in coded units, to the design centre or -- when given -- to a reference point such
   as the physically measured parameter values.

Sampling: a Latin hypercube of start points in the coded box is projected onto the target
contour by minimum-norm Gauss-Newton steps ``x <- clip(x - J'(JJ')^-1 r)``; the chosen point is
then polished by SLSQP (min |x - ref|^2 subject to yhat_i(x) = T_i, box bounds).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize

from engine.doe.errors import DoeError
from engine.doe.model import FittedModel


def desirability_target(
    y: ArrayLike, low: float, target: float, high: float, s: float = 1.0, t: float = 1.0
) -> NDArray[np.float64]:
    """Two-sided target desirability (Derringer & Suich 1980), elementwise on ``y``."""
    yv = np.asarray(y, dtype=float)
    d = np.zeros_like(yv)
    below = (yv >= low) & (yv <= target)
    above = (yv > target) & (yv <= high)
    if target > low:
        d[below] = ((yv[below] - low) / (target - low)) ** s
    else:
        d[below] = 1.0
    if high > target:
        d[above] = ((high - yv[above]) / (high - target)) ** t
    return d


@dataclass(eq=False)
class TargetOptimum:
    """Sampled settings on the target contour and the chosen one.

    Arrays: ``candidates_coded`` (m x k), ``predicted`` (m x r), ``desirability`` (m,),
    ``distance`` (m,, coded distance to the reference or centre); ``chosen`` indexes them.
    """

    responses: list[str]
    targets: list[float]
    limits: list[tuple[float, float]]
    factor_names: list[str]
    candidates_coded: NDArray[np.float64]
    candidates_natural: list[dict[str, float]] | None
    predicted: NDArray[np.float64]
    desirability: NDArray[np.float64]
    distance: NDArray[np.float64]
    chosen: int
    reached: bool
    reference_coded: NDArray[np.float64]
    rule: str
    bounds: float

    @property
    def coded(self) -> NDArray[np.float64]:
        """The chosen setting, coded (k,)."""
        return self.candidates_coded[self.chosen]

    @property
    def natural(self) -> dict[str, float] | None:
        """The chosen setting in natural units (None without factors)."""
        return None if self.candidates_natural is None else self.candidates_natural[self.chosen]

    @property
    def prediction(self) -> list[float]:
        return [float(v) for v in self.predicted[self.chosen]]

    def to_dict(self) -> dict[str, Any]:
        return {
            "responses": list(self.responses),
            "targets": list(self.targets),
            "limits": [list(x) for x in self.limits],
            "factor_names": list(self.factor_names),
            "rule": self.rule,
            "reached": self.reached,
            "bounds": self.bounds,
            "reference_coded": self.reference_coded.tolist(),
            "chosen": {
                "index": self.chosen,
                "coded": self.coded.tolist(),
                "natural": self.natural,
                "predicted": self.prediction,
                "desirability": float(self.desirability[self.chosen]),
                "distance": float(self.distance[self.chosen]),
            },
            "candidates": {
                "coded": self.candidates_coded.tolist(),
                "natural": self.candidates_natural,
                "predicted": self.predicted.tolist(),
                "desirability": self.desirability.tolist(),
                "distance": self.distance.tolist(),
            },
        }

    def to_text(self) -> str:
        from engine.doe.render import table

        rows = []
        nat = self.natural
        for j, name in enumerate(self.factor_names):
            rows.append([name, f"{self.coded[j]:.4f}", "" if nat is None else f"{nat[name]:.6g}"])
        pred = ", ".join(
            f"{r} = {p:.4f} (target {t:g})"
            for r, p, t in zip(self.responses, self.prediction, self.targets, strict=True)
        )
        status = "" if self.reached else " -- target NOT reachable inside the region"
        return "\n".join(
            [
                f"Optimum for the target{status}: {pred}; desirability "
                f"{self.desirability[self.chosen]:.4f}",
                f"Rule: {self.rule}; {len(self.desirability)} sampled settings on the contour",
                table(["Factor", "coded", "natural"], rows),
            ]
        )


def _as_list(x: Any) -> list:
    return list(x) if isinstance(x, (list, tuple)) else [x]


def optimise_to_target(
    model: FittedModel | Sequence[FittedModel],
    target: float | Sequence[float],
    *,
    reference: Mapping[str, float] | ArrayLike | None = None,
    limits: Sequence[tuple[float, float]] | None = None,
    weights: Sequence[float] | None = None,
    bounds: float = 1.0,
    n_samples: int = 400,
    seed: int = 0,
    tolerance: float = 1e-6,
) -> TargetOptimum:
    """Settings inside the coded box ``[-bounds, bounds]^k`` whose prediction hits ``target``.

    ``model``/``target``: one model and target, or equal-length lists (several responses,
    combined by desirability). ``reference``: tie-break point, natural units by factor name
    (a full parameter set such as ``STUDY_MEASURED`` works) or coded (k,); default the centre.
    ``limits``: desirability (L, U) per response. ``tolerance``: relative to the response range,
    how close a prediction must come to count as on target.
    """
    models = _as_list(model)
    targets = [float(t) for t in _as_list(target)]
    if not models or len(models) != len(targets):
        raise DoeError("target", f"{len(targets)} targets for {len(models)} models")
    for m in models:
        if not isinstance(m, FittedModel):
            raise DoeError("model", "expected FittedModel(s)")
    k = models[0].k
    if any(m.k != k for m in models):
        raise DoeError("model", "all models must share the same factors")
    for t in targets:
        if not math.isfinite(t):
            raise DoeError("target", "must be a finite number")
    if not bounds > 0:
        raise DoeError("bounds", "must be positive")
    r = len(models)
    weights_v = np.ones(r) if weights is None else np.asarray(weights, dtype=float)
    if weights_v.shape != (r,) or np.any(weights_v <= 0):
        raise DoeError("weights", "one positive weight per response")
    if limits is None:
        lims = [
            (min(float(m.y.min()), t), max(float(m.y.max()), t))
            for m, t in zip(models, targets, strict=True)
        ]
    else:
        lims = [(float(a), float(b)) for a, b in limits]
        if len(lims) != r or any(not a <= t <= b for (a, b), t in zip(lims, targets, strict=True)):
            raise DoeError("limits", "one (low, high) per response, bracketing its target")
    scale = np.array([max(b - a, 1e-12) for a, b in lims])
    tgt = np.array(targets)

    # reference point in coded units
    if reference is None:
        ref = np.zeros(k)
    elif isinstance(reference, Mapping):
        ref = models[0].to_coded(reference)[0]
    else:
        ref = np.asarray(reference, dtype=float).reshape(-1)
        if ref.shape != (k,):
            raise DoeError("reference", f"expected {k} coded values")

    def predict(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.column_stack([m.predict(x) for m in models])

    def overall_d(pred: NDArray[np.float64]) -> NDArray[np.float64]:
        ds = np.column_stack(
            [desirability_target(pred[:, i], lims[i][0], tgt[i], lims[i][1]) for i in range(r)]
        )
        with np.errstate(divide="ignore"):
            logd = np.where(ds > 0, np.log(np.maximum(ds, 1e-300)), -np.inf)
        return np.exp((logd * weights_v).sum(axis=1) / weights_v.sum())

    # start points: Latin hypercube in the box, plus the centre and the clipped reference
    rng = np.random.default_rng(seed)
    n = max(int(n_samples), 1)
    u = np.column_stack([(rng.permutation(n) + rng.random(n)) / n for _ in range(k)])
    x = np.vstack([bounds * (2.0 * u - 1.0), np.zeros(k), np.clip(ref, -bounds, bounds)])
    for _ in range(60):
        res = (predict(x) - tgt) / scale  # (N x r)
        jac = np.stack([m.gradient(x) for m in models], axis=1) / scale[None, :, None]  # N r k
        jjt = jac @ np.transpose(jac, (0, 2, 1)) + 1e-12 * np.eye(r)
        step = np.einsum("nrk,nr->nk", jac, np.linalg.solve(jjt, res[..., None])[..., 0])
        x = np.clip(x - step, -bounds, bounds)
        if np.max(np.abs(res)) < tolerance * 1e-3:
            break
    pred = predict(x)
    on = np.all(np.abs(pred - tgt) <= tolerance * scale, axis=1)
    reached = bool(on.any())
    if not reached:
        # Target outside what the model reaches in the box: keep the most desirable settings.
        d_all = overall_d(pred)
        dev = np.sqrt((((pred - tgt) / scale) ** 2).sum(axis=1))
        on = dev <= dev.min() + 1e-9 if not np.any(d_all > 0) else d_all >= d_all.max() - 1e-9
    cand = x[on]
    # drop duplicates (several starts converging to the same point)
    _, keep_idx = np.unique(np.round(cand, 6), axis=0, return_index=True)
    cand = cand[np.sort(keep_idx)]
    dist = np.linalg.norm(cand - ref, axis=1)
    best = int(np.argmin(dist))

    if reached:
        # Polish: nearest point to the reference on the contour inside the box.
        cons = [
            {
                "type": "eq",
                "fun": (lambda z, i=i: float((models[i].predict(z[None])[0] - tgt[i]) / scale[i])),
            }
            for i in range(r)
        ]
        sol = optimize.minimize(
            lambda z: float(((z - ref) ** 2).sum()),
            cand[best],
            jac=lambda z: 2.0 * (z - ref),
            method="SLSQP",
            constraints=cons,
            bounds=[(-bounds, bounds)] * k,
            options={"ftol": 1e-12, "maxiter": 200},
        )
        z = np.clip(sol.x, -bounds, bounds)
        zpred = predict(z[None])[0]
        if (
            np.all(np.abs(zpred - tgt) <= tolerance * scale)
            and np.linalg.norm(z - ref) < dist[best] - 1e-12
        ):
            cand = np.vstack([cand, z])
            dist = np.append(dist, np.linalg.norm(z - ref))
            best = cand.shape[0] - 1
    pred_c = predict(cand)
    d_c = overall_d(pred_c)
    factors = models[0].factors
    natural = models[0].to_natural(cand) if factors is not None else None
    where = "the reference point" if reference is not None else "the design centre"
    rule = (
        "maximum desirability (Derringer-Suich target), tie-break: nearest to "
        f"{where} in coded units"
    )
    return TargetOptimum(
        responses=[m.response for m in models],
        targets=targets,
        limits=lims,
        factor_names=list(models[0].factor_names),
        candidates_coded=cand,
        candidates_natural=natural,
        predicted=pred_c,
        desirability=d_c,
        distance=dist,
        chosen=best,
        reached=reached,
        reference_coded=ref,
        rule=rule,
        bounds=bounds,
    )

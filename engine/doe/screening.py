"""Screening analysis of two-level designs (Plackett-Burman, fractional factorials).

Main-effects model in coded units: effect_j = 2 b_j (the difference of the mean response at +1
and at -1 for a balanced orthogonal column; Montgomery section 6.3). Each effect's sum of squares
is its partial SS, tested by F against the residual of the main-effects model -- with 12 runs
and 8 factors that residual has 3 df, carried by the dummy columns, as in the study. When the
model is saturated (no residual df) Lenth's (1989) pseudo standard error is used instead:
``s0 = 1.5 median|c|``, ``PSE = 1.5 median{|c| : |c| < 2.5 s0}``, t = c / PSE on m/3 df.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from engine.doe.errors import DoeError
from engine.doe.factors import Factor, factor_label
from engine.doe.model import FittedModel, _num, fit_model


@dataclass(eq=False)
class ScreeningResult:
    """Main effects with their ANOVA (arrays have one entry per factor, shape (k,))."""

    factor_names: list[str]
    effects: NDArray[np.float64]
    coefficients: NDArray[np.float64]
    ss: NDArray[np.float64]
    f: NDArray[np.float64]
    p: NDArray[np.float64]
    t: NDArray[np.float64]
    intercept: float
    df_resid: int
    ss_resid: float
    ss_total: float
    alpha: float
    method: str
    t_critical: float
    bonferroni_t: float
    model: FittedModel | None = None
    factors: list[Factor] | None = None
    fixed: dict[str, float] = field(default_factory=dict)
    response: str = "y"
    lenth_pse: float | None = None

    @property
    def labels(self) -> list[str]:
        return [factor_label(j) for j in range(len(self.factor_names))]

    @property
    def ms_resid(self) -> float:
        return self.ss_resid / self.df_resid if self.df_resid > 0 else math.nan

    @property
    def percent_contribution(self) -> NDArray[np.float64]:
        """SS_j / SS_total * 100."""
        return (
            100.0 * self.ss / self.ss_total if self.ss_total > 0 else np.full_like(self.ss, np.nan)
        )

    @property
    def significant(self) -> list[str]:
        """Factor names with p < alpha, largest |effect| first."""
        idx = [j for j in np.argsort(-np.abs(self.effects)) if self.p[j] < self.alpha]
        return [self.factor_names[j] for j in idx]

    @property
    def significant_factors(self) -> list[Factor]:
        """The significant factors as :class:`Factor` (needs the design's factors)."""
        if self.factors is None:
            raise DoeError("factors", "the screening was run on a bare matrix, not a design")
        by_name = {f.name: f for f in self.factors}
        return [by_name[n] for n in self.significant]

    def coefficient_map(self) -> dict[str, float]:
        """Factor name -> coded first-order coefficient b_j."""
        return {n: float(b) for n, b in zip(self.factor_names, self.coefficients, strict=True)}

    def to_dict(self) -> dict[str, Any]:
        rows = []
        for j, name in enumerate(self.factor_names):
            rows.append(
                {
                    "factor": name,
                    "label": self.labels[j],
                    "effect": _num(self.effects[j]),
                    "coefficient": _num(self.coefficients[j]),
                    "ss": _num(self.ss[j]),
                    "df": 1,
                    "f": _num(self.f[j]),
                    "t": _num(self.t[j]),
                    "p": _num(self.p[j]),
                    "percent_contribution": _num(self.percent_contribution[j]),
                    "significant": bool(self.p[j] < self.alpha),
                }
            )
        return {
            "response": self.response,
            "method": self.method,
            "alpha": self.alpha,
            "intercept": self.intercept,
            "effects": rows,
            "residual": {"ss": _num(self.ss_resid), "df": self.df_resid, "ms": _num(self.ms_resid)},
            "ss_total": _num(self.ss_total),
            "t_critical": _num(self.t_critical),
            "bonferroni_t": _num(self.bonferroni_t),
            "lenth_pse": _num(self.lenth_pse),
            "significant": self.significant,
            "factors": None if self.factors is None else [f.to_dict() for f in self.factors],
            "fixed": dict(self.fixed),
        }

    def to_text(self) -> str:
        from engine.doe.render import fmt, fmt_p, table

        rows = []
        for j in np.argsort(-np.abs(self.effects)):
            rows.append(
                [
                    f"{self.labels[j]}-{self.factor_names[j]}",
                    fmt(self.effects[j], 4),
                    fmt(self.ss[j], 4),
                    1,
                    fmt(self.f[j]),
                    fmt_p(self.p[j]),
                    fmt(self.percent_contribution[j], 2),
                    "significant" if self.p[j] < self.alpha else "",
                ]
            )
        rows.append(["Residual", "", fmt(self.ss_resid, 4), self.df_resid, "", "", "", ""])
        rows.append(
            [
                "Cor Total",
                "",
                fmt(self.ss_total, 4),
                len(self.factor_names) + self.df_resid,
                "",
                "",
                "",
                "",
            ]
        )
        head = (
            f"Screening (main effects, response: {self.response}; "
            + (
                "F against the residual"
                if self.method == "anova"
                else "Lenth's pseudo standard error"
            )
            + f"; alpha {self.alpha:g})"
        )
        sig = ", ".join(self.significant) or "none"
        return "\n".join(
            [
                head,
                table(
                    [
                        "Factor",
                        "Effect",
                        "Sum of Squares",
                        "df",
                        "F-value",
                        "p-value",
                        "% contribution",
                        "",
                    ],
                    rows,
                    "lrrrrrrl",
                ),
                f"Significant at alpha {self.alpha:g}: {sig}",
            ]
        )


def lenth_pse(contrasts: ArrayLike) -> float:
    """Lenth's (1989) pseudo standard error of a set of effect contrasts."""
    c = np.abs(np.asarray(contrasts, dtype=float))
    s0 = 1.5 * np.median(c)
    trimmed = c[c < 2.5 * s0]
    return float(1.5 * np.median(trimmed)) if trimmed.size else float(s0)


def screening_analysis(
    design_or_coded: Any,
    y: ArrayLike | str | None = None,
    alpha: float = 0.05,
    factor_names: Sequence[str] | None = None,
    method: str = "auto",
) -> ScreeningResult:
    """Main effects, SS, F and p of a two-level screening design.

    ``design_or_coded``: a :class:`Design` (then ``y`` may be a response name or None) or an
    (n x k) coded matrix with ``y`` (n,). ``method``: ``"anova"`` (F against the residual of the
    main-effects model), ``"lenth"`` (Lenth's PSE, using the design's dummy columns too), or
    ``"auto"`` (anova when the residual has df, else lenth).
    """
    from engine.doe.designs import Design

    if not 0.0 < alpha < 1.0:
        raise DoeError("alpha", f"must lie in (0, 1), got {alpha!r}")
    design = design_or_coded if isinstance(design_or_coded, Design) else None
    model = fit_model(design_or_coded, y, "linear", factor_names)
    k = model.k
    b = model.beta[1:]
    effects = 2.0 * b
    ss = np.array([r.ss for r in model.term_rows])
    if method == "auto":
        method = "anova" if model.df_resid > 0 else "lenth"
    if method not in ("anova", "lenth"):
        raise DoeError("method", f"use auto, anova or lenth, not {method!r}")
    pse = None
    if method == "anova":
        if model.df_resid <= 0:
            raise DoeError("method", "no residual df for an F test; use method='lenth'")
        f = np.array([r.f for r in model.term_rows])
        p = np.array([r.p for r in model.term_rows])
        t = b / np.array([c.se for c in model.coefficients[1:]])
        df_t: float = model.df_resid
    else:
        contrasts = list(effects)
        if design is not None and design.dummy is not None:
            d = design.dummy
            # effects of the dummy columns: 2 x their regression coefficient on y
            dummy_b = np.linalg.lstsq(
                np.column_stack([np.ones(len(model.y)), d]), model.y, rcond=None
            )[0][1:]
            contrasts += list(2.0 * dummy_b)
        pse = lenth_pse(contrasts)
        df_t = max(len(contrasts) / 3.0, 1.0)
        t = effects / pse if pse > 0 else np.full(k, np.inf)
        p = 2.0 * stats.t.sf(np.abs(t), df_t)
        f = t**2
    t_crit = float(stats.t.ppf(1.0 - alpha / 2.0, df_t))
    bonf = float(stats.t.ppf(1.0 - alpha / (2.0 * k), df_t))
    return ScreeningResult(
        factor_names=list(model.factor_names),
        effects=effects,
        coefficients=b.copy(),
        ss=ss,
        f=np.asarray(f, dtype=float),
        p=np.asarray(p, dtype=float),
        t=np.asarray(t, dtype=float),
        intercept=float(model.beta[0]),
        df_resid=model.df_resid,
        ss_resid=model.sse,
        ss_total=model.ss_total,
        alpha=alpha,
        method=method,
        t_critical=t_crit,
        bonferroni_t=bonf,
        model=model,
        factors=None if design is None else list(design.factors),
        fixed={} if design is None else dict(design.fixed),
        response=model.response,
        lenth_pse=pse,
    )

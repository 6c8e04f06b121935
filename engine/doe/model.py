"""Least-squares response-surface models in coded factors with a Design-Expert-style ANOVA.

The model is ``y = X b + e`` with X the model matrix of the chosen terms (``engine.doe.terms``).
Formulas (Montgomery, *Design and Analysis of Experiments*, 8th ed., ch. 10 and 11; Myers,
Montgomery & Anderson-Cook, *Response Surface Methodology*, 4th ed., ch. 2; Design-Expert help,
"ANOVA output" and "Fit statistics"):

- ``b = (X'X)^-1 X'y``; residual ``SS_E = e'e`` on ``n - p`` df; ``MS_E = SS_E / (n - p)``.
- per-term partial (Type III) SS, what Design-Expert prints by default:
  ``SS(b_j | others) = b_j^2 / C_jj`` with ``C = (X'X)^-1`` (Montgomery eq. 10.38); sequential
  (Type I) SS as an option. F = SS / MS_E on (1, n - p) df.
- model SS = corrected total SS - SS_E on ``p - 1`` df.
- lack of fit: pure error from replicated factor settings, ``SS_PE = sum (y - ybar_group)^2``
  on ``sum (n_g - 1)`` df; ``SS_LOF = SS_E - SS_PE`` (Montgomery section 10.7.3 / 11.x);
  ``F = MS_LOF / MS_PE``.
- R^2 = 1 - SS_E/SS_T; adj R^2 = 1 - MS_E/(SS_T/(n-1)); PRESS = sum (e_i / (1 - h_ii))^2,
  pred R^2 = 1 - PRESS/SS_T (Myers et al. section 2.7).
- adequate precision = (max yhat - min yhat) / sqrt(mean V(yhat)), mean V(yhat) = p MS_E / n
  (Design-Expert help; sum of leverages = p).
- SE(b_j) = sqrt(MS_E C_jj); 95 % CI b_j +- t(alpha/2, n-p) SE; VIF_j = 1 / (1 - R_j^2),
  from the centred model matrix (Montgomery section 10.9).
- intervals at x0: ``yhat0 +- t s sqrt(h0)`` (mean response) and for the mean of m new runs
  ``yhat0 +- t s sqrt(1/m + h0)``, ``h0 = x0'(X'X)^-1 x0`` (Montgomery eq. 10.41-10.42).

Why this module is long: the fit, both ANOVA forms, lack of fit, the fit statistics and the
equations all read one :class:`FittedModel`'s matrices: one record and its statistics.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from engine.doe.errors import DoeError
from engine.doe.factors import Factor, coded_matrix, factor_label
from engine.doe.terms import (
    MODEL_ORDERS,
    Term,
    model_matrix,
    model_matrix_gradient,
    model_terms,
    sort_terms,
    term_name,
)


def _num(x: float | None) -> float | None:
    """JSON-safe float: NaN/inf -> None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class AnovaRow:
    """One ANOVA line. ``term`` is the model term name for term rows, else ``None``."""

    source: str
    ss: float
    df: int
    ms: float
    f: float = math.nan
    p: float = math.nan
    term: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "term": self.term,
            "ss": _num(self.ss),
            "df": self.df,
            "ms": _num(self.ms),
            "f": _num(self.f),
            "p": _num(self.p),
        }


@dataclass(frozen=True)
class Coefficient:
    """A coded coefficient with its standard error, interval and variance inflation factor."""

    term: str
    estimate: float
    se: float
    ci_low: float
    ci_high: float
    vif: float
    t: float
    p: float
    df: int = 1

    def to_dict(self) -> dict[str, Any]:
        return {
            "term": self.term,
            "estimate": _num(self.estimate),
            "df": self.df,
            "se": _num(self.se),
            "ci_low": _num(self.ci_low),
            "ci_high": _num(self.ci_high),
            "vif": _num(self.vif),
            "t": _num(self.t),
            "p": _num(self.p),
        }


@dataclass(frozen=True)
class FitStatistics:
    """Design-Expert's "Fit Statistics" block."""

    std_dev: float
    mean: float
    cv_percent: float
    r2: float
    adj_r2: float
    pred_r2: float
    press: float
    adeq_precision: float
    n: int
    p: int

    def to_dict(self) -> dict[str, Any]:
        return {k: _num(v) if isinstance(v, float) else v for k, v in self.__dict__.items()}


@dataclass(eq=False)
class FittedModel:
    """A fitted polynomial in coded factors, its ANOVA and diagnostics (see module docstring).

    Inputs: ``coded`` (n x k), ``y`` (n,), ``terms`` (intercept first). Everything else is
    computed on construction; build it with :func:`fit_model`.
    """

    coded: NDArray[np.float64]
    y: NDArray[np.float64]
    terms: list[Term]
    factor_names: list[str]
    factors: list[Factor] | None = None
    response: str = "y"
    model_name: str = "custom"
    run_order: NDArray[np.int64] | None = None
    alpha: float = 0.05
    ss_type: str = "partial"
    history: list[dict[str, Any]] = field(default_factory=list)

    # computed
    X: NDArray[np.float64] = field(init=False, repr=False)
    beta: NDArray[np.float64] = field(init=False)
    xtx_inv: NDArray[np.float64] = field(init=False, repr=False)
    fitted: NDArray[np.float64] = field(init=False, repr=False)
    residuals: NDArray[np.float64] = field(init=False, repr=False)
    leverage: NDArray[np.float64] = field(init=False, repr=False)
    df_resid: int = field(init=False)
    sse: float = field(init=False)
    mse: float = field(init=False)
    ss_total: float = field(init=False)
    term_rows: list[AnovaRow] = field(init=False, repr=False)
    model_row: AnovaRow = field(init=False, repr=False)
    residual_row: AnovaRow = field(init=False, repr=False)
    lack_of_fit: AnovaRow | None = field(init=False, repr=False)
    pure_error: AnovaRow | None = field(init=False, repr=False)
    total_row: AnovaRow = field(init=False, repr=False)
    statistics: FitStatistics = field(init=False, repr=False)
    coefficients: list[Coefficient] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.coded = np.atleast_2d(np.asarray(self.coded, dtype=float))
        self.y = np.asarray(self.y, dtype=float).reshape(-1)
        n, k = self.coded.shape
        if self.run_order is None:
            self.run_order = np.arange(1, n + 1)
        self.run_order = np.asarray(self.run_order, dtype=np.int64).reshape(n)
        if self.ss_type not in ("partial", "sequential"):
            raise DoeError("ss_type", f"use 'partial' or 'sequential', not {self.ss_type!r}")
        if not 0.0 < self.alpha < 1.0:
            raise DoeError("alpha", f"must lie in (0, 1), got {self.alpha!r}")
        self._fit()

    # -- fitting -------------------------------------------------------------------------------
    def _fit(self) -> None:
        n, k = self.coded.shape
        X = model_matrix(self.coded, self.terms)
        p = X.shape[1]
        if n <= 1:
            raise DoeError("y", "at least two runs are needed")
        if p > n:
            raise DoeError("model", f"{p} terms cannot be estimated from {n} runs")
        # QR keeps the solve well conditioned; rank deficiency means aliased terms.
        q, r = np.linalg.qr(X)
        diag = np.abs(np.diag(r))
        tol = max(n, p) * np.finfo(float).eps * (diag.max() if diag.size else 1.0) * 1e3
        if np.any(diag <= tol):
            bad = [term_name(self.terms[j]) for j in np.flatnonzero(diag <= tol)]
            raise DoeError(
                "model", f"terms aliased with earlier terms in this design: {', '.join(bad)}"
            )
        beta = np.linalg.solve(r, q.T @ self.y)
        r_inv = np.linalg.solve(r, np.eye(p))
        xtx_inv = r_inv @ r_inv.T
        fitted = X @ beta
        resid = self.y - fitted
        lev = np.einsum("ij,ij->i", q, q)
        df_e = n - p
        sse = float(resid @ resid)
        mse = sse / df_e if df_e > 0 else math.nan
        ss_t = float(((self.y - self.y.mean()) ** 2).sum())
        self.X, self.beta, self.xtx_inv = X, beta, xtx_inv
        self.fitted, self.residuals, self.leverage = fitted, resid, lev
        self.df_resid, self.sse, self.mse, self.ss_total = df_e, sse, mse, ss_t

        def f_test(ss: float, df: int) -> tuple[float, float]:
            if df <= 0 or not (df_e > 0 and mse > 0):
                return math.nan, math.nan
            f = (ss / df) / mse
            return f, float(stats.f.sf(f, df, df_e))

        # Per-term SS: partial (Type III) b_j^2 / C_jj or sequential (Type I) extra SS.
        term_ss = np.zeros(p)
        if self.ss_type == "partial":
            with np.errstate(divide="ignore", invalid="ignore"):
                term_ss = beta**2 / np.diag(xtx_inv)
        else:
            prev = float(((self.y - self.y.mean()) ** 2).sum())
            for j in range(1, p):
                bj, *_ = np.linalg.lstsq(X[:, : j + 1], self.y, rcond=None)
                e = self.y - X[:, : j + 1] @ bj
                cur = float(e @ e)
                term_ss[j] = prev - cur
                prev = cur
        rows = []
        for j in range(1, p):
            f, pv = f_test(float(term_ss[j]), 1)
            name = term_name(self.terms[j])
            rows.append(
                AnovaRow(self._source(j), float(term_ss[j]), 1, float(term_ss[j]), f, pv, term=name)
            )
        self.term_rows = rows
        ss_m, df_m = ss_t - sse, p - 1
        f, pv = f_test(ss_m, df_m)
        self.model_row = AnovaRow("Model", ss_m, df_m, ss_m / df_m if df_m else math.nan, f, pv)
        self.residual_row = AnovaRow("Residual", sse, df_e, mse)
        self.total_row = AnovaRow("Cor Total", ss_t, n - 1, math.nan)

        # Lack of fit against pure error from runs at identical factor settings.
        _, groups = np.unique(np.round(self.coded, 9), axis=0, return_inverse=True)
        groups = groups.reshape(-1)
        ss_pe, df_pe = 0.0, 0
        for g in np.unique(groups):
            yg = self.y[groups == g]
            ss_pe += float(((yg - yg.mean()) ** 2).sum())
            df_pe += yg.size - 1
        df_lof = df_e - df_pe
        if df_pe > 0 and df_lof > 0:
            ss_lof = max(sse - ss_pe, 0.0)
            ms_lof, ms_pe = ss_lof / df_lof, ss_pe / df_pe
            # no scatter among the replicates: the lack of fit cannot be tested (NaN)
            f_lof = ms_lof / ms_pe if ms_pe > 0 else math.nan
            p_lof = float(stats.f.sf(f_lof, df_lof, df_pe)) if ms_pe > 0 else math.nan
            self.lack_of_fit = AnovaRow("Lack of Fit", ss_lof, df_lof, ms_lof, f_lof, p_lof)
            self.pure_error = AnovaRow("Pure Error", ss_pe, df_pe, ms_pe)
        else:
            self.lack_of_fit = None
            self.pure_error = AnovaRow("Pure Error", ss_pe, df_pe, ss_pe / df_pe) if df_pe else None

        # Fit statistics.
        sd = math.sqrt(mse) if math.isfinite(mse) else math.nan
        mean = float(self.y.mean())
        r2 = 1.0 - sse / ss_t if ss_t > 0 else math.nan
        adj = 1.0 - mse / (ss_t / (n - 1)) if ss_t > 0 and df_e > 0 else math.nan
        if np.all(lev < 1.0 - 1e-10):
            press = float(((resid / (1.0 - lev)) ** 2).sum())
            pred = 1.0 - press / ss_t if ss_t > 0 else math.nan
        else:  # a run with leverage 1 cannot be predicted without itself
            press, pred = math.nan, math.nan
        adeq = (
            (fitted.max() - fitted.min()) / math.sqrt(p * mse / n)
            if df_e > 0 and mse > 0
            else math.nan
        )
        self.statistics = FitStatistics(
            std_dev=sd,
            mean=mean,
            cv_percent=100.0 * sd / mean if mean != 0 else math.nan,
            r2=r2,
            adj_r2=adj,
            pred_r2=pred,
            press=press,
            adeq_precision=float(adeq),
            n=n,
            p=p,
        )

        # Coefficients: SE, CI, t, p, VIF.
        tcrit = float(stats.t.ppf(1.0 - self.alpha / 2.0, df_e)) if df_e > 0 else math.nan
        se = np.sqrt(mse * np.diag(xtx_inv)) if df_e > 0 else np.full(p, math.nan)
        vif = np.full(p, math.nan)
        if p > 1:
            xc = X[:, 1:] - X[:, 1:].mean(axis=0)
            try:
                cinv = np.linalg.inv(xc.T @ xc)
                vif[1:] = np.diag(cinv) * (xc**2).sum(axis=0)
            except np.linalg.LinAlgError:
                pass
        coefs = []
        for j in range(p):
            t = beta[j] / se[j] if se[j] > 0 else math.nan
            pv = float(2.0 * stats.t.sf(abs(t), df_e)) if math.isfinite(t) else math.nan
            coefs.append(
                Coefficient(
                    term=term_name(self.terms[j]),
                    estimate=float(beta[j]),
                    se=float(se[j]),
                    ci_low=float(beta[j] - tcrit * se[j]),
                    ci_high=float(beta[j] + tcrit * se[j]),
                    vif=float(vif[j]),
                    t=float(t),
                    p=pv,
                )
            )
        self.coefficients = coefs

    def _source(self, j: int) -> str:
        t = self.terms[j]
        name = term_name(t)
        if sum(t) == 1:
            i = int(np.flatnonzero(t)[0])
            return f"{name}-{self.factor_names[i]}"
        return name

    # -- views ---------------------------------------------------------------------------------
    @property
    def k(self) -> int:
        return int(self.coded.shape[1])

    @property
    def n(self) -> int:
        return int(self.coded.shape[0])

    @property
    def term_names(self) -> list[str]:
        return [term_name(t) for t in self.terms]

    @property
    def factor_labels(self) -> list[str]:
        return [factor_label(j) for j in range(self.k)]

    @property
    def anova(self) -> list[AnovaRow]:
        """The ANOVA table top to bottom: Model, terms, Residual, [Lack of Fit, Pure Error],
        Cor Total."""
        rows = [self.model_row, *self.term_rows, self.residual_row]
        if self.lack_of_fit is not None:
            rows.append(self.lack_of_fit)
        if self.pure_error is not None:
            rows.append(self.pure_error)
        rows.append(self.total_row)
        return rows

    def term_row(self, name: str) -> AnovaRow:
        """The ANOVA row of term ``name`` (``"A"``, ``"AB"``, ``"A^2"``)."""
        for row in self.term_rows:
            if row.term == name:
                return row
        raise DoeError("terms", f"no term {name!r} in the model ({', '.join(self.term_names)})")

    def coefficient(self, name: str) -> float:
        """Coded coefficient of term ``name`` (``"Intercept"``, ``"A"``, ``"A^2"``, ...)."""
        for c in self.coefficients:
            if c.term == name:
                return c.estimate
        raise DoeError("terms", f"no term {name!r} in the model ({', '.join(self.term_names)})")

    def significant_terms(self, alpha: float | None = None) -> list[str]:
        a = self.alpha if alpha is None else alpha
        return [r.term for r in self.term_rows if r.term and math.isfinite(r.p) and r.p < a]

    @property
    def studentized_residuals(self) -> NDArray[np.float64]:
        """Internally studentized residuals e_i / (s sqrt(1 - h_ii)), shape (n,)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.residuals / np.sqrt(self.mse * (1.0 - self.leverage))

    @property
    def externally_studentized_residuals(self) -> NDArray[np.float64]:
        """Externally studentized (R-student, Design-Expert's default residual), shape (n,).

        s_(i)^2 = ((n-p) MS_E - e_i^2 / (1-h_ii)) / (n-p-1) (Montgomery eq. 10.51).
        """
        n, p = self.X.shape
        with np.errstate(divide="ignore", invalid="ignore"):
            s2_i = ((n - p) * self.mse - self.residuals**2 / (1.0 - self.leverage)) / (n - p - 1)
            return self.residuals / np.sqrt(s2_i * (1.0 - self.leverage))

    # -- prediction ----------------------------------------------------------------------------
    def _coded_points(self, x: ArrayLike | Mapping[str, float]) -> NDArray[np.float64]:
        if isinstance(x, Mapping):
            return self.to_coded(x)
        c = np.atleast_2d(np.asarray(x, dtype=float))
        if c.shape[1] != self.k:
            raise DoeError("point", f"expected {self.k} coded factor values, got {c.shape[1]}")
        return c

    def to_coded(self, natural: Mapping[str, float] | ArrayLike) -> NDArray[np.float64]:
        """Natural point(s) -> coded (m x k). A mapping is read by factor name; extra names
        (a full parameter set) are ignored."""
        if self.factors is None:
            raise DoeError("factors", "the model has no natural units (fit it with factors)")
        if isinstance(natural, Mapping):
            missing = [f.name for f in self.factors if f.name not in natural]
            if missing:
                raise DoeError(missing[0], "value missing for this factor")
            row = [float(natural[f.name]) for f in self.factors]
            return coded_matrix(self.factors, [row])
        return coded_matrix(self.factors, natural)

    def to_natural(self, coded: ArrayLike) -> list[dict[str, float]]:
        """Coded point(s) (m x k) -> list of factor name -> natural value."""
        if self.factors is None:
            raise DoeError("factors", "the model has no natural units (fit it with factors)")
        c = np.atleast_2d(np.asarray(coded, dtype=float))
        return [
            {f.name: float(f.to_natural(c[i, j])) for j, f in enumerate(self.factors)}
            for i in range(c.shape[0])
        ]

    def predict(self, coded: ArrayLike | Mapping[str, float]) -> NDArray[np.float64]:
        """Predicted response at coded points (m x k) -> (m,). A mapping is natural units."""
        return model_matrix(self._coded_points(coded), self.terms) @ self.beta

    def predict_natural(self, natural: Mapping[str, float] | ArrayLike) -> NDArray[np.float64]:
        """Predicted response at natural point(s) -> (m,)."""
        return self.predict(self.to_coded(natural))

    def gradient(self, coded: ArrayLike) -> NDArray[np.float64]:
        """d yhat / d coded factors at points (m x k) -> (m x k)."""
        g = model_matrix_gradient(self._coded_points(coded), self.terms)
        return g @ self.beta

    def leverage_at(self, coded: ArrayLike | Mapping[str, float]) -> NDArray[np.float64]:
        """h0 = x0'(X'X)^-1 x0 at points -> (m,)."""
        x0 = model_matrix(self._coded_points(coded), self.terms)
        return np.einsum("ij,jk,ik->i", x0, self.xtx_inv, x0)

    def interval(
        self,
        coded: ArrayLike | Mapping[str, float],
        n_runs: int | None = 1,
        alpha: float | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(yhat0, low, high) at points (m,): prediction interval of the mean of ``n_runs`` new
        runs, or the confidence interval of the mean response when ``n_runs`` is None."""
        a = self.alpha if alpha is None else alpha
        if self.df_resid <= 0:
            raise DoeError("model", "no residual degrees of freedom for an interval")
        y0 = self.predict(coded)
        h0 = self.leverage_at(coded)
        t = float(stats.t.ppf(1.0 - a / 2.0, self.df_resid))
        extra = 0.0 if n_runs is None else 1.0 / n_runs
        half = t * math.sqrt(self.mse) * np.sqrt(extra + h0)
        return y0, y0 - half, y0 + half

    # -- equations -----------------------------------------------------------------------------
    def equation_coded(self, digits: int = 2) -> str:
        """``40.45 + 2.28 A + 0.57 B - 0.71 B^2`` (Design-Expert's coded equation)."""
        parts = []
        for c, t in zip(self.beta, self.terms, strict=True):
            name = "" if not any(t) else term_name(t)
            parts.append((float(c), name))
        return _join_equation(parts, digits)

    def natural_coefficients(self) -> dict[Term, float]:
        """Coefficients in natural units: substitute c_j = (x_j - m_j)/h_j and expand."""
        if self.factors is None:
            raise DoeError("factors", "the model has no natural units (fit it with factors)")
        m = [f.center for f in self.factors]
        h = [f.half_range for f in self.factors]
        out: dict[Term, float] = {}
        for coef, t in zip(self.beta, self.terms, strict=True):
            poly: dict[Term, float] = {tuple([0] * self.k): float(coef)}
            for j, e in enumerate(t):
                for _ in range(e):
                    # multiply by (x_j/h_j - m_j/h_j)
                    new: dict[Term, float] = {}
                    for key, val in poly.items():
                        up = list(key)
                        up[j] += 1
                        new[tuple(up)] = new.get(tuple(up), 0.0) + val / h[j]
                        new[key] = new.get(key, 0.0) - val * m[j] / h[j]
                    poly = new
            for key, val in poly.items():
                out[key] = out.get(key, 0.0) + val
        return {t: out[t] for t in sort_terms(out)}

    def equation_natural(self, digits: int = 6) -> str:
        """The equation in natural (SI) units with factor names, ``digits`` significant."""
        parts = []
        for t, c in self.natural_coefficients().items():
            factors = []
            for j, e in enumerate(t):
                if e:
                    assert self.factors is not None
                    factors.append(self.factors[j].name + (f"^{e}" if e > 1 else ""))
            parts.append((c, " * ".join(factors)))
        return _join_equation(parts, digits, significant=True, times=" * ")

    # -- records -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record with the data, so :meth:`from_dict` refits it exactly."""
        d: dict[str, Any] = {
            "response": self.response,
            "model": self.model_name,
            "terms": self.term_names,
            "factor_names": list(self.factor_names),
            "factor_labels": self.factor_labels,
            "factors": None if self.factors is None else [f.to_dict() for f in self.factors],
            "alpha": self.alpha,
            "ss_type": self.ss_type,
            "anova": [r.to_dict() for r in self.anova],
            "lack_of_fit": None if self.lack_of_fit is None else self.lack_of_fit.to_dict(),
            "pure_error": None if self.pure_error is None else self.pure_error.to_dict(),
            "fit_statistics": self.statistics.to_dict(),
            "coefficients": [c.to_dict() for c in self.coefficients],
            "equation_coded": self.equation_coded(),
            "equation_natural": None if self.factors is None else self.equation_natural(),
            "natural_coefficients": None
            if self.factors is None
            else [
                {"term": term_name(t), "coefficient": c}
                for t, c in self.natural_coefficients().items()
            ],
            "significant_terms": self.significant_terms(),
            "history": self.history,
            "data": {
                "coded": self.coded.tolist(),
                "y": self.y.tolist(),
                "run_order": None if self.run_order is None else self.run_order.tolist(),
                "fitted": self.fitted.tolist(),
                "residuals": self.residuals.tolist(),
                "leverage": self.leverage.tolist(),
            },
        }
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FittedModel:
        """Refit from a :meth:`to_dict` record (same data and terms give the same model)."""
        try:
            data = d["data"]
            coded = np.asarray(data["coded"], dtype=float)
            k = coded.shape[1]
            return cls(
                coded=coded,
                y=np.asarray(data["y"], dtype=float),
                terms=model_terms([t for t in d["terms"] if t != "Intercept"], k),
                factor_names=list(d["factor_names"]),
                factors=None
                if d.get("factors") is None
                else [Factor.from_dict(f) for f in d["factors"]],
                response=str(d.get("response", "y")),
                model_name=str(d.get("model", "custom")),
                run_order=None if data.get("run_order") is None else np.asarray(data["run_order"]),
                alpha=float(d.get("alpha", 0.05)),
                ss_type=str(d.get("ss_type", "partial")),
                history=list(d.get("history") or []),
            )
        except KeyError as exc:
            raise DoeError("model", f"record lacks {exc.args[0]!r}") from None

    def to_text(self) -> str:
        """ANOVA, fit statistics, coefficients and equations as Design-Expert lays them out."""
        from engine.doe.render import model_report

        return model_report(self)


def _fmt_coef(x: float, digits: int, significant: bool) -> str:
    from engine.doe.render import round_decimal

    if significant:
        return f"{x:.{digits}g}"
    if x != 0 and abs(x) < 10 ** (-(digits - 1)):
        # small coefficients keep two significant figures (-0.032), as Design-Expert prints
        return round_decimal(x, significant=digits)
    return round_decimal(x, decimals=digits)


def _join_equation(
    parts: Sequence[tuple[float, str]], digits: int, significant: bool = False, times: str = " "
) -> str:
    out = ""
    for i, (c, name) in enumerate(parts):
        mag = _fmt_coef(abs(c), digits, significant)
        body = mag + (times + name if name else "")
        if i == 0:
            out = ("-" if c < 0 else "") + body
        else:
            out += (" - " if c < 0 else " + ") + body
    return out


def _model_label(model: str | Sequence[str | Term]) -> str:
    if isinstance(model, str):
        key = model.strip().lower()
        if key in MODEL_ORDERS:
            return {
                "mean": "Mean",
                "linear": "Linear",
                "2fi": "2FI",
                "quadratic": "Quadratic",
                "cubic": "Cubic",
            }[key]
    return "Custom"


def fit_model(
    coded_X: ArrayLike | Any,
    y: ArrayLike | str | None = None,
    model: str | Sequence[str | Term] = "quadratic",
    factor_names: Sequence[str] | None = None,
    *,
    factors: Sequence[Factor] | None = None,
    response: str | None = None,
    run_order: ArrayLike | None = None,
    alpha: float = 0.05,
    ss_type: str = "partial",
) -> FittedModel:
    """Fit a polynomial in coded factors by least squares and build its ANOVA.

    Parameters
    ----------
    coded_X : (n x k) coded factor levels, or a :class:`engine.doe.designs.Design` (its coded
        matrix, factors, run order and -- when ``y`` is a string or None with one response --
        its response column).
    y : (n,) responses, or the name of a response column of the design.
    model : ``"mean"``, ``"linear"``, ``"2fi"``, ``"quadratic"``, ``"cubic"``, or explicit terms
        (``["A", "B", "A^2"]`` or ``"A,B,A^2"``); the intercept is always included.
    factor_names : k display names (default A, B, C... or the design's factor names).
    factors : k :class:`Factor` for natural-unit equations and natural predictions.
    alpha : level of the coefficient intervals and the significance flags.
    ss_type : ``"partial"`` (Type III, Design-Expert's default) or ``"sequential"`` (Type I).
    """
    from engine.doe.designs import Design

    if isinstance(coded_X, Design):
        design = coded_X
        if y is None or isinstance(y, str):
            if y is None:
                if len(design.responses) != 1:
                    raise DoeError("y", "give y or the name of one response column")
                y = next(iter(design.responses))
            response = response or str(y)
            y = design.response(str(y))
        coded = design.coded
        factors = list(design.factors) if factors is None else list(factors)
        factor_names = design.factor_names if factor_names is None else factor_names
        run_order = design.run_order if run_order is None else run_order
    else:
        coded = np.atleast_2d(np.asarray(coded_X, dtype=float))
        if coded.ndim != 2:
            raise DoeError("coded_X", "expected an (n x k) array")
    if y is None:
        raise DoeError("y", "responses are required")
    yv = np.asarray(y, dtype=float).reshape(-1)
    if yv.shape[0] != coded.shape[0]:
        raise DoeError("y", f"{yv.shape[0]} responses for {coded.shape[0]} runs")
    if not np.all(np.isfinite(yv)):
        raise DoeError("y", "responses must be finite numbers (a run has no value?)")
    if not np.all(np.isfinite(coded)):
        raise DoeError("coded_X", "factor levels must be finite numbers")
    k = coded.shape[1]
    if factors is not None:
        factors = list(factors)
        if len(factors) != k:
            raise DoeError("factors", f"{len(factors)} factors for {k} columns")
        if factor_names is None:
            factor_names = [f.name for f in factors]
    names = [factor_label(j) for j in range(k)] if factor_names is None else list(factor_names)
    if len(names) != k:
        raise DoeError("factor_names", f"{len(names)} names for {k} columns")
    terms = model_terms(model, k)
    return FittedModel(
        coded=coded,
        y=yv,
        terms=terms,
        factor_names=names,
        factors=factors,
        response=response or "y",
        model_name=_model_label(model),
        run_order=None if run_order is None else np.asarray(run_order),
        alpha=alpha,
        ss_type=ss_type,
    )

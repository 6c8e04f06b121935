"""Plain-text tables for the CLI, laid out like Design-Expert's reports.

Numbers are printed as Design-Expert does: sums of squares and F to 2 decimals (small values to
2 significant figures), p-values to 4 decimals with ``< 0.0001`` below that.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from decimal import ROUND_HALF_EVEN, Decimal, localcontext
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from engine.doe.designs import Design
    from engine.doe.model import AnovaRow, FittedModel


def round_decimal(x: float, decimals: int | None = None, significant: int | None = None) -> str:
    """``x`` rounded half-to-even after removing binary noise, as a string.

    The value is first cut to 10 significant digits, so that a coefficient that is exactly a
    tie in decimal (Box-Behnken coefficients are averages of 4 or 8 runs: 2.285, 0.0325)
    prints the same whatever the run order; ties then go to the even digit (2.285 -> 2.28,
    as the study prints). Give ``decimals`` or ``significant``.
    """
    if not math.isfinite(float(x)):
        return str(float(x))
    d = Decimal(f"{float(x):.10g}")
    if significant is not None:
        if d == 0:
            return "0"
        exp = d.adjusted() - significant + 1
        q = d.quantize(Decimal(1).scaleb(exp), rounding=ROUND_HALF_EVEN)
        return format(q, "f")
    assert decimals is not None
    with localcontext() as ctx:  # a huge value has more digits than the default 28
        ctx.prec = max(ctx.prec, d.adjusted() + decimals + 2)
        q = d.quantize(Decimal(1).scaleb(-decimals), rounding=ROUND_HALF_EVEN)
    out = format(q, "f")
    return "0" + out[2:] if out.startswith("-0") and q == 0 else out


def fmt(x: float | None, digits: int = 2) -> str:
    """Fixed decimals; two significant figures below 5 * 10^-digits (0.0042, 0.016)."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return ""
    if x != 0 and abs(x) < 1e-4:
        return f"{x:.2g}"
    if x != 0 and abs(x) < 10 ** (-digits) * 5:
        return round_decimal(x, significant=2)
    return round_decimal(x, decimals=digits)


def fmt_p(p: float | None) -> str:
    if p is None or not math.isfinite(p):
        return ""
    return "< 0.0001" if p < 1e-4 else f"{p:.4f}"


def table(headers: Sequence[str], rows: Sequence[Sequence[Any]], align: str | None = None) -> str:
    """Aligned text table; ``align`` per column 'l' or 'r' (default: first left, rest right)."""
    cells = [[str(h) for h in headers]] + [[("" if c is None else str(c)) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    align = align or ("l" + "r" * (len(headers) - 1))
    lines = []
    for n, r in enumerate(cells):
        parts = [
            c.ljust(w) if a == "l" else c.rjust(w) for c, w, a in zip(r, widths, align, strict=True)
        ]
        lines.append("  ".join(parts).rstrip())
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def design_table(design: Design, digits: int = 6) -> str:
    nat = design.natural
    headers = [
        "Run",
        "Std",
        "Type",
        *[f"{l}:{n}" for l, n in zip(design.labels, design.factor_names, strict=True)],
    ]
    headers += list(design.responses)
    rows = []
    for i in range(design.n_runs):
        resp = []
        for v in design.responses.values():
            resp.append("" if not math.isfinite(v[i]) else f"{v[i]:.{digits}g}")
        rows.append(
            [
                int(design.run_order[i]),
                int(design.std_order[i]),
                design.point_types[i],
                *[f"{x:.{digits}g}" for x in nat[i]],
                *resp,
            ]
        )
    head = f"{design.kind} design: {design.n_runs} runs, {design.k} factors"
    return head + "\n" + table(headers, rows, "rrl" + "r" * (len(headers) - 3))


def anova_rows(model: FittedModel) -> list[list[str]]:
    def row(r: AnovaRow, mark: str = "") -> list[str]:
        return [r.source, fmt(r.ss), str(r.df), fmt(r.ms), fmt(r.f), fmt_p(r.p), mark]

    def sig(p: float) -> str:
        if not math.isfinite(p):
            return ""
        return "significant" if p < model.alpha else ""

    out = [row(model.model_row, sig(model.model_row.p))]
    out += [row(r) for r in model.term_rows]
    out.append(row(model.residual_row))
    if model.lack_of_fit is not None:
        lof = model.lack_of_fit
        verdict = ("not testable (no pure error)" if not math.isfinite(lof.p)
                   else "significant" if lof.p < model.alpha else "not significant")
        out.append(row(lof, verdict))
    if model.pure_error is not None:
        out.append(row(model.pure_error))
    out.append(row(model.total_row))
    return out


def model_report(model: FittedModel) -> str:
    s = model.statistics
    parts = [
        f"ANOVA for {model.model_name} model (response: {model.response}; "
        f"{'partial (Type III)' if model.ss_type == 'partial' else 'sequential (Type I)'} "
        "sum of squares)",
        table(
            ["Source", "Sum of Squares", "df", "Mean Square", "F-value", "p-value", ""],
            anova_rows(model),
            "lrrrrrl",
        ),
        "",
        "Fit statistics",
        table(
            ["", "", "", ""],
            [
                ["Std. Dev.", fmt(s.std_dev, 4), "R^2", fmt(s.r2, 4)],
                ["Mean", fmt(s.mean, 2), "Adjusted R^2", fmt(s.adj_r2, 4)],
                ["C.V. %", fmt(s.cv_percent, 2), "Predicted R^2", fmt(s.pred_r2, 4)],
                ["PRESS", fmt(s.press, 4), "Adeq Precision", fmt(s.adeq_precision, 4)],
            ],
            "lrlr",
        ).split("\n", 2)[2],
        "",
        "Coefficients in terms of coded factors",
        table(
            [
                "Factor",
                "Coefficient Estimate",
                "df",
                "Standard Error",
                "95% CI Low",
                "95% CI High",
                "VIF",
            ],
            [
                [
                    c.term,
                    fmt(c.estimate, 4),
                    c.df,
                    fmt(c.se, 4),
                    fmt(c.ci_low, 4),
                    fmt(c.ci_high, 4),
                    fmt(c.vif, 4),
                ]
                for c in model.coefficients
            ],
        ),
        "",
        "Final equation in terms of coded factors",
        f"  {model.response} = {model.equation_coded()}",
    ]
    if model.factors is not None:
        parts += [
            "",
            "Final equation in terms of actual factors (SI units)",
            f"  {model.response} = {model.equation_natural()}",
        ]
    legend = ", ".join(
        f"{l} = {n}" for l, n in zip(model.factor_labels, model.factor_names, strict=True)
    )
    parts += ["", f"Factors: {legend}"]
    if model.history:
        parts += ["", "Model reduction"]
        for h in model.history:
            parts.append(f"  {h['action']} {h['term']} (p = {fmt_p(h.get('p'))})")
    return "\n".join(parts)

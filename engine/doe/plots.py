"""Headless PNG plots of the statistics: matplotlib's object API drawn on an Agg canvas
(``FigureCanvasAgg``), never pyplot, so no global backend or figure state is touched -- safe in
workers, the service and tests.

Each plot has a builder ``<name>_figure(...) -> Figure`` and a writer ``<name>(..., path)``
returning the PNG's :class:`Path`; :func:`plot_figure` / :func:`plot_png` pick a plot by kind
name (:data:`PLOT_KINDS`) for the service.

Why this module is long: one short builder per plot kind (a dozen), dispatched from one
table (``PLOT_KINDS``).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the 3-D projection)
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from engine.doe.ascent import AscentPlan
from engine.doe.errors import DoeError
from engine.doe.factors import LETTERS
from engine.doe.model import FittedModel
from engine.doe.screening import ScreeningResult
from engine.doe.terms import sort_terms


def _figure(w: float = 6.4, h: float = 4.8) -> Figure:
    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(p, format="png")
    return p


def _effects(
    result: ScreeningResult | FittedModel,
) -> tuple[list[str], NDArray, NDArray, float, float]:
    """(names, |t| values, signed effects, t limit, Bonferroni limit)."""
    if isinstance(result, ScreeningResult):
        names = [f"{l}-{n}" for l, n in zip(result.labels, result.factor_names, strict=True)]
        return names, np.abs(result.t), result.effects, result.t_critical, result.bonferroni_t
    if isinstance(result, FittedModel):
        coefs = result.coefficients[1:]
        m = len(coefs)
        df = result.df_resid
        if df <= 0 or m == 0:
            raise DoeError("model", "no residual df or no terms: no t-values to chart")
        t_lim = float(stats.t.ppf(1 - result.alpha / 2, df))
        bonf = float(stats.t.ppf(1 - result.alpha / (2 * m), df))
        return (
            [c.term for c in coefs],
            np.abs([c.t for c in coefs]),
            np.array([2 * c.estimate for c in coefs]),
            t_lim,
            bonf,
        )
    raise DoeError("result", "expected a ScreeningResult or FittedModel")


def pareto_chart_figure(result: ScreeningResult | FittedModel) -> Figure:
    """Design-Expert-style Pareto chart: |t| of each effect, sorted, with the t limit and the
    Bonferroni limit; orange bars are positive effects, blue negative."""
    names, t, eff, t_lim, bonf = _effects(result)
    order = np.argsort(-t)
    fig = _figure(7.0, 4.8)
    ax = fig.add_subplot()
    colors = ["tab:orange" if eff[i] > 0 else "tab:blue" for i in order]
    ax.bar(range(len(order)), t[order], color=colors)
    ax.set_xticks(range(len(order)), [names[i] for i in order], rotation=45, ha="right", fontsize=8)
    ax.axhline(t_lim, color="k", lw=1, ls="--", label=f"t limit {t_lim:.3g}")
    ax.axhline(bonf, color="r", lw=1, ls=":", label=f"Bonferroni limit {bonf:.3g}")
    ax.set_ylabel("|t-value of effect|")
    ax.set_title("Pareto chart")
    ax.legend(fontsize=8)
    return fig


def half_normal_plot_figure(result: ScreeningResult | FittedModel) -> Figure:
    """|effects| against half-normal quantiles Phi^-1(0.5 + 0.5 (i - 0.5)/m) (Daniel 1959)."""
    names, _, eff, _, _ = _effects(result)
    a = np.abs(eff)
    order = np.argsort(a)
    m = a.size
    q = stats.norm.ppf(0.5 + 0.5 * (np.arange(1, m + 1) - 0.5) / m)
    fig = _figure()
    ax = fig.add_subplot()
    ax.scatter(a[order], q, color="tab:blue")
    for xi, yi, i in zip(a[order], q, order, strict=True):
        ax.annotate(names[i], (xi, yi), fontsize=7, xytext=(3, 2), textcoords="offset points")
    ax.set_xlabel("|standardised effect|" if isinstance(result, ScreeningResult) else "|effect|")
    ax.set_ylabel("half-normal quantile")
    ax.set_title("Half-normal plot of effects")
    return fig


def predicted_vs_actual_figure(model: FittedModel) -> Figure:
    fig = _figure(5.2, 5.0)
    ax = fig.add_subplot()
    ax.scatter(model.y, model.fitted, color="tab:blue")
    lo = min(model.y.min(), model.fitted.min())
    hi = max(model.y.max(), model.fitted.max())
    ax.plot([lo, hi], [lo, hi], color="k", lw=1)
    ax.set_xlabel(f"actual {model.response}")
    ax.set_ylabel(f"predicted {model.response}")
    ax.set_title(f"Predicted vs actual (R^2 = {model.statistics.r2:.4f})")
    return fig


def _residuals(model: FittedModel) -> NDArray[np.float64]:
    r = model.externally_studentized_residuals
    return np.where(np.isfinite(r), r, 0.0)


def residual_normal_plot_figure(model: FittedModel) -> Figure:
    """Normal probability plot of externally studentised residuals (Blom positions)."""
    r = np.sort(_residuals(model))
    n = r.size
    q = stats.norm.ppf((np.arange(1, n + 1) - 0.375) / (n + 0.25))
    fig = _figure()
    ax = fig.add_subplot()
    ax.scatter(r, q, color="tab:blue")
    if n > 1 and np.std(r) > 0:
        slope, icpt = np.polyfit(q, r, 1)
        ax.plot(slope * q + icpt, q, color="r", lw=1)
    ax.set_xlabel("externally studentised residual")
    ax.set_ylabel("normal quantile")
    ax.set_title("Normal plot of residuals")
    return fig


def _limit_lines(ax: Any, model: FittedModel) -> None:
    n, p = model.X.shape
    if n - p - 1 > 0:
        lim = float(stats.t.ppf(1 - 0.05 / (2 * n), n - p - 1))  # Bonferroni outlier limit
        for s in (-1, 1):
            ax.axhline(s * lim, color="r", lw=1, ls="--")
    ax.axhline(0, color="k", lw=0.8)


def residuals_vs_predicted_figure(model: FittedModel) -> Figure:
    fig = _figure()
    ax = fig.add_subplot()
    ax.scatter(model.fitted, _residuals(model), color="tab:blue")
    _limit_lines(ax, model)
    ax.set_xlabel(f"predicted {model.response}")
    ax.set_ylabel("externally studentised residual")
    ax.set_title("Residuals vs predicted")
    return fig


def residuals_vs_run_figure(model: FittedModel) -> Figure:
    assert model.run_order is not None
    order = np.argsort(model.run_order)
    fig = _figure()
    ax = fig.add_subplot()
    ax.plot(model.run_order[order], _residuals(model)[order], "o-", color="tab:blue", lw=0.8)
    _limit_lines(ax, model)
    ax.set_xlabel("run number")
    ax.set_ylabel("externally studentised residual")
    ax.set_title("Residuals vs run")
    return fig


def _pair_index(model: FittedModel, item: int | str) -> int:
    if isinstance(item, int):
        if not 0 <= item < model.k:
            raise DoeError("pair", f"factor index {item} out of range")
        return item
    if item in model.factor_names:
        return model.factor_names.index(item)
    if len(item) == 1 and item.upper() in LETTERS[: model.k]:
        return LETTERS.index(item.upper())
    raise DoeError("pair", f"unknown factor {item!r}")


def _grid(
    model: FittedModel,
    pair: Sequence[int | str],
    hold: ArrayLike | None,
    optimum: ArrayLike | None,
    resolution: int,
    region: float,
) -> tuple[int, int, NDArray, NDArray, NDArray, NDArray, NDArray, list[str]]:
    if len(pair) != 2:
        raise DoeError("pair", "give two factors")
    i, j = (_pair_index(model, p) for p in pair)
    if i == j:
        raise DoeError("pair", "the two factors must differ")
    base = np.zeros(model.k)
    if optimum is not None:
        base = np.asarray(optimum, dtype=float).reshape(model.k).copy()
    if hold is not None:
        base = np.asarray(hold, dtype=float).reshape(model.k).copy()
    g = np.linspace(-region, region, resolution)
    gi, gj = np.meshgrid(g, g)
    pts = np.tile(base, (gi.size, 1))
    pts[:, i] = gi.ravel()
    pts[:, j] = gj.ravel()
    z = model.predict(pts).reshape(gi.shape)
    labels = []
    xi, xj = gi, gj
    if model.factors is not None:
        fi, fj = model.factors[i], model.factors[j]
        xi, xj = fi.to_natural(gi), fj.to_natural(gj)
        labels = [f"{LETTERS[i]}: {fi.name}", f"{LETTERS[j]}: {fj.name}"]
    else:
        labels = [
            f"{LETTERS[i]}: {model.factor_names[i]} (coded)",
            f"{LETTERS[j]}: {model.factor_names[j]} (coded)",
        ]
    return i, j, xi, xj, z, base, g, labels


def _to_axes(model: FittedModel, idx: int, c: float) -> float:
    return float(model.factors[idx].to_natural(c)) if model.factors is not None else float(c)


def contour_plot_figure(
    model: FittedModel,
    pair: Sequence[int | str] = (0, 1),
    hold: ArrayLike | None = None,
    target: float | None = None,
    optimum: ArrayLike | None = None,
    resolution: int = 81,
    region: float = 1.0,
) -> Figure:
    """Contours of the prediction over factors ``pair`` (the others at ``hold``, coded, default
    the optimum or the centre), the ``target`` contour in bold and the ``optimum`` (coded)."""
    i, j, xi, xj, z, base, _, labels = _grid(model, pair, hold, optimum, resolution, region)
    fig = _figure(6.0, 5.0)
    ax = fig.add_subplot()
    cs = ax.contourf(xi, xj, z, levels=14, cmap="viridis")
    ax.contour(xi, xj, z, levels=14, colors="k", linewidths=0.4)
    fig.colorbar(cs, ax=ax, label=f"predicted {model.response}")
    if target is not None and z.min() <= target <= z.max():
        tc = ax.contour(xi, xj, z, levels=[target], colors="r", linewidths=2.0)
        ax.clabel(tc, fmt=f"target {target:g}", fontsize=8)
    if optimum is not None:
        o = np.asarray(optimum, dtype=float).reshape(model.k)
        ax.plot(
            _to_axes(model, i, o[i]),
            _to_axes(model, j, o[j]),
            marker="*",
            ms=16,
            color="r",
            mec="w",
            label="optimum",
        )
        ax.legend(fontsize=8, loc="upper left")
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    others = [k for k in range(model.k) if k not in (i, j)]
    held = ", ".join(f"{LETTERS[k]} = {base[k]:+.2f}" for k in others)
    ax.set_title(f"{model.response}" + (f" ({held} coded)" if held else ""), fontsize=10)
    return fig


def surface_plot_figure(
    model: FittedModel,
    pair: Sequence[int | str] = (0, 1),
    hold: ArrayLike | None = None,
    target: float | None = None,
    optimum: ArrayLike | None = None,
    resolution: int = 41,
    region: float = 1.0,
) -> Figure:
    """3-D response surface over ``pair`` with the target level drawn on it and the optimum."""
    i, j, xi, xj, z, _, _, labels = _grid(model, pair, hold, optimum, resolution, region)
    fig = _figure(6.4, 5.2)
    ax = fig.add_subplot(projection="3d")
    ax.plot_surface(xi, xj, z, cmap="viridis", alpha=0.85, linewidth=0)
    if target is not None and z.min() <= target <= z.max():
        ax.contour(xi, xj, z, levels=[target], colors="r", linewidths=2.0, offset=None)
    if optimum is not None:
        o = np.asarray(optimum, dtype=float).reshape(model.k)
        ax.scatter(
            [_to_axes(model, i, o[i])],
            [_to_axes(model, j, o[j])],
            [float(model.predict(o[None])[0])],
            color="r",
            s=60,
            marker="*",
        )
    ax.set_xlabel(labels[0], fontsize=8)
    ax.set_ylabel(labels[1], fontsize=8)
    ax.set_zlabel(model.response, fontsize=8)
    ax.set_title("Response surface", fontsize=10)
    return fig


def ascent_path_plot_figure(
    plan: AscentPlan,
    responses: Sequence[float] | None = None,
    target: float | None = None,
    chosen: int | None = None,
) -> Figure:
    """The path: factor levels per step and, when measured, the response with the target."""
    steps = np.arange(1, plan.n_steps + 1)
    fig = _figure(7.0, 4.8)
    ax = fig.add_subplot()
    for name in plan.factor_names:
        ax.plot(steps, [p[name] for p in plan.points], "o-", label=name)
    ax.set_xlabel("step")
    ax.set_ylabel("factor level (natural units)")
    ax.legend(fontsize=8, loc="upper left")
    if responses is not None:
        ax2 = ax.twinx()
        y = np.asarray(responses, dtype=float)
        ax2.plot(steps[: y.size], y, "s--", color="k", label="response")
        if target is not None:
            ax2.axhline(target, color="r", lw=1, ls=":", label=f"target {target:g}")
        if chosen is not None:
            ax2.plot([chosen], [y[chosen - 1]], marker="*", ms=16, color="r")
        ax2.set_ylabel("response")
        ax2.legend(fontsize=8, loc="lower right")
    ax.set_title(f"Steepest {plan.direction} path")
    return fig


def _optimum_coded(model: FittedModel | None, optimum: Any) -> NDArray[np.float64] | None:
    """An optimum given coded (k,) or natural (mapping by factor name) -> coded (k,)."""
    if optimum is None or model is None:
        return None
    if isinstance(optimum, Mapping):
        return model.to_coded(optimum)[0]
    return np.asarray(optimum, dtype=float).reshape(model.k)


def pareto_chart(result: ScreeningResult | FittedModel, path: str | Path) -> Path:
    """Write :func:`pareto_chart_figure` as PNG."""
    return _save(pareto_chart_figure(result), path)


def half_normal_plot(result: ScreeningResult | FittedModel, path: str | Path) -> Path:
    """Write :func:`half_normal_plot_figure` as PNG."""
    return _save(half_normal_plot_figure(result), path)


def predicted_vs_actual(model: FittedModel, path: str | Path) -> Path:
    return _save(predicted_vs_actual_figure(model), path)


def residual_normal_plot(model: FittedModel, path: str | Path) -> Path:
    return _save(residual_normal_plot_figure(model), path)


def residuals_vs_predicted(model: FittedModel, path: str | Path) -> Path:
    return _save(residuals_vs_predicted_figure(model), path)


def residuals_vs_run(model: FittedModel, path: str | Path) -> Path:
    return _save(residuals_vs_run_figure(model), path)


def contour_plot(
    model: FittedModel,
    path: str | Path,
    pair: Sequence[int | str] = (0, 1),
    hold: ArrayLike | None = None,
    target: float | None = None,
    optimum: ArrayLike | Mapping[str, float] | None = None,
    **kw: Any,
) -> Path:
    """Write :func:`contour_plot_figure` as PNG (``optimum`` coded or natural mapping)."""
    return _save(
        contour_plot_figure(model, pair, hold, target, _optimum_coded(model, optimum), **kw), path
    )


def surface_plot(
    model: FittedModel,
    path: str | Path,
    pair: Sequence[int | str] = (0, 1),
    hold: ArrayLike | None = None,
    target: float | None = None,
    optimum: ArrayLike | Mapping[str, float] | None = None,
    **kw: Any,
) -> Path:
    """Write :func:`surface_plot_figure` as PNG."""
    return _save(
        surface_plot_figure(model, pair, hold, target, _optimum_coded(model, optimum), **kw), path
    )


def ascent_path_plot(
    plan: AscentPlan,
    path: str | Path,
    responses: Sequence[float] | None = None,
    target: float | None = None,
    chosen: int | None = None,
) -> Path:
    """Write :func:`ascent_path_plot_figure` as PNG."""
    return _save(ascent_path_plot_figure(plan, responses, target, chosen), path)


#: Plot kinds of :func:`plot_figure`.
PLOT_KINDS = (
    "pareto",
    "half-normal",
    "predicted-vs-actual",
    "residuals-normal",
    "residuals-vs-predicted",
    "residuals-vs-run",
    "contour",
    "surface",
    "path",
)


def plot_figure(
    kind: str,
    *,
    screening: ScreeningResult | None = None,
    model: FittedModel | None = None,
    plan: AscentPlan | None = None,
    responses: Sequence[float] | None = None,
    pair: Sequence[int | str] = (0, 1),
    target: float | None = None,
    optimum: ArrayLike | Mapping[str, float] | None = None,
    chosen: int | None = None,
) -> Figure:
    """Build the plot ``kind`` (see :data:`PLOT_KINDS`) from what it needs: ``screening`` or
    ``model`` for pareto/half-normal, ``model`` for the residual and surface plots, ``plan``
    (and ``responses``) for the path. ``optimum``: coded (k,) or natural mapping."""

    def need(obj: Any, what: str) -> Any:
        if obj is None:
            raise DoeError("plot", f"plot {kind!r} needs {what}")
        return obj

    if kind in ("pareto", "half-normal"):
        src = screening if screening is not None else need(model, "a screening or a model")
        return pareto_chart_figure(src) if kind == "pareto" else half_normal_plot_figure(src)
    if kind == "path":
        return ascent_path_plot_figure(
            need(plan, "a steepest-ascent plan"), responses, target, chosen
        )
    builders = {
        "predicted-vs-actual": predicted_vs_actual_figure,
        "residuals-normal": residual_normal_plot_figure,
        "residuals-vs-predicted": residuals_vs_predicted_figure,
        "residuals-vs-run": residuals_vs_run_figure,
    }
    if kind in builders:
        return builders[kind](need(model, "a fitted model"))
    if kind in ("contour", "surface"):
        m = need(model, "a fitted model")
        build = contour_plot_figure if kind == "contour" else surface_plot_figure
        return build(m, pair, None, target, _optimum_coded(m, optimum))
    raise DoeError("plot", f"unknown plot {kind!r}; use one of {', '.join(PLOT_KINDS)}")


def plot_png(kind: str, **kw: Any) -> bytes:
    """:func:`plot_figure` rendered to PNG bytes."""
    fig = plot_figure(kind, **kw)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def model_plots(
    model: FittedModel,
    out_dir: str | Path,
    target: float | None = None,
    optimum: ArrayLike | None = None,
) -> list[Path]:
    """All diagnostic plots of a model, and contour + surface plots for every factor pair
    among its first-order factors, written to ``out_dir``."""
    out = Path(out_dir)
    files = [
        predicted_vs_actual(model, out / "predicted_vs_actual.png"),
        residual_normal_plot(model, out / "residuals_normal.png"),
        residuals_vs_predicted(model, out / "residuals_vs_predicted.png"),
        residuals_vs_run(model, out / "residuals_vs_run.png"),
    ]
    if model.df_resid > 0 and len(model.terms) > 1:
        files.append(pareto_chart(model, out / "pareto.png"))
        files.append(half_normal_plot(model, out / "half_normal.png"))
    in_model = sorted({j for t in sort_terms(model.terms) for j, e in enumerate(t) if e})
    for a in range(len(in_model)):
        for b in range(a + 1, len(in_model)):
            i, j = in_model[a], in_model[b]
            tag = f"{LETTERS[i]}{LETTERS[j]}"
            files.append(
                contour_plot(
                    model, out / f"contour_{tag}.png", (i, j), target=target, optimum=optimum
                )
            )
            files.append(
                surface_plot(
                    model, out / f"surface_{tag}.png", (i, j), target=target, optimum=optimum
                )
            )
    return files

"""Figures of a Bayesian calibration (matplotlib, headless): surrogate slices, the equivalent
set, convergence. Each ``*_figure`` returns a Figure; :func:`save_all` writes PNGs."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from engine.calib.bayes import BayesCalibration, BayesResult  # noqa: E402


def _pair(cal: BayesCalibration, result: BayesResult) -> tuple[int, int]:
    """The two factors with the largest main effects (first target)."""
    name = cal.targets[0].name
    ranges = [fe["main_effect_range"][name] for fe in result.factor_effects]
    order = np.argsort(ranges)[::-1]
    return (int(order[0]), int(order[1])) if cal.k > 1 else (0, 0)


def slices_figure(cal: BayesCalibration, result: BayesResult, target: str | None = None,
                  pair: tuple[int, int] | None = None, n: int = 60) -> Figure:
    """Posterior mean and sd of one target's response and the probability map (all targets)
    over two factors, the others at the recommended point, with the target's tolerance band
    and the runs made."""
    t = next(x for x in cal.targets if target in (None, x.name))
    if cal.k == 1:
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        g = np.linspace(-1, 1, 200)[:, None]
        mu, sd = cal.surrogates()[t.name].predict(g)
        xs = cal.factors[0].to_natural(g[:, 0])
        ax.plot(xs, mu, "k-")
        ax.fill_between(xs, mu - 2 * sd, mu + 2 * sd, alpha=0.25)
        ax.axhspan(t.value - t.tolerance, t.value + t.tolerance, color="tab:green", alpha=0.2)
        ax.set_xlabel(cal.factors[0].name)
        ax.set_ylabel(t.name)
        return fig
    i, j = pair or _pair(cal, result)
    base = np.array(result.recommended["coded"], dtype=float)
    g = np.linspace(-1, 1, n)
    gi, gj = np.meshgrid(g, g)
    pts = np.tile(base, (n * n, 1))
    pts[:, i], pts[:, j] = gi.ravel(), gj.ravel()
    mu, sd = cal.surrogates()[t.name].predict(pts)
    prob = cal.probability(pts)
    xi, xj = cal.factors[i].to_natural(gi), cal.factors[j].to_natural(gj)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.4))
    for ax, z, title in ((axes[0], mu, f"posterior mean of {t.name}"),
                         (axes[1], sd, f"posterior sd of {t.name}"),
                         (axes[2], prob, "P(every target within tolerance)")):
        levels = np.linspace(0, 1, 21) if z is prob else 20
        cs = ax.contourf(xi, xj, z.reshape(n, n), levels=levels, cmap="viridis")
        fig.colorbar(cs, ax=ax)
        ax.contour(xi, xj, mu.reshape(n, n), levels=[t.value - t.tolerance, t.value,
                                                      t.value + t.tolerance],
                   colors=["w", "r", "w"], linestyles=["--", "-", "--"])
        x, _ = cal._arrays()
        if len(x):
            ax.plot(cal.factors[i].to_natural(x[:, i]), cal.factors[j].to_natural(x[:, j]),
                    "k.", ms=6, label="runs (projected)")
        rp = result.recommended["point"]
        ax.plot(rp[cal.factors[i].name], rp[cal.factors[j].name], "r*", ms=14,
                label="recommended")
        ax.set_xlabel(cal.factors[i].name)
        ax.set_ylabel(cal.factors[j].name)
        ax.set_title(title, fontsize=10)
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle("slice through the recommended point; target (red) +- tolerance (white)",
                 fontsize=10)
    return fig


def equivalent_set_figure(result: BayesResult | Mapping[str, Any],
                          reference: Mapping[str, float] | None = None) -> Figure:
    """Pairwise scatter of the sample of equivalent settings, the recommended point (red star)
    and, when given, a reference (e.g. the directly measured values, black cross)."""
    r = result.to_dict() if isinstance(result, BayesResult) else dict(result)
    names = [f["name"] for f in r["factors"]]
    sample = np.array([[s[n] for n in names] for s in r["sample"]]).reshape(-1, len(names))
    k = len(names)
    fig, axes = plt.subplots(k, k, figsize=(2.6 * k + 1, 2.6 * k + 1), squeeze=False)
    rec = r["recommended"]["point"]
    lims = [(f["low"], f["high"]) for f in r["factors"]]
    for a in range(k):
        for b in range(k):
            ax = axes[a][b]
            if a == b:
                ax.hist(sample[:, a], bins=20, range=lims[a], color="tab:blue", alpha=0.7)
                ax.axvline(rec[names[a]], color="r")
            elif a > b:
                ax.plot(sample[:, b], sample[:, a], ".", ms=3, alpha=0.4)
                ax.plot(rec[names[b]], rec[names[a]], "r*", ms=12)
                if reference is not None and names[a] in reference and names[b] in reference:
                    ax.plot(reference[names[b]], reference[names[a]], "kx", ms=10, mew=2)
                ax.set_xlim(lims[b])
                ax.set_ylim(lims[a])
            else:
                ax.axis("off")
            if a == k - 1:
                ax.set_xlabel(names[b], fontsize=8)
            if b == 0 and a > 0:
                ax.set_ylabel(names[a], fontsize=8)
    fig.suptitle(f"settings that match the target(s): sample of {len(sample)} drawn "
                 "with probability p(x)", fontsize=10)
    return fig


def convergence_figure(result: BayesResult | Mapping[str, Any]) -> Figure:
    """Per search step, at the recommended point: |predicted - target| and the posterior sd in
    units of the tolerance, with the band the stopping rule works to (the tolerance, or the
    half-width a confirmation resolves at the fitted noise when that is wider: sd must fall to
    half of it), and the probabilities of lying within the tolerance and within the band."""
    r = result.to_dict() if isinstance(result, BayesResult) else dict(result)
    hist = r["history"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    n = [h["n_simulations"] for h in hist]
    for t in r["targets"]:
        rows = [h[t["name"]] for h in hist]
        tol = t["tolerance"]
        ax1.plot(n, [q["distance"] / tol for q in rows], "o-",
                 label=f"|mean - target| / tol ({t['name']})")
        ax1.plot(n, [q["sd"] / tol for q in rows], "s--", label=f"posterior sd / tol ({t['name']})")
        if all("band" in q for q in rows):
            ax1.plot(n, [0.5 * q["band"] / tol for q in rows], ":", color="black",
                     label=f"stop: sd <= band / 2 ({t['name']})")
    ax1.axhline(1.0, color="grey", lw=0.8)
    ax1.set_xlabel("simulations so far")
    ax1.legend(fontsize=8)
    ax2.plot(n, [h["probability"] for h in hist], "o-", label="within the tolerance")
    if all("probability_band" in h for h in hist):
        ax2.plot(n, [h["probability_band"] for h in hist], "s--", label="within the band")
    ax2.axhline(0.9, color="grey", lw=0.8, ls="--")
    ax2.set_ylim(0, 1.02)
    ax2.set_xlabel("simulations so far")
    ax2.set_ylabel("P at the recommended point")
    ax2.legend(fontsize=8)
    return fig


def save_all(cal: BayesCalibration, result: BayesResult, out_dir: str | Path,
             reference: Mapping[str, float] | None = None) -> list[Path]:
    """Write bayes_slices.png, bayes_equivalent_set.png and bayes_convergence.png."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = {"bayes_slices.png": slices_figure(cal, result),
            "bayes_equivalent_set.png": equivalent_set_figure(result, reference),
            "bayes_convergence.png": convergence_figure(result)}
    paths = []
    for name, fig in figs.items():
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        paths.append(out / name)
    return paths

"""Every plot renders headless to a PNG (and through the kind dispatcher the service uses)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.doe import (
    DoeError,
    fit_model,
    nearest_step,
    optimise_to_target,
    plackett_burman,
    plots,
    reduce_backward,
    screening_analysis,
    steepest_ascent,
    study_box_behnken,
)
from engine.doe.study_data import (
    STUDY_ASCENT_START,
    STUDY_ASCENT_STEP,
    STUDY_OPTIMUM,
    STUDY_SCREENING_FACTORS,
)

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def model():
    return reduce_backward(fit_model(study_box_behnken(), "angle", "quadratic"))


def test_model_plots_write_pngs(model, tmp_path):
    opt = optimise_to_target(model, 39.59)
    files = plots.model_plots(model, tmp_path, target=39.59, optimum=opt.coded)
    names = {f.name for f in files}
    assert {
        "predicted_vs_actual.png",
        "residuals_normal.png",
        "residuals_vs_predicted.png",
        "residuals_vs_run.png",
        "pareto.png",
        "half_normal.png",
        "contour_AB.png",
        "surface_AC.png",
        "contour_BC.png",
    } <= names
    for f in files:
        assert f.read_bytes()[:8] == PNG and f.stat().st_size > 5000


def test_screening_and_path_plots(tmp_path):
    d = plackett_burman(STUDY_SCREENING_FACTORS, 12, seed=1)
    y = 40 + 3 * d.coded[:, 3] + np.random.default_rng(0).normal(0, 0.2, 12)
    res = screening_analysis(d, y)
    assert plots.pareto_chart(res, tmp_path / "p.png").read_bytes()[:8] == PNG
    assert plots.half_normal_plot(res, tmp_path / "h.png").read_bytes()[:8] == PNG
    plan = steepest_ascent(
        list(STUDY_ASCENT_START), start=STUDY_ASCENT_START, step_sizes=STUDY_ASCENT_STEP
    )
    angles = [37.1, 39.9, 41.6, 42.8, 43.9, 44.5]
    choice = nearest_step(plan, angles, 39.59)
    out = plots.ascent_path_plot(plan, tmp_path / "path.png", angles, 39.59, choice.step)
    assert out.read_bytes()[:8] == PNG


def test_kind_dispatcher(model):
    for kind in plots.PLOT_KINDS:
        if kind == "path":
            continue
        png = plots.plot_png(
            kind, model=model, target=39.59, optimum=STUDY_OPTIMUM, pair=("A", "C")
        )
        assert png[:8] == PNG, kind
    with pytest.raises(DoeError, match="needs a steepest-ascent plan"):
        plots.plot_figure("path")
    with pytest.raises(DoeError, match="unknown plot"):
        plots.plot_figure("pie", model=model)
    with pytest.raises(DoeError, match="pair"):
        plots.plot_figure("contour", model=model, pair=("A", "A"))

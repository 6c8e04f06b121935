"""The reference study's calibration data (``docs/study.md`` section 4), for examples,
tests and the documentation: the screening ranges, the steepest-ascent path and the 17-run
Box-Behnken design with its stacking angles (degrees)."""

from __future__ import annotations

import numpy as np

from engine.doe.designs import Design
from engine.doe.factors import Factor

#: Physically measured stacking angle (deg), 20 repeats: mean and sd.
STUDY_TARGET_ANGLE = 39.59
STUDY_TARGET_SD = 0.535

#: The eight screening factors X1..X8 with their low/high levels (SI: shear modulus in Pa).
STUDY_SCREENING_FACTORS = [
    Factor("nut.poisson_ratio", 0.1, 0.5),
    Factor("nut.shear_modulus", 5e6, 10e6),
    Factor("nut-nut.restitution", 0.2, 0.5),
    Factor("nut-nut.static_friction", 0.4, 0.9),
    Factor("nut-nut.rolling_friction", 0.3, 0.8),
    Factor("nut-steel.restitution", 0.2, 0.4),
    Factor("nut-steel.static_friction", 0.4, 0.7),
    Factor("nut-steel.rolling_friction", 0.4, 0.6),
]

#: Steepest ascent: start (step 1) and natural step of X4, X5, X6; the others at mid values.
STUDY_ASCENT_START = {
    "nut-nut.static_friction": 0.4,
    "nut-nut.rolling_friction": 0.3,
    "nut-steel.restitution": 0.40,
}
STUDY_ASCENT_STEP = {
    "nut-nut.static_friction": 0.1,
    "nut-nut.rolling_friction": 0.1,
    "nut-steel.restitution": 0.06,
}
STUDY_ASCENT_HOLD = {
    "nut.poisson_ratio": 0.3,
    "nut.shear_modulus": 7.5e6,
    "nut-nut.restitution": 0.35,
    "nut-steel.static_friction": 0.55,
    "nut-steel.rolling_friction": 0.5,
}

#: Box-Behnken factors (step 2 of the path as centre, steps 1 and 3 as low/high).
STUDY_BBD_FACTORS = [
    Factor("nut-nut.static_friction", 0.4, 0.6),
    Factor("nut-nut.rolling_friction", 0.3, 0.5),
    Factor("nut-steel.restitution", 0.40, 0.52),
]

#: The 17 Box-Behnken runs in run order: coded X4, X5, X6 and the angle (deg).
STUDY_BBD_RUNS = np.array(
    [
        [-1, -1, 0, 37.93],
        [1, -1, 0, 41.27],
        [0, 0, 0, 39.95],
        [-1, 0, -1, 37.63],
        [-1, 0, 1, 38.54],
        [1, 0, -1, 43.08],
        [0, -1, 1, 39.56],
        [0, 0, 0, 40.93],
        [0, 0, 0, 40.18],
        [0, -1, -1, 38.27],
        [0, 0, 0, 40.88],
        [0, 1, -1, 39.05],
        [-1, 1, 0, 38.76],
        [1, 0, 1, 43.24],
        [0, 0, 0, 40.29],
        [1, 1, 0, 43.55],
        [0, 1, 1, 40.21],
    ]
)

#: The study's calibrated optimum (natural) and its verification: 5 runs, mean 41.12, sd 1.79.
STUDY_OPTIMUM = {
    "nut-nut.static_friction": 0.50,
    "nut-nut.rolling_friction": 0.36,
    "nut-steel.restitution": 0.42,
}
STUDY_VERIFICATION_MEAN = 41.12
STUDY_VERIFICATION_SD = 1.79


def study_box_behnken() -> Design:
    """The study's Box-Behnken design with its measured angles as response ``angle``."""
    runs = STUDY_BBD_RUNS
    n = runs.shape[0]
    return Design(
        kind="box-behnken",
        factors=list(STUDY_BBD_FACTORS),
        coded=runs[:, :3].astype(float),
        std_order=np.arange(1, n + 1),
        run_order=np.arange(1, n + 1),
        fixed=dict(STUDY_ASCENT_HOLD),
        info={"center": 5, "source": "docs/study.md section 4"},
        responses={"angle": runs[:, 3].astype(float)},
    )

"""Calibration to a target by Bayesian sequential design (pure computation, no service).

:class:`~engine.calib.bayes.BayesCalibration` is an ask/tell object: it proposes settings,
is told the simulated observables, and answers with the set of settings that match the targets
(docs/calibration.md).
"""

from engine.calib.bayes import (
    BayesCalibration,
    BayesResult,
    BayesSettings,
    ConfirmationResult,
    Proposal,
    Target,
    run_calibration,
    t_interval,
)
from engine.calib.surrogate import GPSurrogate, NoiseEstimate

__all__ = ["BayesCalibration", "BayesResult", "BayesSettings", "ConfirmationResult",
           "GPSurrogate", "NoiseEstimate", "Proposal", "Target", "run_calibration",
           "t_interval"]

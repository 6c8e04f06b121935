"""A Gaussian-process surrogate of one noisy response over coded factors in [-1, 1]^k.

The GP is scikit-learn's ``GaussianProcessRegressor`` (Rasmussen & Williams 2006, ch. 2 and 5):
a constant times an anisotropic Matern 5/2 kernel (one length-scale per factor, "automatic
relevance determination"), hyperparameters by maximum marginal likelihood. The response is
standardised before fitting (mean 0, sd 1) and the predictions are returned in response units.

The noise term comes from the data:

- replicates (runs at the same coded point) give the pure-error variance on their pooled
  degrees of freedom, as the response-surface ANOVA's pure error does;
- when at least two replicate groups of 3+ runs exist, Bartlett's test (1937) asks whether their
  variances differ. If they do (p < 0.05) the noise is heteroscedastic: each replicated point gets
  its own variance (shrunk towards the pooled one by their degrees of freedom), the others the
  pooled variance, passed to the GP as a per-point ``alpha``;
- otherwise the noise is one variance, a ``WhiteKernel``: fixed at the pooled pure-error
  variance once the replicates give it on at least ``PURE_ERROR_MIN_DF`` degrees of freedom
  (an unbiased estimate, the one the response-surface ANOVA uses), fitted by maximum likelihood
  together with the kernel before that. The likelihood's estimate runs low on a few runs: it
  reads part of the scatter as a wiggle of the response (docs/calibration.md).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

HETEROSCEDASTIC_P = 0.05
# Coded units; the box is 2 wide. A Matern 5/2 length-scale of 5 keeps a correlation of 0.87
# across the whole box: the response is then nearly flat along that factor. The cap stops the
# maximum-likelihood fit (a plug-in estimate, overconfident with ten-odd runs) from declaring a
# factor flatter than that, which would shrink the posterior sd where no run has been.
LENGTH_SCALE_BOUNDS = (0.05, 5.0)
NOISE_BOUNDS = (1e-6, 1.0)  # variance of the standardised response
# From this many degrees of freedom of pure error on, the noise variance is the replicates'
# pooled variance rather than the likelihood's fit (on an emulator of quick with noise sd 1.94
# the fit read 0.17-1.85 on 6-16 runs; the pooled variance is unbiased, and on 3 df its sd
# lies within 0.34-1.61 times the truth with probability 0.9)
PURE_ERROR_MIN_DF = 3
# The data's mean is not the response's mean level: with noise as large as the response's
# spread the two differ by about noise / sqrt(n). A constant kernel term carries that
# uncertainty into the posterior sd (an unknown constant mean with a normal prior, Rasmussen &
# Williams 2006, sec. 2.7); without it a fit that reads the data as noise around a flat
# response reports a posterior sd near zero everywhere. Its variance is fixed at one
# (standardised units: one response sd), vague against the noise / sqrt(n) the data leave.
MEAN_PRIOR_VAR = 1.0


def one_blas_thread() -> Any:
    """The GP's matrices are tens of rows: BLAS threads only contend for the cores (a fit is
    several times slower with them on a busy machine), so they run on one."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


@dataclass(frozen=True)
class NoiseEstimate:
    """What the data say about the run-to-run scatter (response units)."""

    mode: str  # "homoscedastic" (one WhiteKernel variance) or "heteroscedastic" (per point)
    sd: float  # the model's noise sd (pooled pure error, or ML before the replicates suffice)
    pure_error_sd: float | None  # pooled sd of the replicate groups
    pure_error_df: int
    bartlett_p: float | None  # equal variances across replicate groups (None: not testable)
    group_sd: list[float]  # sd of each replicate group (ddof 1)
    source: str = "likelihood"  # of the homoscedastic variance: "pure error" or "likelihood"

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def replicate_groups(x: NDArray[np.float64], decimals: int = 9) -> list[NDArray[np.intp]]:
    """Indices of the rows of ``x`` (n, k) that share a point, for every point run 2+ times."""
    keys: dict[tuple[float, ...], list[int]] = {}
    for i, row in enumerate(np.round(x, decimals)):
        keys.setdefault(tuple(float(v) for v in row), []).append(i)
    return [np.array(v) for v in keys.values() if len(v) >= 2]


def pure_error(y: NDArray[np.float64],
               groups: list[NDArray[np.intp]]) -> tuple[float | None, int, list[float]]:
    """Pooled replicate variance, its degrees of freedom and each group's sd."""
    ss = sum(float(((y[g] - y[g].mean()) ** 2).sum()) for g in groups)
    df = sum(len(g) - 1 for g in groups)
    sds = [float(y[g].std(ddof=1)) for g in groups]
    return (ss / df if df > 0 else None), df, sds


class GPSurrogate:
    """One response's GP over coded factors. ``fit`` once, then ``predict`` anywhere in the box.

    ``seed`` fixes the optimiser's restarts, so the same data give the same surrogate.
    """

    def __init__(self, k: int, seed: int = 0, n_restarts: int = 3) -> None:
        self.k = int(k)
        self.seed = int(seed)
        self.n_restarts = int(n_restarts)
        self._gp: Any = None
        self._mean = 0.0
        self._scale = 1.0
        self.noise: NoiseEstimate | None = None

    # -- fitting ---------------------------------------------------------------------------
    def fit(self, x: ArrayLike, y: ArrayLike) -> GPSurrogate:
        """``x`` (n, k) coded, ``y`` (n,) response units."""
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

        X = np.atleast_2d(np.asarray(x, dtype=float))
        Y = np.asarray(y, dtype=float).reshape(-1)
        if X.shape != (Y.size, self.k):
            raise ValueError(f"x must be ({Y.size}, {self.k}), got {X.shape}")
        if Y.size < 2 or not np.all(np.isfinite(Y)):
            raise ValueError("the surrogate needs at least 2 finite responses")
        self._mean = float(Y.mean())
        sd = float(Y.std())
        self._scale = sd if sd > 1e-9 else 1.0
        z = (Y - self._mean) / self._scale

        groups = replicate_groups(X)
        var_pe, df_pe, group_sd = pure_error(Y, groups)
        testable = [g for g in groups if len(g) >= 3]
        bartlett_p = None
        if len(testable) >= 2 and all(float(Y[g].var()) > 0 for g in testable):
            bartlett_p = float(stats.bartlett(*[Y[g] for g in testable]).pvalue)
        hetero = bartlett_p is not None and bartlett_p < HETEROSCEDASTIC_P and var_pe is not None

        signal = ConstantKernel(1.0, (1e-3, 1e3)) * Matern(
            length_scale=np.ones(self.k), length_scale_bounds=LENGTH_SCALE_BOUNDS, nu=2.5)
        # the unknown mean level: a constant with a fixed prior variance (one response sd)
        base = signal + ConstantKernel(MEAN_PRIOR_VAR, constant_value_bounds="fixed")
        if hetero:
            assert var_pe is not None
            alpha = np.full(Y.size, var_pe)
            for g in groups:  # each group's variance shrunk towards the pooled one
                dfg = len(g) - 1
                vg = float(Y[g].var(ddof=1))
                alpha[g] = (dfg * vg + df_pe * var_pe) / (dfg + df_pe)
            kernel = base
            alpha_z: NDArray[np.float64] | float = alpha / self._scale**2
        elif var_pe is not None and df_pe >= PURE_ERROR_MIN_DF and var_pe > 0:
            kernel = base + WhiteKernel(var_pe / self._scale**2, noise_level_bounds="fixed")
            alpha_z = 1e-10
        else:
            kernel = base + WhiteKernel(0.1, NOISE_BOUNDS)
            alpha_z = 1e-10
        gp = GaussianProcessRegressor(kernel=kernel, alpha=alpha_z, normalize_y=False,
                                      n_restarts_optimizer=self.n_restarts,
                                      random_state=self.seed)
        with warnings.catch_warnings(), one_blas_thread():
            warnings.simplefilter("ignore")  # hyperparameters at a bound: reported, not fatal
            gp.fit(X, z)
        self._gp = gp
        pooled = not hetero and var_pe is not None and df_pe >= PURE_ERROR_MIN_DF and var_pe > 0
        if hetero or pooled:
            assert var_pe is not None
            noise_sd = math.sqrt(var_pe)
        else:
            noise_sd = math.sqrt(float(gp.kernel_.k2.noise_level)) * self._scale
        self.noise = NoiseEstimate(
            mode="heteroscedastic" if hetero else "homoscedastic", sd=noise_sd,
            pure_error_sd=None if var_pe is None else math.sqrt(var_pe), pure_error_df=df_pe,
            bartlett_p=bartlett_p, group_sd=group_sd,
            source="pure error" if hetero or pooled else "likelihood")
        return self

    # -- reading ---------------------------------------------------------------------------
    def _signal_kernel(self) -> Any:
        """The constant times Matern part of the fitted kernel ``(signal + mean) [+ noise]``."""
        k = self._gp.kernel_
        hetero = self.noise is not None and self.noise.mode == "heteroscedastic"
        return k.k1 if hetero else k.k1.k1

    @property
    def length_scales(self) -> NDArray[np.float64]:
        """Fitted length-scale per factor (coded units)."""
        return np.atleast_1d(np.asarray(self._signal_kernel().k2.length_scale, dtype=float))

    @property
    def signal_sd(self) -> float:
        """Prior sd of the latent response (response units)."""
        return math.sqrt(float(self._signal_kernel().k1.constant_value)) * self._scale

    def predict(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Posterior mean and sd of the *latent* (noise-free) response at ``x`` (m, k) coded.

        The WhiteKernel is part of the fitted kernel, so scikit-learn's predictive sd includes
        it; its variance is taken out here to leave the sd of the mean response.
        """
        if self._gp is None:
            raise RuntimeError("fit the surrogate first")
        X = np.atleast_2d(np.asarray(x, dtype=float))
        with one_blas_thread():
            mu, sd = self._gp.predict(X, return_std=True)
        var = np.asarray(sd, dtype=float) ** 2
        if self.noise is not None and self.noise.mode == "homoscedastic":
            var = var - float(self._gp.kernel_.k2.noise_level)
        var = np.clip(var, 1e-12, None)
        return (np.asarray(mu, dtype=float) * self._scale + self._mean,
                np.sqrt(var) * self._scale)

    def noise_sd_at(self, x: ArrayLike) -> NDArray[np.float64]:
        """Run-to-run sd expected at ``x`` (m, k): the fitted noise (pooled when
        heteroscedastic: new points have no replicates of their own)."""
        X = np.atleast_2d(np.asarray(x, dtype=float))
        assert self.noise is not None
        return np.full(X.shape[0], self.noise.sd)

    def planning_noise_sd(self) -> float:
        """The noise sd to plan a confirmation with: sqrt(E[sigma^2 | the replicates]).

        A confirmation's interval will be as wide as the true noise makes it, not as the fit's
        estimate says. When the noise is the pooled pure error s^2 on df > 2 degrees of
        freedom, the posterior of sigma^2 under the reference prior p(sigma^2) ~ 1/sigma^2 is
        the scaled inverse chi-square (df, s^2), whose mean is df s^2 / (df - 2) (Gelman et
        al., Bayesian Data Analysis, section 3.2): 3 s^2 on 3 df, 1.5 s^2 on 6, 1.2 s^2 on
        12. The plug-in s^2 is unbiased, but its skewed sampling distribution puts it below
        sigma^2 more often than above (on 3 df in 61 % of data sets), and a rule that plans
        on it then asks for a precision the noise forbids (docs/calibration.md). Otherwise
        (the likelihood's estimate, or too few replicates) the fitted sd."""
        assert self.noise is not None
        ne = self.noise
        if ne.source == "pure error" and ne.pure_error_sd is not None and ne.pure_error_df > 2:
            df = ne.pure_error_df
            return float(ne.pure_error_sd * math.sqrt(df / (df - 2)))
        return float(ne.sd)

    def main_effects(self, candidates: NDArray[np.float64], n_levels: int = 9,
                     n_draws: int = 64, quantile: float = 0.9
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Each factor's main effect: the range (max - min, response units) over its levels of
        the mean response averaged over ``candidates`` (m, k) with that factor set to the level.

        Returns (range on the posterior mean, ``quantile`` of the range over ``n_draws`` joint
        posterior draws of the latent response); the second is what "no effect" is judged on,
        so a factor is not declared inert merely because too few runs have explored it.
        """
        levels = np.linspace(-1.0, 1.0, n_levels)
        m = candidates.shape[0]
        mean_range = np.zeros(self.k)
        upper = np.zeros(self.k)
        rng = np.random.default_rng(self.seed)
        for j in range(self.k):
            grid = np.repeat(candidates[None, :, :], n_levels, axis=0)
            grid[:, :, j] = levels[:, None]
            flat = grid.reshape(-1, self.k)
            with one_blas_thread():
                mu, cov = self._gp.predict(flat, return_cov=True)
            if self.noise is not None and self.noise.mode == "homoscedastic":
                cov = cov - float(self._gp.kernel_.k2.noise_level) * np.eye(len(flat))
            # average over the candidates first: the level means are linear in f
            avg = np.kron(np.eye(n_levels), np.full((1, m), 1.0 / m))
            mu_l = avg @ mu * self._scale + self._mean
            cov_l = avg @ cov @ avg.T * self._scale**2
            cov_l = 0.5 * (cov_l + cov_l.T) + 1e-10 * np.eye(n_levels)
            draws = rng.multivariate_normal(mu_l, cov_l, size=n_draws, method="eigh")
            mean_range[j] = float(mu_l.max() - mu_l.min())
            upper[j] = float(np.quantile(draws.max(1) - draws.min(1), quantile))
        return mean_range, upper

"""Bayesian calibration to a target: sequential design on a GP surrogate, ask/tell.

The procedure (docs/calibration.md gives the reasoning):

1. start: the design centre run twice, so that the first fit already sees a replicate, and the
   corners of a two-level orthogonal array (for three factors the half fraction 2^(3-1): the
   extremes of every pair of factors, so a monotone response is bracketed from the start);
   a maximin Latin hypercube fills any start runs left, or serves alone past 23 factors;
2. search, in batches of ``batch_size`` (one run per worker): fit one GP per observable; the
   acquisition is the probability that the mean response lies within the tolerance of the target,
   ``p(x) = prod_j P(|f_j(x) - t_j| < tol_j)`` (the product: the observables' GPs are
   independent); the batch's first point maximises it, each further point maximises it times a
   local penalty ``1 - exp(-d^2 / 2)`` (``d`` the distance to the points already in the batch in
   units of the length-scales, capped at the box width) so that one batch does not run the same
   setting twice. While the replicates' pure error has fewer than ``min_noise_df`` degrees of
   freedom, the batch's best point is run twice instead (the stopping rule rests on the noise,
   and only replicates measure it);
3. stop when more search cannot tell the recommended point apart better than its confirmation
   will: with ``sigma`` the noise sd to plan with (``GPSurrogate.planning_noise_sd``: the
   posterior mean of the noise variance given the replicates, the fitted sd before they
   suffice) and ``n_c`` the confirmation's runs, the confirmation resolves
   ``r = t(1 - alpha/2, n_c - 1) sigma / sqrt(n_c)``; the band is
   ``b = max(tolerance, r)``; stop when every posterior sd at the point is at most ``sd_stop b``
   and P(every mean within its band) >= ``p_stop`` (after at least ``min_search_batches``
   batches), or when the budget leaves just enough runs to confirm. With little noise the
   band is the tolerance and the rule is the plain one;
4. confirmation: ``n_c`` replicates at the recommended point, the fewest from
   ``confirmation_runs`` to ``max_confirmation_runs`` whose half-width at that noise is
   within the tolerance; each observable's mean gets its Student-t interval; the calibration
   is confirmed when every interval covers its target. A failed confirmation returns to the
   search (its runs join the data) while the budget allows. When the noise leaves the
   tolerance unresolved (``r > tolerance``) the result says so, with the noise sd and the runs
   a match to the tolerance would need.

The answer is a set (:class:`BayesResult`): the credible set, the points whose
``(1 - set_alpha)`` posterior interval of every response reaches the target's tolerance band, so
a setting whose true mean lies within the tolerance belongs to it with probability
``1 - set_alpha`` (pointwise, Bonferroni over observables); a sample of settings drawn with
probability proportional to ``p(x)`` over the box (the posterior of the setting given that the
test is matched, under a uniform prior), its spread per factor; one recommended point by a
stated rule; and the factors reported as having no effect: those whose main effect (its range
across the factor's levels, averaged over the others) stays below the tolerance in 90 % of the
posterior's draws: moving such a factor across its whole range cannot, by itself, take the
response out of the tolerance band.

The object holds no simulator: :meth:`BayesCalibration.ask` returns the next settings to run
and :meth:`BayesCalibration.tell` records what they gave. ``ask`` is a pure function of the
settings and the runs told so far, so a service can rebuild the object from stored runs at any
time and get the same proposals.

Why this module is longer than 500 lines: ``BayesCalibration`` is one method whose steps (the
surrogate fit, the proposals, the stopping rule, the equivalent set) share its state; its
records and ``run_calibration`` sit beside it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats
from scipy.stats import qmc

from engine.calib.surrogate import GPSurrogate
from engine.doe.confirm import confirmation_half_width
from engine.doe.designs import latin_hypercube
from engine.doe.factors import Factor, as_factors
from engine.doe.jsonsafe import json_safe

PURPOSES = ("start", "search", "confirmation")


@dataclass(frozen=True)
class Target:
    """One observable to match: its name, the measured value and the tolerance (half-width,
    same units) within which a simulated mean counts as matching."""

    name: str
    value: float
    tolerance: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.value) and self.tolerance > 0):
            raise ValueError(f"{self.name}: give a finite target and a positive tolerance")


@dataclass(frozen=True)
class BayesSettings:
    n_start: int | None = None  # default: the centre twice and a two-level array (start_size)
    centre_runs: int = 2  # replicates of the centre in the start
    batch_size: int = 2
    max_simulations: int = 24  # every run counts, confirmations included
    confirmation_runs: int = 3  # the fewest a confirmation has
    # more when the noise asks for it: 5 runs halve a 3-run interval (half-width 2.48 sigma ->
    # 1.24 sigma: the t quantile falls from 4.30 to 2.78); halving it again takes 13 runs, more
    # than half of a 24-run budget
    max_confirmation_runs: int = 5
    p_stop: float = 0.9
    sd_stop: float = 0.5  # posterior sd at the point <= sd_stop * the resolvable band
    # the start's noise rests on one replicate pair (1 df): a chance close pair makes the fit
    # nearly noise-free and over-confident, so at least one search batch comes before a stop
    min_search_batches: int = 1
    # the stopping rule needs the noise sd: below 3 df of pure error the batch replicates its
    # best point. On 1 df the estimate is below half the true sd with probability 0.38 (the
    # search then chases a precision the noise forbids); on 3 df, 0.14
    min_noise_df: int = 3
    alpha: float = 0.05  # confirmation interval: 100 (1 - alpha) %
    set_alpha: float = 0.1  # credible set at 90 %
    n_candidates: int = 2048
    n_sample: int = 400
    reference: Mapping[str, float] | None = None  # natural; the recommended point's rule
    seed: int = 0

    def start_size(self, k: int) -> int:
        """Runs of the start: ``n_start``, or the centre runs plus the two-level array's
        (k + 3 for k = 1 or 3; 6 for k = 2; 14 for 8 factors), or k + 3 past 23 factors."""
        if self.n_start is not None:
            return self.n_start
        m = two_level_runs(k)
        return self.centre_runs + m if m else k + 3


@dataclass(frozen=True)
class Proposal:
    """One run to make: natural values by factor name, coded values, why, and its batch."""

    point: dict[str, float]
    coded: tuple[float, ...]
    purpose: str
    batch: int

    def to_dict(self) -> dict[str, Any]:
        return {"point": self.point, "coded": list(self.coded), "purpose": self.purpose,
                "batch": self.batch}


@dataclass(frozen=True)
class Observation:
    coded: tuple[float, ...]
    values: dict[str, float]
    purpose: str
    batch: int


@dataclass
class ConfirmationResult:
    point: dict[str, float]
    n: int
    batch: int
    per_target: dict[str, dict[str, float]]  # mean, sd, low, high, target, covered
    confirmed: bool

    def to_dict(self) -> dict[str, Any]:
        return json_safe(dict(self.__dict__))


@dataclass
class BayesResult:
    """The answer: status, the recommended point, the equivalent set, diagnostics."""

    status: str  # "confirmed", "not confirmed", "running"
    factors: list[dict[str, Any]]
    targets: list[dict[str, Any]]
    n_simulations: int
    recommended: dict[str, Any]
    equivalent_set: dict[str, Any]
    factor_effects: list[dict[str, Any]]
    noise: dict[str, Any]
    confirmations: list[ConfirmationResult]
    history: list[dict[str, Any]]
    sample: list[dict[str, float]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    # per target: noise sd, the confirmation's runs and half-width, the stopping band, whether
    # the tolerance is resolved and the runs a match to it would need
    resolution: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def confirmed(self) -> bool:
        return self.status == "confirmed"

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["confirmations"] = [c.to_dict() for c in self.confirmations]
        return json_safe(d)

    def to_text(self) -> str:
        rec = self.recommended
        lines = [f"Bayesian calibration: {self.status} after {self.n_simulations} simulations"]
        for t in self.targets:
            lines.append(f"  target {t['name']} = {t['value']:g} +- {t['tolerance']:g}")
        lines.append(f"Recommended point ({rec['rule']}), P(within tolerance) "
                     f"{rec['probability']:.3f}:")
        for name, v in rec["point"].items():
            lines.append(f"  {name} = {v:.4g}")
        for name, m in rec["predicted"].items():
            lines.append(f"  predicted {name} {m['mean']:.3f} (sd {m['sd']:.3f})")
        es = self.equivalent_set
        lines.append(f"Equivalent set: {100 * es['level']:g} % credible set covers "
                     f"{100 * es['box_fraction']:.1f} % of the box; sample of {es['n_sample']} "
                     "settings drawn with probability p(x):")
        lines.append(f"  {'factor':<28}{'mean':>10}{'sd':>10}{'5 %':>10}{'95 %':>10}"
                     f"{'set min':>10}{'set max':>10}")
        for name, s in es["spread"].items():
            lines.append(f"  {name:<28}{s['mean']:>10.4g}{s['sd']:>10.3g}{s['q05']:>10.4g}"
                         f"{s['q95']:>10.4g}{s['set_min']:>10.4g}{s['set_max']:>10.4g}")
        lines.append("Factor effects (main-effect range: posterior mean, 90 % upper; "
                     "length-scale, coded):")
        for fe in self.factor_effects:
            flag = "  no effect" if fe["no_effect"] else ""
            ls = ", ".join(f"{v:.3g}" for v in fe["length_scale"].values())
            rg = ", ".join(f"{v:.3g}/{u:.3g}" for v, u in zip(
                fe["main_effect_range"].values(), fe["main_effect_range_q90"].values(),
                strict=True))
            lines.append(f"  {fe['name']:<28} range {rg}; length-scale {ls}{flag}")
        for name, n in self.noise.items():
            pe = n.get("pure_error_sd")
            lines.append(f"Noise {name}: {n['mode']}, sd {n['sd']:.3f}" + (
                f" (replicates: sd {pe:.3f} on {n['pure_error_df']} df)" if pe else ""))
        for c in self.confirmations:
            lines.append(f"Confirmation (batch {c.batch}, {c.n} runs): "
                         + ("confirmed" if c.confirmed else "not confirmed"))
            for name, r in c.per_target.items():
                lines.append(f"  {name}: mean {r['mean']:.3f}, sd {r['sd']:.3f}, "
                             f"{100 * (1 - r['alpha']):g} % interval [{r['low']:.3f}, "
                             f"{r['high']:.3f}] vs target {r['target']:g}")
        for name, r in self.resolution.items():
            lines.append(f"Resolution {name}: noise sd {r['noise_sd']:.3g} (to plan with: "
                         f"{r.get('planning_noise_sd', r['noise_sd']):.3g}); a "
                         f"{r['confirmation_runs']}-run confirmation resolves +-"
                         f"{r['half_width']:.3g} against the tolerance {r['tolerance']:g} "
                         f"(a match to it needs about {r['runs_needed']} runs)")
        lines += [f"Warning: {w}" for w in self.warnings]
        return "\n".join(lines)


#: Run counts of the saturated two-level orthogonal arrays used for a start: Sylvester's
#: Hadamard matrices (2, 4, 8, 16) and the Plackett-Burman designs (12, 20, 24).
TWO_LEVEL_RUNS = (2, 4, 8, 12, 16, 20, 24)


def two_level_runs(k: int) -> int | None:
    """Rows of the smallest two-level orthogonal array with ``k`` factor columns (None past
    23 factors)."""
    return next((m for m in TWO_LEVEL_RUNS if m >= k + 1), None)


def two_level_array(k: int, seed: int = 0) -> NDArray[np.float64] | None:
    """A resolution III two-level orthogonal array for ``k`` factors: the corners of the box,
    every factor at -1 and +1 equally often and every column orthogonal to the others (for
    k = 3: the half fraction 2^(3-1), four corners of which every pair of factors shows all
    four combinations). Each column's sign is drawn from ``seed``, which picks one of the
    array's equivalent fractions. None past 23 factors."""
    m = two_level_runs(k)
    if m is None:
        return None
    if m & (m - 1) == 0:  # a power of two
        from scipy.linalg import hadamard

        a = hadamard(m).astype(float)[:, 1:k + 1]
    else:
        from engine.doe.designs import plackett_burman_matrix

        a = plackett_burman_matrix(m)[:, :k]
    signs = np.where(np.random.default_rng(seed).random(k) < 0.5, -1.0, 1.0)
    return a * signs


def t_interval(values: Sequence[float], alpha: float = 0.05) -> tuple[float, float, float, float]:
    """Mean, sd (ddof 1) and the Student-t ``100 (1 - alpha)`` % interval of the mean."""
    v = np.asarray(values, dtype=float)
    mean = float(v.mean())
    if v.size < 2:
        return mean, math.nan, -math.inf, math.inf
    sd = float(v.std(ddof=1))
    half = confirmation_half_width(sd, v.size, alpha)
    return mean, sd, mean - half, mean + half


def runs_to_resolve(noise_sd: float, tolerance: float, alpha: float = 0.05) -> int:
    """Fewest replicates whose interval half-width (:func:`confirmation_half_width`) is within
    ``tolerance``. The normal quantile bounds it from below; the t quantile only adds runs."""
    z = float(stats.norm.ppf(1 - alpha / 2))
    n0 = max(2, math.ceil((z * noise_sd / tolerance) ** 2))
    n = np.arange(n0, n0 + 64)
    ok = np.flatnonzero(stats.t.ppf(1 - alpha / 2, n - 1) * noise_sd / np.sqrt(n) <= tolerance)
    return int(n[ok[0]]) if ok.size else int(n[-1])


def within_probability(mu: NDArray[np.float64], sd: NDArray[np.float64],
                       target: Target) -> NDArray[np.float64]:
    """P(|f - t| < tol) for f ~ N(mu, sd^2)."""
    hi = stats.norm.cdf((target.value + target.tolerance - mu) / sd)
    lo = stats.norm.cdf((target.value - target.tolerance - mu) / sd)
    return np.clip(hi - lo, 0.0, 1.0)


class BayesCalibration:
    """Ask/tell Bayesian calibration of ``factors`` (natural ranges) against ``targets``."""

    def __init__(self, factors: Sequence[Factor], targets: Sequence[Target],
                 settings: BayesSettings | None = None) -> None:
        self.factors = as_factors(factors)
        self.targets = list(targets)
        if not self.targets:
            raise ValueError("give at least one target")
        if len({t.name for t in self.targets}) != len(self.targets):
            raise ValueError("targets must have distinct names")
        self.settings = settings or BayesSettings()
        self.k = len(self.factors)
        s = self.settings
        if s.batch_size < 1 or s.confirmation_runs < 2:
            raise ValueError("batch_size >= 1 and confirmation_runs >= 2 (an interval needs 2)")
        if s.max_simulations < self.settings.start_size(self.k) + s.confirmation_runs:
            raise ValueError("max_simulations must allow the start design and a confirmation")
        self.observations: list[Observation] = []
        self._fit_cache: tuple[int, dict[str, GPSurrogate]] | None = None
        self._round_sizes: dict[int, int] = {}  # confirmation batch -> its number of runs
        sob = qmc.Sobol(self.k, scramble=True, seed=s.seed)
        self.candidates = 2.0 * sob.random(s.n_candidates) - 1.0
        self.history: list[dict[str, Any]] = []

    # -- conversions -----------------------------------------------------------------------
    def natural(self, coded: Sequence[float] | NDArray[np.float64]) -> dict[str, float]:
        return {f.name: float(f.to_natural(float(c))) for f, c in zip(self.factors, coded,
                                                                      strict=True)}

    def coded(self, point: Mapping[str, float]) -> tuple[float, ...]:
        return tuple(float(f.to_coded(float(point[f.name]))) for f in self.factors)

    def _proposal(self, coded: Sequence[float] | NDArray[np.float64], purpose: str,
                  batch: int) -> Proposal:
        c = tuple(float(np.clip(v, -1.0, 1.0)) for v in coded)
        return Proposal(self.natural(c), c, purpose, batch)

    # -- data ------------------------------------------------------------------------------
    def start_design(self) -> NDArray[np.float64]:
        """The start's coded points: the centre ``centre_runs`` times, then the corners of a
        two-level orthogonal array (:func:`two_level_array`, its columns' signs drawn by the
        seed), then a maximin LHS for any runs left. Without room for the array, the LHS
        alone."""
        s = self.settings
        n = s.start_size(self.k)
        nc = s.centre_runs
        rest = max(n - nc, 0)
        corners = two_level_array(self.k, s.seed)
        if corners is None or len(corners) > rest:
            corners = np.zeros((0, self.k))
        n_lhs = rest - len(corners)
        parts = [np.zeros((nc, self.k)), corners]
        if n_lhs > 0:
            if all(f.known for f in self.factors):
                lhs = latin_hypercube(self.factors, n_runs=max(n_lhs, 2), seed=s.seed,
                                      candidates=200).coded
            else:  # engine.doe's designs make parameter sets, so they need engine names
                lhs = 2.0 * qmc.LatinHypercube(self.k, optimization="random-cd",
                                               seed=s.seed).random(max(n_lhs, 2)) - 1.0
            parts.append(lhs[:n_lhs])
        return np.vstack(parts)[:n]

    def tell(self, proposal: Proposal | Mapping[str, Any],
             values: Mapping[str, float]) -> None:
        """Record one run: its proposal (or ``{"coded"|"point", "purpose", "batch"}``) and
        the observables it gave (every target's name)."""
        if isinstance(proposal, Proposal):
            coded, purpose, batch = proposal.coded, proposal.purpose, proposal.batch
        else:
            coded = tuple(proposal["coded"]) if "coded" in proposal else self.coded(
                proposal["point"])
            purpose, batch = str(proposal.get("purpose", "search")), int(proposal.get("batch", 0))
        if purpose not in PURPOSES:
            raise ValueError(f"purpose must be one of {PURPOSES}")
        missing = [t.name for t in self.targets if t.name not in values]
        if missing:
            raise ValueError(f"the run lacks {missing[0]!r}")
        vals = {t.name: float(values[t.name]) for t in self.targets}
        if not all(math.isfinite(v) for v in vals.values()):
            raise ValueError("observables must be finite numbers")
        self.observations.append(Observation(tuple(float(c) for c in coded), vals, purpose,
                                             batch))

    def _arrays(self) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
        x = np.array([o.coded for o in self.observations], dtype=float).reshape(-1, self.k)
        ys = {t.name: np.array([o.values[t.name] for o in self.observations]) for t in
              self.targets}
        return x, ys

    def _fit(self, observations: Sequence[Observation]) -> dict[str, GPSurrogate]:
        x = np.array([o.coded for o in observations], dtype=float).reshape(-1, self.k)
        return {t.name: GPSurrogate(self.k, seed=self.settings.seed).fit(
            x, np.array([o.values[t.name] for o in observations])) for t in self.targets}

    def surrogates(self) -> dict[str, GPSurrogate]:
        """One fitted GP per target (cached until the next ``tell``)."""
        n = len(self.observations)
        if self._fit_cache is not None and self._fit_cache[0] == n:
            return self._fit_cache[1]
        fitted = self._fit(self.observations)
        self._fit_cache = (n, fitted)
        return fitted

    def posterior(self, coded: NDArray[np.float64]) -> dict[str, tuple[NDArray[np.float64],
                                                                       NDArray[np.float64]]]:
        return {name: gp.predict(coded) for name, gp in self.surrogates().items()}

    def probability(self, coded: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint P(every mean response within its tolerance) at coded points (m, k)."""
        post = self.posterior(coded)
        p = np.ones(np.atleast_2d(coded).shape[0])
        for t in self.targets:
            p = p * within_probability(*post[t.name], t)
        return p

    def in_credible_set(self, coded: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Whether each coded point (m, k) is in the credible set: for every target, the
        ``1 - set_alpha / m_targets`` posterior interval of the mean response reaches the
        tolerance band. A point whose true mean responses all lie within their tolerances is
        then in the set with probability at least ``1 - set_alpha`` (Bonferroni)."""
        post = self.posterior(np.atleast_2d(coded))
        z = float(stats.norm.ppf(1 - self.settings.set_alpha / (2 * len(self.targets))))
        ok = np.ones(np.atleast_2d(coded).shape[0], dtype=bool)
        for t in self.targets:
            mu, sd = post[t.name]
            ok &= (mu + z * sd >= t.value - t.tolerance) & (mu - z * sd <= t.value + t.tolerance)
        return ok

    # -- the recommended point and the stopping rule -----------------------------------------
    def _pool(self) -> NDArray[np.float64]:
        x, _ = self._arrays()
        return np.vstack([self.candidates, x]) if len(x) else self.candidates

    def recommend(self) -> tuple[NDArray[np.float64], str, float]:
        """(coded point, rule, probability). Rule: the most probable setting; with a reference,
        the setting nearest it (coded distance) among those within 0.05 of the largest
        probability, or at least ``p_stop``."""
        pool = self._pool()
        p = self.probability(pool)
        best = int(np.argmax(p))
        ref = self.settings.reference
        if ref is None or not all(f.name in ref for f in self.factors):
            return pool[best], "most probable", float(p[best])
        r = np.clip(np.array(self.coded(ref)), -1.0, 1.0)
        ok = p >= min(float(p[best]) - 0.05, self.settings.p_stop)
        idx = np.flatnonzero(ok)
        i = int(idx[np.argmin(((pool[idx] - r) ** 2).sum(1))])
        return pool[i], "nearest the reference among the most probable", float(p[i])

    def confirmation_size(self, gps: Mapping[str, GPSurrogate], n_done: int) -> int:
        """Runs for a confirmation chosen on the fits ``gps`` after ``n_done`` runs: the fewest,
        from ``confirmation_runs`` up to ``max_confirmation_runs``, whose interval half-width
        at the planning noise (``GPSurrogate.planning_noise_sd``) is within every tolerance
        (the most when none is), and no more than the budget has left."""
        s = self.settings
        n = s.confirmation_runs
        while n < max(s.confirmation_runs, s.max_confirmation_runs) and any(
                confirmation_half_width(gps[t.name].planning_noise_sd(), n,
                                        s.alpha) > t.tolerance for t in self.targets):
            n += 1
        return min(n, s.max_simulations - n_done)

    def resolution(self, gps: Mapping[str, GPSurrogate], n_runs: int) -> dict[str, dict[str, Any]]:
        """What an ``n_runs`` confirmation can resolve, per target: the fitted noise sd, the
        noise sd to plan with (``GPSurrogate.planning_noise_sd``), the interval's half-width
        at the latter, the band the stopping rule uses (the larger of the tolerance and that
        half-width) and the runs a match to the tolerance would need."""
        out = {}
        for t in self.targets:
            sd = float(gps[t.name].noise_sd_at(np.zeros((1, self.k)))[0])
            plan = gps[t.name].planning_noise_sd()
            half = confirmation_half_width(plan, n_runs, self.settings.alpha)
            out[t.name] = {"noise_sd": sd, "planning_noise_sd": plan,
                           "confirmation_runs": n_runs, "half_width": half,
                           "tolerance": t.tolerance, "band": max(t.tolerance, half),
                           "resolvable": bool(half <= t.tolerance),
                           "runs_needed": runs_to_resolve(plan, t.tolerance,
                                                          self.settings.alpha)}
        return out

    def _status_at(self, x: NDArray[np.float64], n_runs: int,
                   gps: Mapping[str, GPSurrogate] | None = None
                   ) -> tuple[float, dict[str, tuple[float, float]], bool, float,
                              dict[str, dict[str, Any]]]:
        """At the coded point ``x``: P(within tolerance), the posterior (mean, sd) per target,
        whether the stopping rule holds with an ``n_runs`` confirmation, P(within the band)
        and the resolution, on the fits ``gps`` (default: to every run). The rule: every
        posterior sd at most ``sd_stop`` times its band and P(every mean within its band) at
        least ``p_stop``."""
        gps = self.surrogates() if gps is None else gps
        post = {name: gp.predict(x[None, :]) for name, gp in gps.items()}
        res = self.resolution(gps, n_runs)
        p, p_band = 1.0, 1.0
        pred = {}
        sd_ok = True
        for t in self.targets:
            mu, sd = post[t.name]
            band = res[t.name]["band"]
            p *= float(within_probability(mu, sd, t)[0])
            p_band *= float(within_probability(mu, sd, Target(t.name, t.value, band))[0])
            pred[t.name] = (float(mu[0]), float(sd[0]))
            sd_ok = sd_ok and float(sd[0]) <= self.settings.sd_stop * band
        return p, pred, bool(p_band >= self.settings.p_stop and sd_ok), p_band, res

    # -- asking ----------------------------------------------------------------------------
    def _confirmation_rounds(self) -> list[list[Observation]]:
        rounds: dict[int, list[Observation]] = {}
        for o in self.observations:
            if o.purpose == "confirmation":
                rounds.setdefault(o.batch, []).append(o)
        return [rounds[b] for b in sorted(rounds)]

    def _round_size(self, runs: list[Observation]) -> int:
        """The runs the confirmation round ``runs`` was asked for: chosen, as ``ask`` chose
        it, on the fit to the runs before that round (a rebuilt object gets the same)."""
        b = runs[0].batch
        if b not in self._round_sizes:
            before = [o for o in self.observations if o.batch < b]
            self._round_sizes[b] = self.confirmation_size(self._fit(before), len(before))
        return self._round_sizes[b]

    def _asked_by_the_rule(self, runs: list[Observation]) -> bool:
        """Whether the stopping rule held when the confirmation round ``runs`` was asked (on
        the fit to the runs before it), rather than the budget forcing it."""
        b = runs[0].batch
        before = [o for o in self.observations if o.batch < b]
        return self._status_at(np.array(runs[0].coded), len(runs), self._fit(before))[2]

    def _next_batch(self) -> int:
        return 1 + max((o.batch for o in self.observations), default=-1)

    def confirmation_of(self, runs: list[Observation]) -> ConfirmationResult:
        per: dict[str, dict[str, float]] = {}
        ok = True
        for t in self.targets:
            mean, sd, lo, hi = t_interval([o.values[t.name] for o in runs], self.settings.alpha)
            covered = bool(lo <= t.value <= hi)
            ok = ok and covered
            per[t.name] = {"mean": mean, "sd": sd, "low": lo, "high": hi, "target": t.value,
                           "tolerance": t.tolerance, "alpha": self.settings.alpha,
                           "covered": covered}
        return ConfirmationResult(self.natural(runs[0].coded), len(runs), runs[0].batch, per, ok)

    @property
    def n_simulations(self) -> int:
        return len(self.observations)

    def state(self) -> str:
        """start, search, confirmation (a round under way), confirmed or not confirmed."""
        s = self.settings
        if sum(o.purpose == "start" for o in self.observations) < s.start_size(self.k):
            return "start"
        rounds = self._confirmation_rounds()
        if rounds:
            last = rounds[-1]
            last_batch = last[0].batch
            later = any(o.batch > last_batch for o in self.observations)
            if not later:
                if len(last) < self._round_size(last):
                    return "confirmation"
                if self.confirmation_of(last).confirmed:
                    return "confirmed"
        if self.n_simulations + s.confirmation_runs > s.max_simulations:
            return "not confirmed"
        return "search"

    def ask(self) -> list[Proposal]:
        """The next runs (empty when the calibration is finished)."""
        s = self.settings
        st = self.state()
        if st == "start":
            done = sum(o.purpose == "start" for o in self.observations)
            return [self._proposal(c, "start", 0) for c in self.start_design()[done:]]
        if st in ("confirmed", "not confirmed"):
            return []
        if st == "confirmation":
            last = self._confirmation_rounds()[-1]
            return [self._proposal(last[0].coded, "confirmation", last[0].batch)
                    for _ in range(self._round_size(last) - len(last))]
        batch = self._next_batch()
        x_rec, rule, _ = self.recommend()
        n_conf = self.confirmation_size(self.surrogates(), self.n_simulations)
        p_rec, pred, stop, p_band, res = self._status_at(x_rec, n_conf)
        row = self._history_row(x_rec, p_rec, pred, stop, p_band, res)
        if not self.history or self.history[-1]["n_simulations"] != row["n_simulations"]:
            self.history.append(row)  # asking again on the same runs adds no step
        room = s.max_simulations - self.n_simulations - n_conf
        searched = len({o.batch for o in self.observations if o.purpose == "search"})
        if (stop and searched >= s.min_search_batches) or room < 1:
            self._round_sizes[batch] = n_conf
            return [self._proposal(x_rec, "confirmation", batch) for _ in range(n_conf)]
        return [self._proposal(c, "search", batch) for c in self._batch(min(s.batch_size, room))]

    def _warnings(self, status: str, stop: bool, in_set: NDArray[np.bool_],
                  confirmations: list[ConfirmationResult],
                  res: dict[str, dict[str, Any]]) -> list[str]:
        """What the verdict alone would hide: a stop forced by the budget, a tolerance the
        noise leaves unresolved, an empty set, a confirmation interval too wide to tell a
        match from a miss."""
        s = self.settings
        out = []
        if status != "running" and not stop:
            out.append(f"the budget ran out before the stopping rule was met (P of lying "
                       f"within the band below {s.p_stop:g}, or a posterior sd above "
                       f"{s.sd_stop:g} band, when the confirmation was asked)")
        for name, r in res.items():
            if not r["resolvable"]:
                out.append(
                    f"{name}: the noise (sd {r['noise_sd']:.3g}; "
                    f"{r['planning_noise_sd']:.3g} to plan with) leaves the tolerance "
                    f"{r['tolerance']:g} unresolved: a {r['confirmation_runs']}-run "
                    f"confirmation resolves +-{r['half_width']:.3g}, a match to +-"
                    f"{r['tolerance']:g} would need about {r['runs_needed']} confirmation runs "
                    f"(budget {s.max_simulations} in all), so a confirmed result shows "
                    f"agreement to about +-{r['half_width']:.3g}, not a match to the tolerance")
        if not in_set.any():
            out.append("the credible set is empty: no setting in the box is predicted within "
                       "tolerance of every target")
        if confirmations:
            for name, r in confirmations[-1].per_target.items():
                half = 0.5 * (r["high"] - r["low"])
                if r["covered"] and half > 2.0 * r["tolerance"]:
                    out.append(f"{name}: the confirmation interval (half-width {half:.3g}) is "
                               f"more than twice the tolerance ({r['tolerance']:g}); it covers "
                               "the target without showing a match")
        return out

    def _history_row(self, x: NDArray[np.float64], p: float,
                     pred: dict[str, tuple[float, float]], stop: bool, p_band: float,
                     res: dict[str, dict[str, Any]]) -> dict[str, Any]:
        row: dict[str, Any] = {"n_simulations": self.n_simulations, "probability": p,
                               "probability_band": p_band, "stop": stop,
                               "point": self.natural(x)}
        for t in self.targets:
            mu, sd = pred[t.name]
            r = res[t.name]
            row[t.name] = {"distance": abs(mu - t.value), "sd": sd, "mean": mu,
                           "band": r["band"], "noise_sd": r["noise_sd"],
                           "confirmation_runs": r["confirmation_runs"]}
        return row

    def _batch(self, n: int) -> list[NDArray[np.float64]]:
        pool = self.candidates
        p = self.probability(pool)
        scales = np.full(self.k, 2.0)  # a length-scale past the box width counts as the width
        for gp in self.surrogates().values():
            scales = np.minimum(scales, gp.length_scales)
        chosen: list[NDArray[np.float64]] = []
        penalty = np.ones(len(pool))
        replicate = n >= 2 and self.noise_df() < self.settings.min_noise_df
        while len(chosen) < n:
            i = int(np.argmax(p * penalty))
            chosen += [pool[i], pool[i]] if replicate and not chosen else [pool[i]]
            d2 = (((pool - pool[i]) / scales) ** 2).sum(1)
            penalty = penalty * (1.0 - np.exp(-0.5 * d2))
        return chosen[:n]

    def noise_df(self) -> int:
        """Degrees of freedom of the replicates' pure error (the fewest over the targets)."""
        return min(gp.noise.pure_error_df if gp.noise else 0
                   for gp in self.surrogates().values())

    # -- the answer ------------------------------------------------------------------------
    def result(self) -> BayesResult:
        s = self.settings
        st = self.state()
        status = st if st in ("confirmed", "not confirmed") else "running"
        x_rec, rule, _ = self.recommend()
        rounds = [r for r in self._confirmation_rounds() if len(r) >= self._round_size(r)]
        confirmations = [self.confirmation_of(r) for r in rounds]
        if status == "confirmed":  # the answer is the setting the confirmation verified
            x_rec, rule = np.array(rounds[-1][0].coded), "the confirmed point"
        n_conf = confirmations[-1].n if confirmations else self.confirmation_size(
            self.surrogates(), 0)
        p_rec, pred, stop, p_band, res = self._status_at(x_rec, n_conf)
        pool = self.candidates  # uniform over the box: the prior of the sample and the set
        p = self.probability(pool)
        in_set = self.in_credible_set(pool)
        rng = np.random.default_rng(s.seed)
        sample_idx = rng.choice(len(pool), size=s.n_sample, p=p / p.sum()) if p.sum() > 0 \
            else np.array([], dtype=int)
        natural_pool = np.column_stack([f.to_natural(pool[:, j]) for j, f in
                                        enumerate(self.factors)])
        spread = {}
        for j, f in enumerate(self.factors):
            v = natural_pool[sample_idx, j]
            members = natural_pool[in_set, j]
            spread[f.name] = {
                "mean": float(v.mean()) if v.size else math.nan,
                "sd": float(v.std(ddof=1)) if v.size > 1 else math.nan,
                "q05": float(np.quantile(v, 0.05)) if v.size else math.nan,
                "q95": float(np.quantile(v, 0.95)) if v.size else math.nan,
                "set_min": float(members.min()) if members.size else math.nan,
                "set_max": float(members.max()) if members.size else math.nan}
        gps = self.surrogates()
        effects = []
        ranges = {t.name: gps[t.name].main_effects(self.candidates[:24]) for t in self.targets}
        for j, f in enumerate(self.factors):
            rng_j = {t.name: float(ranges[t.name][0][j]) for t in self.targets}
            up_j = {t.name: float(ranges[t.name][1][j]) for t in self.targets}
            ls = {t.name: float(gps[t.name].length_scales[j]) for t in self.targets}
            no_effect = all(up_j[t.name] < t.tolerance for t in self.targets)
            effects.append({"name": f.name, "main_effect_range": rng_j,
                            "main_effect_range_q90": up_j, "length_scale": ls,
                            "no_effect": no_effect})
        if rounds:  # the rule is judged when the last confirmation was asked, not after it
            stop = self._asked_by_the_rule(rounds[-1])
        return BayesResult(
            warnings=self._warnings(status, stop, in_set, confirmations, res),
            resolution=res,
            status=status, factors=[f.to_dict() for f in self.factors],
            targets=[t.__dict__.copy() for t in self.targets],
            n_simulations=self.n_simulations,
            recommended={"point": self.natural(x_rec), "coded": list(map(float, x_rec)),
                         "rule": rule, "probability": p_rec,
                         "predicted": {n: {"mean": m, "sd": d} for n, (m, d) in pred.items()}},
            equivalent_set={"level": 1 - s.set_alpha, "box_fraction": float(in_set.mean()),
                            "n_sample": int(sample_idx.size), "spread": spread,
                            "members": int(in_set.sum())},
            factor_effects=effects,
            noise={n: gp.noise.to_dict() for n, gp in gps.items() if gp.noise is not None},
            confirmations=confirmations,
            history=list(self.history),
            sample=[{f.name: float(natural_pool[i, j]) for j, f in enumerate(self.factors)}
                    for i in sample_idx],
        )


Simulator = Callable[[Mapping[str, float], int], Mapping[str, float]]
"""A simulator callback: (natural values by factor name, seed) -> observables by name."""


def run_calibration(calibration: BayesCalibration, simulator: Simulator, seed: int = 0,
                    on_batch: Callable[[list[Proposal], list[Mapping[str, float]]], None]
                    | None = None) -> BayesResult:
    """Drive ``calibration`` in-process: run each batch through ``simulator`` (run i gets seed
    ``seed + i``) until it asks for nothing more; return its result."""
    while True:
        batch = calibration.ask()
        if not batch:
            return calibration.result()
        outs = []
        for prop in batch:
            out = simulator(prop.point, seed + calibration.n_simulations)
            calibration.tell(prop, out)
            outs.append(out)
        if on_batch is not None:
            on_batch(batch, outs)

"""Experimental designs: the coded matrix, its run order and the engine parameter sets it makes.

Constructors (all return :class:`Design`, rows in run order):

- :func:`plackett_burman` -- Plackett & Burman (1946) cyclic two-level screening designs, 12, 20
  or 24 runs; unused columns are kept as ``dummy`` columns.
- :func:`box_behnken` -- Box & Behnken (1960), 3 to 7 factors.
- :func:`central_composite` -- Box & Wilson; face-centred (alpha = 1), rotatable
  (alpha = n_F^(1/4), Montgomery eq. 11.22) or inscribed.
- :func:`full_factorial`, :func:`fractional_factorial` -- two-level (or L-level) factorials;
  fractions from standard minimum-aberration generators (Montgomery Table 8.14) or given ones.
- :func:`latin_hypercube` -- McKay, Beckman & Conover (1979), maximin among random candidates.

Every constructor takes ``replicates`` (copies of the whole design, centre points included),
``seed`` (``None`` keeps the standard order; an integer randomises the run order, reproducibly)
and ``fixed`` (values of the parameters that are not factors; the engine defaults fill the rest).

Why this module is long: every constructor returns the one :class:`Design` record and
shares its helpers (coding, run order, point types, fixed values); apart, each would reach
into the others' internals.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from engine.doe.errors import DoeError
from engine.doe.factors import (
    LETTERS,
    Factor,
    as_factors,
    factor_label,
    natural_matrix,
    require_engine_names,
)
from engine.doe.jsonsafe import json_safe
from engine.doe.jsonsafe import tidy as _clean
from engine.params import (
    DEFAULT_PARAMETERS,
    PARAMETER_SPECS,
    ParameterError,
    validate_parameters,
)

DESIGN_KINDS = (
    "plackett-burman",
    "box-behnken",
    "central-composite",
    "full-factorial",
    "fractional-factorial",
    "latin-hypercube",
    "custom",
)


@dataclass(eq=False)
class Design:
    """A design: factors, the coded matrix in run order, and what the runs hold fixed.

    Attributes
    ----------
    kind : one of :data:`DESIGN_KINDS`.
    factors : the k factors (column order of ``coded``).
    coded : (n_runs x k) coded levels, rows in run order.
    std_order : (n_runs,) 1-based standard-order number of each row.
    run_order : (n_runs,) 1-based run number of each row (1..n_runs).
    fixed : natural values of the parameters that are not factors.
    dummy : (n_runs x d) coded unused columns (Plackett-Burman) or ``None``.
    point_types : per run, ``factorial``, ``axial``, ``edge``, ``center`` or ``interior``.
    info : construction details (centre points, replicates, seed, alpha, generators...).
    responses : response name -> (n_runs,) values, NaN where not yet measured.
    """

    kind: str
    factors: list[Factor]
    coded: NDArray[np.float64]
    std_order: NDArray[np.int64]
    run_order: NDArray[np.int64]
    fixed: dict[str, float] = field(default_factory=dict)
    dummy: NDArray[np.float64] | None = None
    point_types: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    responses: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.factors = as_factors(self.factors)
        self.coded = np.atleast_2d(np.asarray(self.coded, dtype=float))
        n, k = self.coded.shape
        if k != len(self.factors):
            raise DoeError("coded", f"{k} columns for {len(self.factors)} factors")
        self.std_order = np.asarray(self.std_order, dtype=np.int64).reshape(n)
        self.run_order = np.asarray(self.run_order, dtype=np.int64).reshape(n)
        if self.dummy is not None:
            self.dummy = np.asarray(self.dummy, dtype=float).reshape(n, -1)
        if not self.point_types:
            self.point_types = [_point_type(row) for row in self.coded]
        if len(self.point_types) != n:
            raise DoeError("point_types", f"{len(self.point_types)} entries for {n} runs")
        self.responses = {
            name: np.asarray(v, dtype=float).reshape(n) for name, v in self.responses.items()
        }

    # -- views ---------------------------------------------------------------------------------
    @property
    def n_runs(self) -> int:
        return int(self.coded.shape[0])

    @property
    def k(self) -> int:
        return len(self.factors)

    @property
    def factor_names(self) -> list[str]:
        return [f.name for f in self.factors]

    @property
    def labels(self) -> list[str]:
        """Design-Expert letters A, B, C, ... of the factors."""
        return [factor_label(j) for j in range(self.k)]

    @property
    def natural(self) -> NDArray[np.float64]:
        """(n_runs x k) factor levels in natural (SI) units, run order."""
        return natural_matrix(self.factors, self.coded)

    def runs(self) -> list[dict[str, float]]:
        """Per run, factor name -> natural value."""
        nat = self.natural
        return [
            {f.name: _clean(nat[i, j]) for j, f in enumerate(self.factors)}
            for i in range(self.n_runs)
        ]

    def parameter_sets(self) -> list[dict[str, float]]:
        """Full engine parameter sets (name -> SI float), one per run in run order.

        Factor values override ``fixed``; names in neither take ``engine.params`` defaults.
        Raises :class:`engine.params.ParameterError` for a name or value the engine refuses.
        """
        require_engine_names(self.factors)
        return [validate_parameters({**self.fixed, **run}) for run in self.runs()]

    def response(self, name: str) -> NDArray[np.float64]:
        """The complete (n_runs,) response column ``name``; raises if absent or incomplete."""
        if name not in self.responses:
            have = ", ".join(self.responses) or "none"
            raise DoeError(name, f"no such response column (have: {have})")
        y = self.responses[name]
        missing = [int(r) for r, v in zip(self.run_order, y, strict=True) if not np.isfinite(v)]
        if missing:
            shown = ", ".join(str(m) for m in missing[:8]) + (" ..." if len(missing) > 8 else "")
            raise DoeError(name, f"no value for run(s) {shown}")
        return y.copy()

    def with_response(self, name: str, values: Sequence[float] | NDArray[np.float64]) -> Design:
        """A copy with response column ``name`` set (values in run order)."""
        v = np.asarray(values, dtype=float).reshape(-1)
        if v.shape[0] != self.n_runs:
            raise DoeError(name, f"{v.shape[0]} values for {self.n_runs} runs")
        out = Design.from_dict(self.to_dict())
        out.responses[name] = v
        return out

    def in_std_order(self) -> Design:
        """A copy with rows sorted by standard order (run numbers kept with their rows)."""
        idx = np.argsort(self.std_order, kind="stable")
        return Design(
            kind=self.kind,
            factors=list(self.factors),
            coded=self.coded[idx],
            std_order=self.std_order[idx],
            run_order=self.run_order[idx],
            fixed=dict(self.fixed),
            dummy=None if self.dummy is None else self.dummy[idx],
            point_types=[self.point_types[i] for i in idx],
            info=dict(self.info),
            responses={k: v[idx] for k, v in self.responses.items()},
        )

    # -- records -------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable record (NaN responses become ``None``)."""
        return {
            "kind": self.kind,
            "factors": [f.to_dict() for f in self.factors],
            "labels": self.labels,
            "coded": self.coded.tolist(),
            "natural": self.natural.tolist(),
            "std_order": self.std_order.tolist(),
            "run_order": self.run_order.tolist(),
            "fixed": dict(self.fixed),
            "dummy": None if self.dummy is None else self.dummy.tolist(),
            "point_types": list(self.point_types),
            "info": json_safe(self.info),
            "responses": {
                k: [None if not np.isfinite(x) else float(x) for x in v]
                for k, v in self.responses.items()
            },
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Design:
        try:
            return cls(
                kind=str(d["kind"]),
                factors=[Factor.from_dict(f) for f in d["factors"]],
                coded=np.asarray(d["coded"], dtype=float),
                std_order=np.asarray(d["std_order"], dtype=np.int64),
                run_order=np.asarray(d["run_order"], dtype=np.int64),
                fixed={str(k): float(v) for k, v in (d.get("fixed") or {}).items()},
                dummy=None if d.get("dummy") is None else np.asarray(d["dummy"], dtype=float),
                point_types=list(d.get("point_types") or []),
                info=dict(d.get("info") or {}),
                responses={
                    k: np.array([np.nan if x is None else float(x) for x in v])
                    for k, v in (d.get("responses") or {}).items()
                },
            )
        except KeyError as exc:
            raise DoeError("design", f"missing key {exc.args[0]!r}") from None

    def write_csv(self, path: str | Path, responses: Sequence[str] = ("angle",)) -> Path:
        """Write the run sheet (natural units, run order) with response column(s) to fill."""
        from engine.doe.csvwrite import write_design_csv

        return write_design_csv(self, path, responses=responses)

    def to_text(self, digits: int = 6) -> str:
        """The run sheet as an aligned text table (natural units)."""
        from engine.doe.render import design_table

        return design_table(self, digits=digits)


# ---------------------------------------------------------------------------------------------
# helpers


def _point_type(row: NDArray[np.float64]) -> str:
    a = np.abs(row)
    if np.all(a < 1e-12):
        return "center"
    if np.all(np.isclose(a, 1.0)):
        return "factorial"
    nonzero = a[a > 1e-12]
    if nonzero.size == 1:
        return "axial"
    if np.all(np.isclose(nonzero, 1.0)):
        return "edge"
    return "interior"


def _check_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise DoeError(name, f"must be an integer, got {value!r}")
    v = int(value)
    if v < low or (high is not None and v > high):
        rng = f">= {low}" if high is None else f"between {low} and {high}"
        raise DoeError(name, f"must be {rng}, got {v}")
    return v


def _fixed_values(factors: Sequence[Factor], fixed: Mapping[str, float] | None) -> dict[str, float]:
    """Non-factor parameters: the engine defaults overridden by ``fixed`` (validated)."""
    given = validate_parameters(dict(fixed or {}), complete=False)
    names = {f.name for f in factors}
    for name in given:
        if name in names:
            raise DoeError(name, "is a factor of the design and cannot also be fixed")
    out = {n: v for n, v in DEFAULT_PARAMETERS.items() if n not in names}
    out.update(given)
    return out


def _finish(
    kind: str,
    factors: list[Factor],
    std_coded: NDArray[np.float64],
    *,
    replicates: int,
    seed: int | None,
    fixed: Mapping[str, float] | None,
    info: dict[str, Any],
    dummy: NDArray[np.float64] | None = None,
    point_types: list[str] | None = None,
) -> Design:
    """Replicate, number in standard order, randomise the run order and check the levels."""
    require_engine_names(factors)
    replicates = _check_int("replicates", replicates, 1)
    if seed is not None:
        seed = _check_int("seed", seed, 0)
    coded = np.tile(std_coded, (replicates, 1))
    dum = None if dummy is None else np.tile(dummy, (replicates, 1))
    types = (point_types or [_point_type(r) for r in std_coded]) * replicates
    n = coded.shape[0]
    std = np.arange(1, n + 1)
    # Randomise the run order (Montgomery section 1.3: randomisation guards against
    # time-trend nuisance factors); with seed None the standard order is the run order.
    perm = np.arange(n) if seed is None else np.random.default_rng(seed).permutation(n)
    design = Design(
        kind=kind,
        factors=factors,
        coded=coded[perm],
        std_order=std[perm],
        run_order=np.arange(1, n + 1),
        fixed=_fixed_values(factors, fixed),
        dummy=None if dum is None else dum[perm],
        point_types=[types[i] for i in perm],
        info={**info, "replicates": replicates, "seed": seed},
    )
    # Levels beyond +-1 (rotatable CCD) must still be values the engine accepts.
    nat = design.natural
    for j, f in enumerate(factors):
        spec = PARAMETER_SPECS[f.name]
        for v in (_clean(nat[:, j].min()), _clean(nat[:, j].max())):
            if not spec.low <= v <= spec.high:
                hint = " (axial points lie beyond low/high)" if kind == "central-composite" else ""
                raise ParameterError(
                    f.name,
                    f"design level {v:g}{hint} outside the allowed range "
                    f"[{spec.low:g}, {spec.high:g}]",
                )
    return design


def _yates(levels: Sequence[float], k: int) -> NDArray[np.float64]:
    """All level combinations of k factors, first factor changing fastest (Yates order)."""
    rows = itertools.product(levels, repeat=k)
    return np.array([r[::-1] for r in rows], dtype=float).reshape(-1, k)


def _centers(k: int, n: int) -> NDArray[np.float64]:
    return np.zeros((n, k))


# ---------------------------------------------------------------------------------------------
# Plackett-Burman

# First rows of the cyclic Plackett-Burman designs (Plackett & Burman 1946, Biometrika 33:305);
# rows 2..N-1 are cyclic shifts and the last row is all minus.
_PB_GENERATORS = {
    12: "++-+++---+-",
    20: "++--++++-+-+----++-",
    24: "+++++-+-++--++--+-+----",
}


def plackett_burman_matrix(n_runs: int = 12) -> NDArray[np.float64]:
    """The full (n_runs x n_runs-1) Plackett-Burman matrix of +-1 in standard order."""
    if n_runs not in _PB_GENERATORS:
        raise DoeError("n_runs", f"Plackett-Burman designs have 12, 20 or 24 runs, not {n_runs}")
    g = np.array([1.0 if ch == "+" else -1.0 for ch in _PB_GENERATORS[n_runs]])
    rows = [np.roll(g, i) for i in range(n_runs - 1)]
    rows.append(-np.ones(n_runs - 1))
    return np.array(rows)


def plackett_burman(
    factors: Sequence[Factor],
    n_runs: int = 12,
    seed: int | None = None,
    fixed: Mapping[str, float] | None = None,
    *,
    replicates: int = 1,
) -> Design:
    """Plackett-Burman screening design: ``n_runs`` in {12, 20, 24}, up to n_runs-1 factors.

    Factors take the first columns; the remaining n_runs-1-k columns are returned as
    ``Design.dummy`` (they estimate error in the main-effects ANOVA, as the study's 12-run,
    8-factor screening does with 3 dummies).
    """
    fs = as_factors(factors)
    n_runs = _check_int("n_runs", n_runs, 1)
    full = plackett_burman_matrix(n_runs)
    if len(fs) > n_runs - 1:
        raise DoeError("factors", f"{len(fs)} factors need more than {n_runs} runs")
    dummy = full[:, len(fs) :] if len(fs) < n_runs - 1 else None
    return _finish(
        "plackett-burman",
        fs,
        full[:, : len(fs)],
        replicates=replicates,
        seed=seed,
        fixed=fixed,
        info={"n_runs_base": n_runs, "dummy_columns": n_runs - 1 - len(fs)},
        dummy=dummy,
    )


# ---------------------------------------------------------------------------------------------
# Box-Behnken

# Factor groups of the Box-Behnken designs (Box & Behnken 1960, Technometrics 2:455, Table 1;
# NIST/SEMATECH e-Handbook 5.3.3.6.2): each group runs a 2^3 (or 2^2) factorial with the other
# factors at 0. 3-5 factors use all pairs; 6 factors a partially balanced incomplete block
# design in blocks of 3; 7 factors the balanced (Fano-plane) blocks of 3.
_BBD_BLOCKS: dict[int, list[tuple[int, ...]]] = {
    6: [(0, 1, 3), (1, 2, 4), (2, 3, 5), (0, 3, 4), (1, 4, 5), (0, 2, 5)],
    7: [(3, 4, 5), (0, 5, 6), (1, 4, 6), (0, 1, 3), (2, 3, 6), (0, 2, 4), (1, 2, 5)],
}


def box_behnken_matrix(k: int, center: int = 5) -> NDArray[np.float64]:
    """Coded Box-Behnken matrix in standard order: edge points then ``center`` centre runs."""
    k = _check_int("factors", k, 3, 7)
    blocks: list[tuple[int, ...]] = list(_BBD_BLOCKS.get(k, []))
    if not blocks:
        blocks = list(itertools.combinations(range(k), 2))
    rows = []
    for block in blocks:
        for signs in _yates((-1.0, 1.0), len(block)):
            r = np.zeros(k)
            r[list(block)] = signs
            rows.append(r)
    return np.vstack([np.array(rows), _centers(k, center)])


def box_behnken(
    factors: Sequence[Factor],
    center: int = 5,
    seed: int | None = None,
    fixed: Mapping[str, float] | None = None,
    *,
    replicates: int = 1,
) -> Design:
    """Box-Behnken design for 3-7 factors with ``center`` centre points.

    Run counts (edge points + centre): 3 -> 12, 4 -> 24, 5 -> 40, 6 -> 48, 7 -> 56; the study's
    design is 3 factors with 5 centre points, 17 runs.
    """
    fs = as_factors(factors)
    if not 3 <= len(fs) <= 7:
        raise DoeError("factors", f"Box-Behnken designs take 3 to 7 factors, got {len(fs)}")
    center = _check_int("center", center, 0)
    return _finish(
        "box-behnken",
        fs,
        box_behnken_matrix(len(fs), center),
        replicates=replicates,
        seed=seed,
        fixed=fixed,
        info={"center": center},
    )


# ---------------------------------------------------------------------------------------------
# Central composite

# Centre points for (near) uniform precision, rotatable CCD (Montgomery Table 11.9 /
# Box & Hunter 1957), k -> n_c for the full factorial portion.
_CCD_CENTER = {2: 5, 3: 6, 4: 7, 5: 10, 6: 15}


def central_composite(
    factors: Sequence[Factor],
    variant: str = "face",
    center: int | None = None,
    seed: int | None = None,
    fixed: Mapping[str, float] | None = None,
    *,
    fraction: int = 0,
    replicates: int = 1,
) -> Design:
    """Central composite design: 2^(k-p) factorial + 2k axial + centre points.

    ``variant``: ``"face"`` (alpha = 1, levels stay in [low, high]), ``"rotatable"``
    (alpha = n_F^(1/4), Montgomery eq. 11.22, axial levels beyond low/high) or ``"inscribed"``
    (the rotatable design scaled so the axial points sit at low/high). ``center`` defaults to
    Montgomery's uniform-precision count (k = 2, 3, 4, 5: 5, 6, 7, 10). ``fraction`` p uses a
    2^(k-p) factorial core with the standard generators.
    """
    fs = as_factors(factors)
    k = len(fs)
    if k < 2:
        raise DoeError("factors", "a central composite design needs at least 2 factors")
    if variant not in ("face", "rotatable", "inscribed"):
        raise DoeError("variant", f"use face, rotatable or inscribed, not {variant!r}")
    center = _CCD_CENTER.get(k, 6) if center is None else _check_int("center", center, 0)
    fraction = _check_int("fraction", fraction, 0, k - 2)
    if fraction:
        core, finfo = _fractional_matrix(k, _standard_generators(k, fraction))
    else:
        core, finfo = _yates((-1.0, 1.0), k), {}
    n_f = core.shape[0]
    alpha = 1.0 if variant == "face" else n_f**0.25
    axial = np.zeros((2 * k, k))
    for j in range(k):
        axial[2 * j, j] = -alpha
        axial[2 * j + 1, j] = alpha
    scale = 1.0 / alpha if variant == "inscribed" else 1.0
    matrix = np.vstack([core * scale, axial * scale, _centers(k, center)])
    types = ["factorial"] * n_f + ["axial"] * (2 * k) + ["center"] * center
    return _finish(
        "central-composite",
        fs,
        matrix,
        replicates=replicates,
        seed=seed,
        fixed=fixed,
        info={
            "variant": variant,
            "alpha": alpha * scale,
            "center": center,
            "fraction": fraction,
            **finfo,
        },
        point_types=types,
    )


# ---------------------------------------------------------------------------------------------
# Factorials


def full_factorial(
    factors: Sequence[Factor],
    levels: int = 2,
    center: int = 0,
    seed: int | None = None,
    fixed: Mapping[str, float] | None = None,
    *,
    replicates: int = 1,
) -> Design:
    """Full factorial, ``levels`` equally spaced coded levels in [-1, 1], Yates order."""
    fs = as_factors(factors)
    levels = _check_int("levels", levels, 2, 9)
    center = _check_int("center", center, 0)
    lv = np.linspace(-1.0, 1.0, levels)
    matrix = np.vstack([_yates(tuple(lv), len(fs)), _centers(len(fs), center)])
    return _finish(
        "full-factorial",
        fs,
        matrix,
        replicates=replicates,
        seed=seed,
        fixed=fixed,
        info={"levels": levels, "center": center},
    )


# Minimum-aberration generators (Montgomery, 8th ed., Table 8.14), keyed by (k, p); letters are
# Design-Expert's (no I).
_STANDARD_GENERATORS: dict[tuple[int, int], list[str]] = {
    (3, 1): ["C=AB"],
    (4, 1): ["D=ABC"],
    (5, 1): ["E=ABCD"],
    (5, 2): ["D=AB", "E=AC"],
    (6, 1): ["F=ABCDE"],
    (6, 2): ["E=ABC", "F=BCD"],
    (6, 3): ["D=AB", "E=AC", "F=BC"],
    (7, 1): ["G=ABCDEF"],
    (7, 2): ["F=ABCD", "G=ABDE"],
    (7, 3): ["E=ABC", "F=BCD", "G=ACD"],
    (7, 4): ["D=AB", "E=AC", "F=BC", "G=ABC"],
    (8, 2): ["G=ABCD", "H=ABEF"],
    (8, 3): ["F=ABC", "G=ABD", "H=BCDE"],
    (8, 4): ["E=BCD", "F=ACD", "G=ABC", "H=ABD"],
    (9, 2): ["H=ACDFG", "J=BCEFG"],
    (9, 3): ["G=ABCD", "H=ACEF", "J=CDEF"],
    (9, 4): ["F=BCDE", "G=ACDE", "H=ABDE", "J=ABCE"],
    (9, 5): ["E=ABC", "F=BCD", "G=ACD", "H=ABD", "J=ABCD"],
}


def _standard_generators(k: int, p: int) -> list[str]:
    try:
        return _STANDARD_GENERATORS[(k, p)]
    except KeyError:
        raise DoeError(
            "fraction", f"no standard generators for 2^({k}-{p}); give generators like 'D=ABC'"
        ) from None


def _parse_generator(text: str, k: int) -> tuple[int, float, list[int]]:
    """``"D=ABC"`` or ``"D=-ABC"`` -> (generated column, sign, base columns)."""
    lhs, sep, rhs = text.replace(" ", "").upper().partition("=")
    sign = 1.0
    if rhs.startswith("-"):
        sign, rhs = -1.0, rhs[1:]
    elif rhs.startswith("+"):
        rhs = rhs[1:]
    if lhs.startswith("-"):
        sign, lhs = -sign, lhs[1:]
    if not sep or len(lhs) != 1 or not rhs:
        raise DoeError("generators", f"expected a generator like 'D=ABC', got {text!r}")
    letters = LETTERS[:k]
    if lhs not in letters or any(ch not in letters for ch in rhs) or len(set(rhs)) != len(rhs):
        raise DoeError("generators", f"{text!r} uses letters outside {letters}")
    return letters.index(lhs), sign, [letters.index(ch) for ch in rhs]


def _fractional_matrix(k: int, generators: Sequence[str]) -> tuple[NDArray[np.float64], dict]:
    parsed = [_parse_generator(g, k) for g in generators]
    generated = [g[0] for g in parsed]
    if len(set(generated)) != len(generated):
        raise DoeError("generators", "a factor is generated twice")
    base = [j for j in range(k) if j not in generated]
    if any(b in generated for g in parsed for b in g[2]):
        raise DoeError("generators", "generators must be products of base (non-generated) factors")
    core = _yates((-1.0, 1.0), len(base))
    m = np.zeros((core.shape[0], k))
    m[:, base] = core
    for col, sign, parents in parsed:
        m[:, col] = sign * np.prod(m[:, parents], axis=1)
    # Defining relation: every product of generator words (Montgomery section 8.2).
    words: list[tuple[float, frozenset[int]]] = [
        (sign, frozenset([col, *parents])) for col, sign, parents in parsed
    ]
    relation: list[tuple[float, frozenset[int]]] = []
    for r in range(1, len(words) + 1):
        for combo in itertools.combinations(words, r):
            s, w = 1.0, frozenset[int]()
            for sg, word in combo:
                s *= sg
                w = w ^ word
            relation.append((s, w))
    resolution = min(len(w) for _, w in relation)

    def spell(w: frozenset[int]) -> str:
        return "".join(LETTERS[j] for j in sorted(w))

    aliases = {}
    for j in range(k):
        al = [("-" if s < 0 else "") + spell(w ^ {j}) for s, w in relation if len(w ^ {j}) <= 2]
        aliases[LETTERS[j]] = al
    info = {
        "generators": list(generators),
        "defining_relation": ["I=" + ("-" if s < 0 else "") + spell(w) for s, w in relation],
        "resolution": resolution,
        "aliases": aliases,
    }
    return m, info


def fractional_factorial(
    factors: Sequence[Factor],
    fraction: int = 1,
    generators: Sequence[str] | None = None,
    center: int = 0,
    seed: int | None = None,
    fixed: Mapping[str, float] | None = None,
    *,
    replicates: int = 1,
) -> Design:
    """Two-level 2^(k-p) fractional factorial.

    ``generators`` like ``["D=ABC"]`` (letters A, B, ... skipping I) define the generated
    columns; without them the standard minimum-aberration generators for p = ``fraction`` are
    used. ``info`` records the defining relation, resolution and main-effect aliases.
    """
    fs = as_factors(factors)
    k = len(fs)
    center = _check_int("center", center, 0)
    if generators is None:
        fraction = _check_int("fraction", fraction, 1, k - 2 if k > 2 else 1)
        generators = _standard_generators(k, fraction)
    core, finfo = _fractional_matrix(k, list(generators))
    matrix = np.vstack([core, _centers(k, center)])
    return _finish(
        "fractional-factorial",
        fs,
        matrix,
        replicates=replicates,
        seed=seed,
        fixed=fixed,
        info={"fraction": len(generators), "center": center, **finfo},
    )


# ---------------------------------------------------------------------------------------------
# Latin hypercube


def latin_hypercube(
    factors: Sequence[Factor],
    n_runs: int,
    seed: int | None = 0,
    fixed: Mapping[str, float] | None = None,
    *,
    candidates: int = 50,
    replicates: int = 1,
) -> Design:
    """Latin hypercube in [-1, 1]^k: each factor's range cut in ``n_runs`` equal strata, one
    point per stratum at a uniform random position (McKay et al. 1979). Among ``candidates``
    random hypercubes the one with the largest minimum pairwise distance is kept (maximin,
    Johnson, Moore & Ylvisaker 1990). ``seed`` None means seed 0: the sample is deterministic.
    """
    fs = as_factors(factors)
    n_runs = _check_int("n_runs", n_runs, 2)
    candidates = _check_int("candidates", candidates, 1)
    rng = np.random.default_rng(0 if seed is None else _check_int("seed", seed, 0))
    k = len(fs)
    best, best_d = None, -math.inf
    for _ in range(candidates):
        u = np.column_stack(
            [(rng.permutation(n_runs) + rng.random(n_runs)) / n_runs for _ in range(k)]
        )
        c = 2.0 * u - 1.0
        diff = c[:, None, :] - c[None, :, :]
        d = np.sqrt((diff**2).sum(-1))
        dmin = d[np.triu_indices(n_runs, 1)].min()
        if dmin > best_d:
            best, best_d = c, dmin
    assert best is not None
    return _finish(
        "latin-hypercube",
        fs,
        best,
        replicates=replicates,
        seed=seed,
        fixed=fixed,
        info={"candidates": candidates, "min_distance_coded": float(best_d)},
        point_types=["interior"] * n_runs,
    )


DESIGN_KINDS = ("plackett-burman", "box-behnken", "central-composite", "full-factorial",
                "fractional-factorial", "latin-hypercube")


def make_design(
    kind: str,
    factors: Sequence[Factor],
    *,
    n_runs: int | None = None,
    center: int | None = None,
    levels: int = 2,
    variant: str = "face",
    fraction: int | None = None,
    generators: Sequence[str] | None = None,
    seed: int | None = None,
    fixed: Mapping[str, float] | None = None,
    replicates: int = 1,
) -> Design:
    """The named design (one of ``DESIGN_KINDS``) with the defaults that the REST API and the
    command line share: Plackett-Burman 12 runs, Box-Behnken 5 centre points, no centre points
    for the factorials, a central composite's own centre count and full core, a 2^(k-1)
    fractional factorial. Options a kind does not use are ignored; a Latin hypercube needs
    ``n_runs``."""
    common: dict[str, Any] = {"seed": seed, "fixed": fixed, "replicates": replicates}
    if kind == "plackett-burman":
        return plackett_burman(factors, n_runs=12 if n_runs is None else n_runs, **common)
    if kind == "box-behnken":
        return box_behnken(factors, center=5 if center is None else center, **common)
    if kind == "central-composite":
        return central_composite(factors, variant=variant, center=center,
                                 fraction=fraction or 0, **common)
    if kind == "full-factorial":
        return full_factorial(factors, levels=levels, center=center or 0, **common)
    if kind == "fractional-factorial":
        return fractional_factorial(factors, fraction=1 if fraction is None else fraction,
                                    generators=generators, center=center or 0, **common)
    if kind == "latin-hypercube":
        if n_runs is None:
            raise DoeError("n_runs", "a Latin hypercube needs n_runs (2 or more runs)")
        return latin_hypercube(factors, n_runs=n_runs, **{**common, "seed": seed or 0})
    raise DoeError("design", f"unknown design {kind!r}; use one of {', '.join(DESIGN_KINDS)}")

"""Model reduction: backward elimination and manual term selection.

Backward elimination (Montgomery section 10.x "variable selection"; Design-Expert "Backward"
automatic selection): refit, drop the term with the largest partial-F p-value above ``alpha``,
repeat until every remaining term has p <= alpha. With ``hierarchy`` a term is only a candidate
while no remaining higher-order term contains it (A stays while AB, A^2 or A^2B stays).

On the study's 17 Box-Behnken runs, backward elimination at alpha = 0.05 removes BC, AC, AB and
C^2 in that order (p = 0.903, 0.460, 0.159, 0.088) and keeps A, B, C, A^2, B^2 -- the study's
reduced model -- with or without hierarchy; at alpha = 0.10 C^2 (p = 0.088) would stay.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from engine.doe.errors import DoeError
from engine.doe.model import FittedModel
from engine.doe.terms import Term, contains, model_terms, sort_terms, term_name


def refit(
    model: FittedModel, terms: Sequence[str | Term], model_name: str | None = None
) -> FittedModel:
    """The same data and settings fitted with another term list (intercept implied)."""
    return FittedModel(
        coded=model.coded,
        y=model.y,
        terms=model_terms(list(terms), model.k),
        factor_names=list(model.factor_names),
        factors=None if model.factors is None else list(model.factors),
        response=model.response,
        model_name=model_name or model.model_name,
        run_order=model.run_order,
        alpha=model.alpha,
        ss_type=model.ss_type,
        history=list(model.history),
    )


def _reduced_name(name: str) -> str:
    return name if name.startswith("Reduced") else f"Reduced {name}"


def reduce_backward(
    model: FittedModel,
    alpha: float = 0.05,
    hierarchy: bool = True,
    keep: Sequence[str] = (),
) -> FittedModel:
    """Backward elimination at ``alpha`` (see the module docstring); ``keep`` names terms that
    are never removed. The returned model's ``history`` lists each removal with its p-value."""
    if not 0.0 < alpha < 1.0:
        raise DoeError("alpha", f"must lie in (0, 1), got {alpha!r}")
    if model.df_resid <= 0:
        raise DoeError("model", "saturated model: no residual df to test terms against")
    keep_terms = {model_terms([t], model.k)[-1] for t in keep}
    current = model
    while True:
        terms = current.terms[1:]
        best: tuple[float, Term] | None = None
        for row, t in zip(current.term_rows, terms, strict=True):
            if t in keep_terms or not math.isfinite(row.p) or row.p <= alpha:
                continue
            if hierarchy and any(contains(u, t) for u in terms):
                continue
            if best is None or row.p > best[0]:
                best = (row.p, t)
        if best is None:
            return current
        p, drop = best
        remaining = [t for t in terms if t != drop]
        nxt = refit(current, remaining, _reduced_name(model.model_name))
        nxt.history.append(
            {
                "action": "removed",
                "term": term_name(drop),
                "p": p,
                "alpha": alpha,
                "rule": "backward" + (" (hierarchical)" if hierarchy else ""),
            }
        )
        current = nxt


def select_terms(
    model: FittedModel, terms: Sequence[str | Term], hierarchy: bool = False
) -> FittedModel:
    """Manual selection: refit with ``terms``. With ``hierarchy`` the missing lower-order parents
    of the chosen terms are added (Design-Expert's "maintain hierarchy")."""
    chosen = model_terms(list(terms), model.k)[1:]
    added: list[Term] = []
    if hierarchy:
        for t in list(chosen):
            for parent in _parents(t):
                if parent not in chosen and parent not in added:
                    added.append(parent)
    out = refit(model, sort_terms([*chosen, *added]), "Custom")
    for t in added:
        out.history.append({"action": "added for hierarchy", "term": term_name(t), "p": None})
    return out


def _parents(t: Term) -> list[Term]:
    """All lower-order terms contained in ``t`` (excluding the intercept)."""
    import itertools

    ranges = [range(e + 1) for e in t]
    out = []
    for sub in itertools.product(*ranges):
        if any(sub) and sub != t:
            out.append(tuple(sub))
    return out

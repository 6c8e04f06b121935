"""Polynomial model terms in coded factors: naming, parsing, model matrices, derivatives.

A term is a tuple of exponents, one per factor: ``(1, 0, 0)`` is A, ``(1, 1, 0)`` is AB,
``(2, 0, 0)`` is A^2 and ``(0, 0, 0)`` the intercept. Names follow Design-Expert (``A``, ``AB``,
``A^2``, ``A^2B``); the parser also takes ``A*B``, ``A:B``, ``A2`` and ``AA``.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from engine.doe.errors import DoeError
from engine.doe.factors import LETTERS

Term = tuple[int, ...]

#: Named model orders accepted by ``fit_model`` (Design-Expert's "model" choices).
MODEL_ORDERS = ("mean", "linear", "2fi", "quadratic", "cubic")


def intercept(k: int) -> Term:
    return (0,) * k


def term_degree(term: Term) -> int:
    return int(sum(term))


def term_name(term: Term) -> str:
    """Design-Expert spelling: ``Intercept``, ``A``, ``AB``, ``A^2``, ``A^2B``."""
    if not any(term):
        return "Intercept"
    parts = []
    for j, e in enumerate(term):
        if e == 1:
            parts.append(LETTERS[j])
        elif e > 1:
            parts.append(f"{LETTERS[j]}^{e}")
    return "".join(parts)


def parse_term(text: str, k: int) -> Term:
    """Parse one term name for a ``k``-factor model (see the module docstring)."""
    s = text.strip().replace("*", "").replace(":", "").replace(" ", "").replace("²", "^2")
    if s.lower() in ("intercept", "1", "const"):
        return intercept(k)
    if not s:
        raise DoeError("terms", "empty term")
    exps = [0] * k
    i = 0
    while i < len(s):
        ch = s[i].upper()
        j = LETTERS.find(ch)
        if j < 0 or j >= k:
            raise DoeError(
                "terms", f"term {text!r}: {s[i]!r} is not a factor letter (A..{LETTERS[k - 1]})"
            )
        i += 1
        if i < len(s) and s[i] == "^":
            i += 1
        digits = ""
        while i < len(s) and s[i].isdigit():
            digits += s[i]
            i += 1
        if s[i - 1] == "^" and not digits:
            raise DoeError("terms", f"term {text!r}: '^' needs an exponent")
        exps[j] += int(digits) if digits else 1
    return tuple(exps)


def model_terms(model: str | Sequence[str | Term], k: int) -> list[Term]:
    """Terms of a named model order or an explicit list; intercept first, duplicates dropped.

    Named orders build the hierarchy ``mean < linear < 2fi < quadratic < cubic`` in
    Design-Expert's order: intercept, A, B, ..., AB, AC, ..., A^2, B^2, ..., then cubic terms.
    """
    if isinstance(model, str):
        key = model.strip().lower().replace("-", "").replace(" ", "")
        key = {"2fi": "2fi", "interaction": "2fi", "twofi": "2fi", "fi": "2fi"}.get(key, key)
        if key not in MODEL_ORDERS:
            # A comma-separated term list typed on a command line ("A,B,C,A^2").
            if "," in model or re.fullmatch(r"[A-HJ-Z][A-HJ-Z0-9^*:²]*", model.strip()):
                return model_terms([t for t in model.split(",") if t.strip()], k)
            raise DoeError(
                "model",
                f"unknown model {model!r}; use one of {', '.join(MODEL_ORDERS)} or terms 'A,B,A^2'",
            )
        order = MODEL_ORDERS.index(key)
        terms: list[Term] = [intercept(k)]
        unit = [tuple(int(i == j) for i in range(k)) for j in range(k)]
        if order >= 1:
            terms += unit
        if order >= 2:
            terms += [
                tuple(a + b for a, b in zip(unit[i], unit[j], strict=True))
                for i, j in itertools.combinations(range(k), 2)
            ]
        if order >= 3:
            terms += [tuple(2 * u for u in unit[j]) for j in range(k)]
        if order >= 4:
            terms += sorted(_all_terms_of_degree(3, k), key=lambda t: (max(t), [-e for e in t]))
        return terms
    out: list[Term] = [intercept(k)]
    for t in model:
        term = parse_term(t, k) if isinstance(t, str) else tuple(int(e) for e in t)
        if len(term) != k or any(e < 0 for e in term):
            raise DoeError("terms", f"term {t!r} does not fit a {k}-factor model")
        if term not in out:
            out.append(term)
    return out


def _all_terms_of_degree(d: int, k: int) -> Iterable[Term]:
    for combo in itertools.combinations_with_replacement(range(k), d):
        exps = [0] * k
        for j in combo:
            exps[j] += 1
        yield tuple(exps)


def sort_terms(terms: Iterable[Term]) -> list[Term]:
    """Design-Expert display order: by degree, then pure powers after mixed terms of a degree."""

    def key(t: Term) -> tuple:
        return (term_degree(t), max(t, default=0), [-e for e in t])

    return sorted(set(terms), key=key)


def contains(parent: Term, child: Term) -> bool:
    """Whether ``child`` is a lower-order part of ``parent`` (hierarchy: A and B are in A^2B)."""
    if parent == child or not any(child):
        return False
    return all(p >= c for p, c in zip(parent, child, strict=True))


def model_matrix(coded: ArrayLike, terms: Sequence[Term]) -> NDArray[np.float64]:
    """Model matrix X (n x p): column i is the product of coded factors raised to ``terms[i]``."""
    c = np.atleast_2d(np.asarray(coded, dtype=float))
    cols = [np.prod(c ** np.asarray(t, dtype=float), axis=1) for t in terms]
    return np.column_stack(cols) if cols else np.empty((c.shape[0], 0))


def model_matrix_gradient(coded: ArrayLike, terms: Sequence[Term]) -> NDArray[np.float64]:
    """d X / d c: array (n x k x p); entry [i, j, l] = d(term l)/d(factor j) at point i."""
    c = np.atleast_2d(np.asarray(coded, dtype=float))
    n, k = c.shape
    out = np.zeros((n, k, len(terms)))
    for l, t in enumerate(terms):
        for j in range(k):
            e = t[j]
            if e == 0:
                continue
            lowered = list(t)
            lowered[j] = e - 1
            out[:, j, l] = e * np.prod(c ** np.asarray(lowered, dtype=float), axis=1)
    return out

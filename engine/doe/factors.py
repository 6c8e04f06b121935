"""Design factors: an engine parameter varied between two levels, and coded <-> natural units.

Coding follows Montgomery, *Design and Analysis of Experiments* (8th ed., section 6.2 and
eq. 11.2 footnote): ``c = (x - m) / h`` with centre ``m = (low + high) / 2`` and half-range
``h = (high - low) / 2``, so ``low`` is coded -1 and ``high`` +1. Natural units are the engine's SI
units (``nut.shear_modulus`` in Pa).

Factors are labelled A, B, C, ... in the order given, skipping ``I`` as Design-Expert does (``I``
would read as the identity/intercept in defining relations).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from engine.doe.errors import DoeError
from engine.params import PARAMETER_SPECS, ParameterError

#: Factor labels in Design-Expert's order (no ``I``): at most 25 factors.
LETTERS = "ABCDEFGHJKLMNOPQRSTUVWXYZ"


def factor_label(index: int) -> str:
    """Letter for the ``index``-th factor (0-based): A, B, ..., H, J, ..."""
    if not 0 <= index < len(LETTERS):
        raise DoeError("factors", f"at most {len(LETTERS)} factors are supported")
    return LETTERS[index]


@dataclass(frozen=True)
class Factor:
    """One design factor: a parameter name and its low/high levels in natural (SI) units.

    A name that the engine knows (``engine.params.PARAMETER_SPECS``) has its levels checked
    against the allowed range; other names are accepted so that designs run elsewhere (EDEM) can
    be analysed, but such a design cannot produce engine parameter sets.
    """

    name: str
    low: float
    high: float

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise DoeError("factor", "a factor needs a non-empty name")
        if any(ch in self.name for ch in ',=\n\r"') or self.name != self.name.strip():
            raise DoeError(self.name, "a factor name may not contain ',', '=', quotes or padding")
        for attr in ("low", "high"):
            value = getattr(self, attr)
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise DoeError(self.name, f"{attr} must be a number, got {value!r}") from None
            if not math.isfinite(v):
                raise DoeError(self.name, f"{attr} must be finite, got {value!r}")
            object.__setattr__(self, attr, v)
        if not self.low < self.high:
            raise DoeError(self.name, f"low ({self.low:g}) must be below high ({self.high:g})")
        spec = PARAMETER_SPECS.get(self.name)
        if spec is not None:
            spec.check(self.low)
            spec.check(self.high)

    @property
    def center(self) -> float:
        """Natural value coded 0."""
        return 0.5 * (self.low + self.high)

    @property
    def half_range(self) -> float:
        """Natural change of one coded unit."""
        return 0.5 * (self.high - self.low)

    @property
    def known(self) -> bool:
        """Whether the name is one of the engine's public parameter names."""
        return self.name in PARAMETER_SPECS

    @overload
    def to_coded(self, x: float) -> float: ...
    @overload
    def to_coded(self, x: NDArray[np.float64]) -> NDArray[np.float64]: ...

    def to_coded(self, x: Any) -> Any:
        """Natural -> coded: ``(x - centre) / half_range`` (scalar or array)."""
        c = (np.asarray(x, dtype=float) - self.center) / self.half_range
        return float(c) if np.ndim(c) == 0 else c

    @overload
    def to_natural(self, c: float) -> float: ...
    @overload
    def to_natural(self, c: NDArray[np.float64]) -> NDArray[np.float64]: ...

    def to_natural(self, c: Any) -> Any:
        """Coded -> natural: ``centre + c * half_range`` (scalar or array)."""
        x = self.center + np.asarray(c, dtype=float) * self.half_range
        return float(x) if np.ndim(x) == 0 else x

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "low": self.low, "high": self.high}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Factor:
        try:
            return cls(d["name"], d["low"], d["high"])
        except KeyError as exc:
            raise DoeError("factor", f"missing key {exc.args[0]!r}") from None

    @classmethod
    def parse(cls, text: str) -> Factor:
        """Parse ``NAME=LOW:HIGH`` as typed on the command line (natural SI units)."""
        name, sep, levels = text.partition("=")
        name = name.strip()
        if not sep or not name:
            raise DoeError("--factor", f"expected NAME=LOW:HIGH, got {text!r}")
        lo, sep2, hi = levels.partition(":")
        if not sep2:
            raise DoeError(name, f"expected NAME=LOW:HIGH, got {text!r}")
        try:
            low, high = float(lo), float(hi)
        except ValueError:
            raise DoeError(name, f"levels must be numbers, got {levels!r}") from None
        return cls(name, low, high)


def as_factors(factors: Sequence[Factor | tuple[str, float, float]]) -> list[Factor]:
    """Validate a factor list: Factor objects or ``(name, low, high)`` tuples, names unique."""
    out: list[Factor] = []
    for f in factors:
        if isinstance(f, Factor):
            out.append(f)
        elif isinstance(f, (tuple, list)) and len(f) == 3:
            out.append(Factor(str(f[0]), f[1], f[2]))
        else:
            raise DoeError("factors", f"expected Factor or (name, low, high), got {f!r}")
    if not out:
        raise DoeError("factors", "at least one factor is needed")
    names = [f.name for f in out]
    for name in names:
        if names.count(name) > 1:
            raise DoeError(name, "factor given more than once")
    if len(out) > len(LETTERS):
        raise DoeError("factors", f"at most {len(LETTERS)} factors are supported")
    return out


def require_engine_names(factors: Sequence[Factor]) -> None:
    """Raise :class:`ParameterError` for a factor the engine does not know (designs to be run)."""
    for f in factors:
        if not f.known:
            raise ParameterError(
                f.name, "unknown parameter; known names: " + ", ".join(sorted(PARAMETER_SPECS))
            )


def coded_matrix(factors: Sequence[Factor], natural: ArrayLike) -> NDArray[np.float64]:
    """Natural (n x k) -> coded (n x k), column j by ``factors[j]``."""
    x = np.atleast_2d(np.asarray(natural, dtype=float))
    return np.column_stack([f.to_coded(x[:, j]) for j, f in enumerate(factors)])


def natural_matrix(factors: Sequence[Factor], coded: ArrayLike) -> NDArray[np.float64]:
    """Coded (n x k) -> natural (n x k)."""
    c = np.atleast_2d(np.asarray(coded, dtype=float))
    return np.column_stack([f.to_natural(c[:, j]) for j, f in enumerate(factors)])

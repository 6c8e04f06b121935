"""The domain's errors: what the HTTP layer turns into 404, 409 and 422 answers
(``service.http.errors``); the domain raises them without knowing HTTP."""

from __future__ import annotations

from typing import Any

from engine.params import PARAMETER_SPECS, ParameterError


class NotFound(LookupError):
    def __init__(self, what: str, key: object):
        super().__init__(f"{what} {key!r} not found")
        self.what, self.key = what, key


class Conflict(RuntimeError):
    """The request contradicts stored state (idempotency key reused with another body, ...)."""


class InvalidInput(ValueError):
    """Bad input detected by the service; ``loc`` is its place in the body, ``field`` its name."""

    def __init__(self, field: str, message: str, loc: tuple[str, ...] | None = None,
                 **extra: Any):
        super().__init__(f"{field}: {message}")
        self.field, self.message, self.extra = field, message, extra
        self.loc = loc if loc is not None else (field,)

    @classmethod
    def from_parameter_error(cls, exc: ParameterError, *prefix: str) -> InvalidInput:
        """The same error, located under ``prefix`` in the body, with the allowed range."""
        spec = PARAMETER_SPECS.get(exc.field)
        extra: dict[str, Any] = {}
        if spec is not None:
            extra["allowed"] = {"low": spec.low, "high": spec.high, "unit": spec.unit}
        return cls(exc.field, exc.message, loc=(*prefix, exc.field), **extra)

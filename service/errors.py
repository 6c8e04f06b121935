"""Errors the routers raise and how they become HTTP answers.

Bad input is a 422 in FastAPI's own shape (``{"detail": [{"loc", "msg", "type", ...}]}``) with the
offending field named and, for engine parameters, the allowed range, before anything is written.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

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


def parameter_detail(exc: ParameterError, prefix: tuple[str, ...] = ("body",)) -> dict[str, Any]:
    """One FastAPI-style error item for a :class:`ParameterError`, with the allowed range."""
    item: dict[str, Any] = {"loc": [*prefix, exc.field], "msg": exc.message,
                            "type": "parameter_error", "field": exc.field}
    spec = PARAMETER_SPECS.get(exc.field)
    if spec is not None:
        item["allowed"] = {"low": spec.low, "high": spec.high, "unit": spec.unit}
    return item


def install_handlers(app: FastAPI) -> None:
    from engine.doe.errors import DoeError

    @app.exception_handler(ParameterError)
    async def _parameter_error(_: Request, exc: ParameterError) -> JSONResponse:
        return JSONResponse({"detail": [parameter_detail(exc)]}, status_code=422)

    @app.exception_handler(DoeError)
    async def _doe_error(_: Request, exc: DoeError) -> JSONResponse:
        item: dict[str, Any] = {"loc": ["body", exc.field], "msg": exc.message,
                                "type": "design_error", "field": exc.field}
        return JSONResponse({"detail": [item]}, status_code=422)

    @app.exception_handler(InvalidInput)
    async def _invalid(_: Request, exc: InvalidInput) -> JSONResponse:
        item = {"loc": ["body", *exc.loc], "msg": exc.message, "type": "value_error",
                "field": exc.field, **exc.extra}
        return JSONResponse({"detail": [item]}, status_code=422)

    @app.exception_handler(NotFound)
    async def _not_found(_: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(Conflict)
    async def _conflict(_: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

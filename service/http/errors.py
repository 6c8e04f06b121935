"""How the domain's errors (``service.domain.errors``) become HTTP answers.

Bad input is a 422 in FastAPI's own shape (``{"detail": [{"loc", "msg", "type", ...}]}``) with the
offending field named and, for engine parameters, the allowed range, before anything is written.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DatabaseError, IntegrityError

from engine.params import PARAMETER_SPECS, ParameterError
from service.domain.errors import Conflict, InvalidInput, NotFound

log = logging.getLogger("demcal.api")

# where a location already names its part of the request, it is not put under "body"
_REQUEST_PARTS = ("body", "path", "query", "header", "cookie")
_MAX_ECHO = 200  # characters of a refused input echoed back


def parameter_detail(exc: ParameterError, prefix: tuple[str, ...] = ("body",)) -> dict[str, Any]:
    """One FastAPI-style error item for a :class:`ParameterError`, with the allowed range."""
    item: dict[str, Any] = {"loc": [*prefix, exc.field], "msg": exc.message,
                            "type": "parameter_error", "field": exc.field}
    spec = PARAMETER_SPECS.get(exc.field)
    if spec is not None:
        item["allowed"] = {"low": spec.low, "high": spec.high, "unit": spec.unit}
    return item


def _loc(loc: tuple[Any, ...]) -> list[Any]:
    return list(loc) if loc and loc[0] in _REQUEST_PARTS else ["body", *loc]


def _echo(value: Any) -> Any:
    """A refused input as it may be sent back: JSON-safe, non-finite numbers and anything long
    as short text (the JSON encoder refuses NaN, and a large input need not travel twice)."""
    if value is None or isinstance(value, (bool, int, str)):
        if isinstance(value, str) and len(value) > _MAX_ECHO:
            return value[:_MAX_ECHO] + "..."
        if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 2**53:
            return str(value)
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    text = repr(value)
    return text if len(text) <= _MAX_ECHO else text[:_MAX_ECHO] + "..."


def validation_detail(errors: Any) -> list[dict[str, Any]]:
    """FastAPI's validation errors in its own shape, safe to encode, with ``field`` added."""
    out = []
    for e in errors:
        loc = list(e.get("loc", ()))
        field_loc = loc[1:] if loc and loc[0] in _REQUEST_PARTS else loc
        item: dict[str, Any] = {"loc": [str(p) if not isinstance(p, int) else p for p in loc],
                                "msg": str(e.get("msg", "")), "type": str(e.get("type", "")),
                                "field": ".".join(str(p) for p in field_loc) or None}
        if "input" in e:
            item["input"] = _echo(e["input"])
        if e.get("ctx"):
            item["ctx"] = {str(k): _echo(v) for k, v in e["ctx"].items()}
        out.append(item)
    return out


def storage_message(exc: DatabaseError) -> str:
    """A plain sentence for a failed database operation (SQLite's own words, no paths)."""
    reason = str(getattr(exc, "orig", None) or exc).splitlines()[0].strip()
    return f"the database is unavailable ({reason}); nothing was changed, try again later"


def install_handlers(app: FastAPI) -> None:
    from engine.doe.errors import DoeError

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": validation_detail(exc.errors())}, status_code=422)

    @app.exception_handler(IntegrityError)
    async def _integrity(_: Request, exc: IntegrityError) -> JSONResponse:
        log.warning("refused by the database's constraints: %s", str(exc.orig).splitlines()[0])
        return JSONResponse({"detail": "the request conflicts with stored data; retry it"},
                            status_code=409)

    @app.exception_handler(DatabaseError)
    async def _storage(request: Request, exc: DatabaseError) -> JSONResponse:
        message = storage_message(exc)
        db = getattr(request.app.state, "db", None)
        if db is not None:
            db.note_failure(exc)
        log.warning("%s %s: %s", request.method, request.url.path, message)
        return JSONResponse({"detail": message}, status_code=503, headers={"Retry-After": "5"})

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
        item = {"loc": _loc(exc.loc), "msg": exc.message, "type": "value_error",
                "field": exc.field, **exc.extra}
        return JSONResponse({"detail": [item]}, status_code=422)

    @app.exception_handler(NotFound)
    async def _not_found(_: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(Conflict)
    async def _conflict(_: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

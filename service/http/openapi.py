"""The error statuses of every operation, written into the OpenAPI from what each route can do.

The rules follow the code that produces each status, so that a new route is documented by what
it is rather than by hand:

- 401: the route depends on the bearer-token check (``deps.require_token``).
- 404: the route names a stored row in its path, or its body or query names one (a parameter
  set, a study, a reference).
- 409: the route writes (an idempotency key reused with another body, a built-in set, a decision
  that no longer applies, a write that lost a race) or reads a study's results, which must all
  be finished first.
- 413: the route takes a body (``edge.EdgeMiddleware`` refuses one over the limit).
- 422: FastAPI's validation, and the service's own checks of values (``errors.InvalidInput``).
- 503: the route touches the database, which may be full, read-only or locked.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from fastapi import APIRouter, FastAPI
from fastapi.routing import APIRoute
from pydantic import BaseModel

from service.http.deps import require_token


class Problem(BaseModel):
    """An error answer: what went wrong, in a sentence."""

    detail: str


# routes that neither read nor write the database
_NO_DATABASE = {"list_parameter_specs", "analyse_design_table"}
# reads whose query or body names a stored row (404 when there is none)
_NAMES_A_ROW = {"get_parameter_set", "get_parameter_set_version"}

_TEXT = {
    401: "missing or wrong bearer token",
    404: "a row the request names does not exist",
    409: "the request conflicts with the stored state",
    413: "the request body is larger than the server accepts",
    503: "the database is unavailable (full, read-only or locked); nothing was changed",
}


def _statuses(route: APIRoute) -> set[int]:
    out: set[int] = set()
    calls = {d.call for d in route.dependant.dependencies}
    if require_token in calls:
        out.add(401)
    writes = bool(route.methods & {"POST", "PUT", "PATCH", "DELETE"})
    if route.dependant.path_params or route.name in _NAMES_A_ROW or (
            writes and route.body_field is not None):
        out.add(404)
    if writes or "/studies/{study_id}/" in route.path:
        out.add(409)
    if writes:
        out.add(413)
    if route.name not in _NO_DATABASE:
        out.add(503)
    return out


def document_statuses(app: FastAPI, routers: Iterable[APIRouter]) -> None:
    """Add the error statuses of each route of ``routers`` (as ``Problem``) to the app's
    OpenAPI, keyed by operation id (the route's name)."""
    statuses = {route.name: _statuses(route) for router in routers for route in router.routes
                if isinstance(route, APIRoute) and route.include_in_schema}
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = build()
        schema.setdefault("components", {}).setdefault("schemas", {})["Problem"] = \
            Problem.model_json_schema()
        ref = {"$ref": "#/components/schemas/Problem"}
        for ops in schema.get("paths", {}).values():
            for op in ops.values():
                responses = op.setdefault("responses", {})
                for code in sorted(statuses.get(op.get("operationId", ""), ())):
                    responses.setdefault(str(code), {
                        "description": _TEXT[code],
                        "content": {"application/json": {"schema": ref}}})
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]

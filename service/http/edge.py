"""The rules every request meets before a router sees it, in one place.

- A request body is at most ``Settings.max_body_bytes`` (413 otherwise), read or declared.
- A JSON body is valid JSON (UTF-8) and holds no non-finite number (``NaN``, ``Infinity``, or
  a literal such as ``1e400`` that overflows to infinity): Python's JSON parser accepts them,
  but they can neither be stored (SQLite's JSON functions refuse them) nor sent back. The 422
  names the first such field.
- Integers that reach the store are bounded to SQLite's signed 64-bit range (:data:`Id`,
  :data:`Int64`); the schemas use these types for every id, path, query and body integer.
- Answers never carry a non-finite number either (:class:`FiniteJSONResponse`): a computed
  statistic that is undefined (an F value with no residual degrees of freedom) is ``null``.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterator
from typing import Annotated, Any

from fastapi import Path, Query
from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.schemas.types import INT64_MAX

DEFAULT_MAX_BODY_BYTES = 2 * 1024 * 1024

Id = Annotated[int, Path(ge=1, le=INT64_MAX, description="row id, 1 to 2^63-1")]
"""A row id in a URL path."""

QueryId = Annotated[int, Query(ge=1, le=INT64_MAX, description="row id, 1 to 2^63-1")]


def non_finite(value: Any) -> Iterator[tuple[str | int, ...]]:
    """The locations of the non-finite floats in a parsed JSON value (depth first, in order)."""
    stack: list[tuple[tuple[str | int, ...], Any]] = [((), value)]
    while stack:
        loc, v = stack.pop()
        if isinstance(v, float):
            if not math.isfinite(v):
                yield loc
        elif isinstance(v, dict):
            stack.extend(((*loc, k), x) for k, x in reversed(v.items()))
        elif isinstance(v, list):
            stack.extend(((*loc, i), x) for i, x in reversed(list(enumerate(v))))


def scrub(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (JSON null)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: scrub(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [scrub(v) for v in value]
    return value


def path_methods(openapi: Callable[[], dict[str, Any]]) -> Callable[[str], list[str]]:
    """``path -> methods`` from an OpenAPI document (built on first use)."""
    table: list[tuple[re.Pattern[str], list[str]]] = []

    def methods(path: str) -> list[str]:
        if not table:
            for template, ops in openapi().get("paths", {}).items():
                rx = re.sub(r"\\\{[^}]+\\\}", "[^/]+", re.escape(template))
                table.append((re.compile(f"^{rx}$"), sorted(m.upper() for m in ops)))
        return next((m for rx, m in table if rx.match(path)), [])

    return methods


class FiniteJSONResponse(JSONResponse):
    """A JSON answer in which an undefined number (NaN, +-inf) is written as ``null``."""

    def render(self, content: Any) -> bytes:
        try:
            return super().render(content)
        except ValueError:  # "Out of range float values are not JSON compliant"
            return super().render(scrub(content))


def _json_error(status: int, detail: Any) -> tuple[int, bytes]:
    return status, json.dumps({"detail": detail}).encode()


class EdgeMiddleware:
    """Body size limit (413) and the no-non-finite-number rule for JSON bodies (422); a 405
    lists in ``Allow`` every method of the path (``methods(path)``), not only one route's."""

    def __init__(self, app: ASGIApp, max_body_bytes: int = DEFAULT_MAX_BODY_BYTES,
                 methods: Callable[[str], list[str]] | None = None):
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.methods = methods

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and self.methods is not None:
            send = self._allow(scope, send)
        if scope["type"] != "http" or scope["method"] in ("GET", "HEAD", "OPTIONS"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1")
                   for k, v in scope.get("headers", [])}
        declared = headers.get("content-length", "")
        if declared.isdigit() and int(declared) > self.max_body_bytes:
            await self._answer(send, *self._too_large())
            return
        chunks: list[bytes] = []
        size = 0
        more = True
        while more:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body_bytes:
                await self._answer(send, *self._too_large())
                return
            chunks.append(chunk)
            more = bool(message.get("more_body", False))
        body = b"".join(chunks)
        ctype = headers.get("content-type", "application/json").split(";")[0].strip().lower()
        if body and (ctype == "application/json" or ctype.endswith("+json")):
            refused = self._refused(body)
            if refused is not None:
                await self._answer(send, 422, refused)
                return

        sent = False

        async def replay() -> Message:
            nonlocal sent
            if sent:
                return await receive()
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)

    def _allow(self, scope: Scope, send: Send) -> Send:
        async def wrapped(message: Message) -> None:
            if message["type"] == "http.response.start" and message["status"] == 405:
                assert self.methods is not None
                allowed = ", ".join(self.methods(scope["path"])).encode()
                headers = [(k, v) for k, v in message.get("headers", []) if k.lower() != b"allow"]
                message = {**message, "headers": [*headers, (b"allow", allowed)]}
            await send(message)

        return wrapped

    def _too_large(self) -> tuple[int, bytes]:
        return _json_error(413, f"request body larger than {self.max_body_bytes} bytes")

    @staticmethod
    def _refused(body: bytes) -> bytes | None:
        try:
            parsed = json.loads(body)
        except RecursionError:
            return _json_error(422, [{"loc": ["body"], "type": "json_invalid", "field": "body",
                                      "msg": "JSON nested too deeply"}])[1]
        except ValueError as exc:  # also bytes that are not UTF-8 (FastAPI would say 400)
            return _json_error(422, [{"loc": ["body"], "type": "json_invalid", "field": "body",
                                      "msg": f"the body is not valid JSON: {exc}"[:300]}])[1]
        first = next(non_finite(parsed), None)
        if first is None:
            return None
        loc = ["body", *first]
        field = ".".join(str(p) for p in first) or "body"
        return _json_error(422, [{
            "loc": loc, "type": "finite_number", "field": field,
            "msg": "must be a finite number (NaN and Infinity are not accepted)",
        }])[1]

    @staticmethod
    async def _answer(send: Send, status: int, body: bytes) -> None:
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})

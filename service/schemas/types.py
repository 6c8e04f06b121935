"""Integer and number types of the API's records: bounded to what the store keeps
(SQLite's signed 64-bit INTEGER) and counted as JSON Schema counts them (pure pydantic,
shared by the HTTP layer, the domain and the client)."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BeforeValidator, Field

INT64_MAX = 2**63 - 1
"""The largest integer SQLite stores (signed 64-bit)."""

Int64 = Annotated[int, Field(ge=-INT64_MAX - 1, le=INT64_MAX, strict=True)]
"""A JSON integer that fits SQLite's INTEGER (no ``true``, no ``1.5``)."""

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


def _json_int(value: Any) -> Any:
    if isinstance(value, bool):
        raise ValueError("must be an integer, not true or false")
    if isinstance(value, float) and value.is_integer():
        return int(value)  # JSON's 5.0 is the integer 5 (as JSON Schema counts it)
    return value


JsonInt = Annotated[int, BeforeValidator(_json_int), Field(strict=True)]
"""An integer in a request body as JSON Schema counts one: 5 or 5.0, not 5.5, "5" or true."""


def json_int(**bounds: int) -> Any:
    """:data:`JsonInt` within ``bounds`` (``ge``, ``le``) where it may also be null: the bounds
    stay on the integer, so that the OpenAPI shows them as ``minimum`` / ``maximum``."""
    return Annotated[int, Field(strict=True, **bounds), BeforeValidator(_json_int)]

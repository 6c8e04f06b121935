"""FastAPI dependencies: the database, a read session, settings and the bearer-token check.

Write endpoints open ``db.write_session()`` themselves and commit before they return, so a client
never sees a response for data that is not yet committed (and a failed request wrote nothing).
"""

from __future__ import annotations

import hmac
from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Header, HTTPException, Query, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from service.config import Settings
from service.schemas.types import INT64_MAX
from service.store.db import Database

_bearer = HTTPBearer(auto_error=False, description="DEMCAL_API_TOKEN, when the server sets one")


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings  # type: ignore[no-any-return]


def get_db(request: Request) -> Database:
    return request.app.state.db  # type: ignore[no-any-return]


def read_session(db: Annotated[Database, Depends(get_db)]) -> Iterator[Session]:
    with db.read_session() as session:
        yield session


def require_token(
    settings: Annotated[Settings, Depends(get_settings_dep)],
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """401 unless the request carries ``Authorization: Bearer <DEMCAL_API_TOKEN>`` (when set)."""
    expected = settings.token
    if expected is None:
        return
    given = credentials.credentials if credentials is not None else ""
    if not hmac.compare_digest(given.encode(), expected.encode()):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="missing or wrong bearer token" if given else "bearer token required",
            headers={"WWW-Authenticate": "Bearer"},
        )


def has_token(request: Request) -> bool:
    """Whether the request may see what only the operator should (host names, pids): it
    carries the token, or the server sets none (then anyone may write anyway). Read from the
    header here, not through the bearer scheme, so that the OpenAPI keeps the read public."""
    expected = request.app.state.settings.token
    if expected is None:
        return True
    scheme, _, given = request.headers.get("authorization", "").partition(" ")
    return scheme.lower() == "bearer" and hmac.compare_digest(given.strip().encode(),
                                                              expected.encode())


ReadSession = Annotated[Session, Depends(read_session)]
Operator = Annotated[bool, Depends(has_token)]
DB = Annotated[Database, Depends(get_db)]
CurrentSettings = Annotated[Settings, Depends(get_settings_dep)]
Auth = [Depends(require_token)]


# list paging: negative values would reach SQLite as LIMIT -1 (unlimited)
Skip = Annotated[int, Query(ge=0, le=INT64_MAX, description="rows to skip")]
Limit = Annotated[int, Query(ge=0, le=1000, description="rows to return, at most 1000")]

# makes a POST safe to repeat: the same key and body return the first answer (200)
IdempotencyKey = Annotated[str | None, Header(alias="Idempotency-Key", max_length=200)]

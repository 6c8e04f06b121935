"""Parameter sets: named, versioned, validated against the engine's names and ranges."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, status
from sqlalchemy import func, select

from engine.params import PARAMETER_SPECS
from service.domain.parameters import checked_values, create_set, get_set
from service.http.deps import DB, Auth, ReadSession
from service.schemas.core import (
    NAME_PATTERN,
    SET_REFERENCE_PATTERN,
    ParameterSetCreate,
    ParameterSetPublic,
    ParameterSetsPublic,
    ParameterSpecPublic,
    ParameterSpecsPublic,
)
from service.schemas.types import INT64_MAX
from service.store.models import ParameterSet

router = APIRouter(tags=["parameter sets"])


@router.get("/parameter-specs", response_model=ParameterSpecsPublic)
def list_parameter_specs() -> ParameterSpecsPublic:
    """The engine's public parameter names with SI units and allowed ranges."""
    data = [ParameterSpecPublic(**s.to_dict()) for s in PARAMETER_SPECS.values()]
    return ParameterSpecsPublic(data=data, count=len(data))


@router.get("/parameter-sets", response_model=ParameterSetsPublic)
def list_parameter_sets(session: ReadSession, name: str | None = None,
                        latest: bool = False) -> ParameterSetsPublic:
    """Every stored set and version (``latest``: only each name's newest version)."""
    q = select(ParameterSet)
    if name is not None:
        q = q.where(ParameterSet.name == name)
    if latest:
        newest = (select(ParameterSet.name, func.max(ParameterSet.version).label("v"))
                  .group_by(ParameterSet.name).subquery())
        q = q.join(newest, (ParameterSet.name == newest.c.name)
                   & (ParameterSet.version == newest.c.v))
    rows = session.scalars(q.order_by(ParameterSet.name, ParameterSet.version)).all()
    return ParameterSetsPublic(data=[ParameterSetPublic.model_validate(r) for r in rows],
                               count=len(rows))


@router.post("/parameter-sets", response_model=ParameterSetPublic,
             status_code=status.HTTP_201_CREATED, dependencies=Auth)
def create_parameter_set(body: ParameterSetCreate, db: DB) -> ParameterSetPublic:
    """Store ``values`` (on top of ``base`` or the defaults) as the next version of ``name``.

    Built-in sets are read-only. Unknown names and out-of-range values give a 422 naming the
    field and its allowed range; nothing is stored then.
    """
    given = checked_values(body)
    with db.write_session() as session:
        row = create_set(session, body, given)
        return ParameterSetPublic.model_validate(row)


@router.get("/parameter-sets/{name}", response_model=ParameterSetPublic)
def get_parameter_set(name: Annotated[str, Path(pattern=SET_REFERENCE_PATTERN)],
                      session: ReadSession) -> ParameterSetPublic:
    """The newest version of a set (or ``name@version``)."""
    return ParameterSetPublic.model_validate(get_set(session, name))


@router.get("/parameter-sets/{name}/versions/{version}", response_model=ParameterSetPublic)
def get_parameter_set_version(name: Annotated[str, Path(pattern=NAME_PATTERN)],
                              version: Annotated[int, Path(ge=1, le=INT64_MAX)],
                              session: ReadSession) -> ParameterSetPublic:
    """One version of a set."""
    return ParameterSetPublic.model_validate(get_set(session, f"{name}@{version}"))

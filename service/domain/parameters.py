"""Parameter sets: stored as validated, versioned values; references ('name' or
'name@version') resolved to full values."""

from __future__ import annotations

from collections.abc import Mapping

from sqlalchemy import select
from sqlalchemy.orm import Session

from engine.params import DEFAULT_PARAMETERS, ParameterError, validate_parameters
from service.domain.errors import Conflict, InvalidInput, NotFound
from service.schemas.core import ParameterSetCreate
from service.schemas.types import INT64_MAX
from service.store.models import ParameterSet


def parse_reference(ref: str) -> tuple[str, int | None]:
    """'name' -> (name, None: latest); 'name@3' -> (name, 3)."""
    name, sep, version = ref.partition("@")
    if not sep:
        return name, None
    if not version.isdigit() or not 1 <= int(version) <= INT64_MAX:
        raise InvalidInput("parameter_set", f"bad version in {ref!r}; expected NAME@N with N "
                           "from 1 to 2^63-1")
    return name, int(version)


def get_set(session: Session, ref: str) -> ParameterSet:
    """The stored set a reference names (latest version when none given)."""
    name, version = parse_reference(ref)
    q = select(ParameterSet).where(ParameterSet.name == name)
    if version is not None:
        q = q.where(ParameterSet.version == version)
    row = session.scalar(q.order_by(ParameterSet.version.desc()).limit(1))
    if row is None:
        raise NotFound("parameter set", ref)
    return row


def resolve(session: Session, ref: str | None, values: Mapping[str, float] | None = None,
            field: str = "parameters") -> tuple[str | None, dict[str, float]]:
    """(label 'name@version' or None, full validated values): the set, then ``values`` on top.

    Raises :class:`InvalidInput` (422) naming the first bad field and its allowed range.
    """
    label = None
    base: dict[str, float] = dict(DEFAULT_PARAMETERS)
    if ref is not None:
        row = get_set(session, ref)
        label = f"{row.name}@{row.version}"
        base = dict(row.values)
    try:
        extra = validate_parameters(values or {}, complete=False)
    except ParameterError as exc:
        raise InvalidInput.from_parameter_error(exc, field) from None
    return label, validate_parameters({**base, **extra})


def checked_values(body: ParameterSetCreate) -> dict[str, float]:
    """The given values checked against the engine's names and ranges (422 naming the field)."""
    try:
        return validate_parameters(body.values, complete=False)
    except ParameterError as exc:
        raise InvalidInput.from_parameter_error(exc, "values") from None


def create_set(session: Session, body: ParameterSetCreate,
               given: Mapping[str, float]) -> ParameterSet:
    """Store ``given`` on top of ``body.base`` (or the defaults) as the next version of
    ``body.name``; built-in sets are read-only (409)."""
    base = dict(get_set(session, body.base).values) if body.base else {}
    values = validate_parameters({**base, **given})
    last = session.scalar(select(ParameterSet).where(ParameterSet.name == body.name)
                          .order_by(ParameterSet.version.desc()).limit(1))
    if last is not None and last.builtin:
        raise Conflict(f"parameter set {body.name!r} is built in and read-only")
    row = ParameterSet(name=body.name, version=(last.version + 1) if last else 1,
                       description=body.description, values=values, builtin=False)
    session.add(row)
    session.flush()
    return row

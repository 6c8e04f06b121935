"""Built-in rows: the study's measured and calibrated parameter sets (version 1, read-only)."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from engine.params import BUILTIN_PARAMETER_SETS, validate_parameters
from service.store.models import ParameterSet

BUILTIN_DESCRIPTIONS = {
    "study-measured": "the study's directly measured properties (docs/study.md sections 1-2)",
    "study-calibrated": "the study's calibrated optimum with the steepest-ascent hold values",
}


def seed_builtin_parameter_sets(session: Session) -> None:
    """Insert the built-in sets when missing (safe to call on every start)."""
    for name, values in BUILTIN_PARAMETER_SETS.items():
        exists = session.scalar(select(ParameterSet.id).where(ParameterSet.name == name))
        if exists is None:
            session.add(
                ParameterSet(
                    name=name,
                    version=1,
                    description=BUILTIN_DESCRIPTIONS.get(name, "built in"),
                    values=validate_parameters(values),
                    builtin=True,
                )
            )

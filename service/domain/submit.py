"""Building job payloads for simulations and putting them on the queue."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import ValidationError
from sqlalchemy.orm import Session

from engine import ENGINE_VERSION
from engine.params import ParameterError
from service.config import Settings
from service.domain.errors import InvalidInput
from service.schemas.core import StackingOverrides
from service.store import queue
from service.store.models import Job, JobKind


def resolve_model(model: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The full contact-model spec for a (partial) mapping of sub-model names; 422 when bad.

    None stays None: the engine's default spec, recorded in each result's ``model_spec``.
    """
    if not model:
        return None
    try:
        from engine.dem.materials import ModelSpec
    except ImportError:  # engine not installed yet: the worker validates instead
        return dict(model)
    try:
        return dict(ModelSpec.from_mapping(model).to_dict())
    except ParameterError as exc:
        raise InvalidInput(exc.field, exc.message, loc=tuple(exc.field.split("."))) from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise InvalidInput("model", f"not a contact-model spec: {exc}", loc=("model",)) from None


def check_overrides(preset: str, overrides: StackingOverrides | Mapping[str, Any] | None
                    ) -> dict[str, Any] | None:
    """The scene settings a request changes, validated: each value against its range
    (:class:`StackingOverrides`), then the whole scene with the engine's own rules (422 when
    refused). A stored request's overrides (a mapping) are validated the same way.

    Only then does the API process import the scene module (and so numba); plain submissions
    never do.
    """
    if overrides is None:
        return None
    if not isinstance(overrides, StackingOverrides):
        try:
            overrides = StackingOverrides.model_validate(dict(overrides))
        except ValidationError as exc:
            first = exc.errors()[0]
            field = ".".join(str(p) for p in first["loc"])
            raise InvalidInput(field, first["msg"], loc=("overrides", *first["loc"])) from None
    given = overrides.given()
    if not given:
        return None
    from engine.scenes.presets import resolve_settings

    try:
        resolve_settings(preset, given)
    except ParameterError as exc:
        field = exc.field.removeprefix("settings.")
        raise InvalidInput(field, exc.message, loc=("overrides", field)) from None
    return given


def replication_spec(target_se_deg: float | None,
                     max_replicates: int | None) -> dict[str, Any] | None:
    """The adaptive-replication part of a job payload (None: one run), validated (422)."""
    if target_se_deg is None:
        return None
    from engine.api import replicate_plan  # light: engine.api imports no kernels at load

    try:
        replicate_plan(None, target_se_deg, None, max_replicates)
    except ParameterError as exc:
        raise InvalidInput(exc.field, exc.message, loc=(exc.field,)) from None
    return {"target_se_deg": float(target_se_deg), "max_replicates": max_replicates}


def stacking_payload(parameters: Mapping[str, float], preset: str, seed: int,
                     model: Mapping[str, Any] | None = None,
                     overrides: StackingOverrides | Mapping[str, Any] | None = None,
                     replication: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Everything a stacking-angle job needs; its hash is the result-reuse key. ``replication``
    (adaptive seeds) is only present when asked for, so single-run keys stay as they were."""
    payload = {
        "parameters": {k: float(v) for k, v in sorted(parameters.items())},
        "preset": preset,
        "seed": int(seed),
        "engine_version": ENGINE_VERSION,
        "model": resolve_model(model),
        "overrides": check_overrides(preset, overrides),
    }
    if replication:
        payload["replication"] = dict(replication)
    return payload


def submit_stacking(session: Session, settings: Settings, parameters: Mapping[str, float],
                    preset: str, seed: int, *, force: bool = False,
                    model: Mapping[str, Any] | None = None,
                    overrides: StackingOverrides | Mapping[str, Any] | None = None,
                    simulation_id: int | None = None, priority: int = 0,
                    replication: Mapping[str, Any] | None = None) -> Job:
    """Queue one stacking-angle run (or reuse its stored result) in the caller's transaction."""
    payload = stacking_payload(parameters, preset, seed, model, overrides, replication)
    return queue.submit(session, JobKind.stacking_angle, payload, force=force,
                        max_attempts=settings.max_attempts, simulation_id=simulation_id,
                        priority=priority)

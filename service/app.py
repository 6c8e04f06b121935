"""Compatibility shim: the app lives in :mod:`service.http.app` (``uvicorn --factory
service.app:app_from_env`` and ``from service.app import create_app`` keep working)."""

from service.http.app import app_from_env, create_app

__all__ = ["app_from_env", "create_app"]

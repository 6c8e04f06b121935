"""Calibration workflow (being written)."""

from service.db import Database


def advance_all(db: Database) -> None:
    return None

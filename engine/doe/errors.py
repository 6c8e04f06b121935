"""The one error type of the statistics package.

Like :class:`engine.params.ParameterError`, it carries ``field`` (the offending input: a factor
name, ``"y"``, ``"model"``, a CSV column...) so the service can answer 422 and the CLI can print
one line naming it.
"""

from __future__ import annotations


class DoeError(ValueError):
    """Bad input to a design, analysis, optimisation or confirmation; ``field`` names it."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message

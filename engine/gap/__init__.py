"""Sim-to-real gap diagnosis: effect library, diagnosis, blind benchmark (docs/gap.md)."""

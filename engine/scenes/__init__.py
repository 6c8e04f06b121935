"""Experiments as ordered stages: the stacking-angle test and the virtual bench tests."""

"""demcal engine: DEM simulator, measurements, design-of-experiments statistics, gap diagnosis.

Pure computation; importable without the service. SI units throughout.
"""

# 0.2.0 (2026-12-22): type A rolling resistance stepped implicitly by default (docs/engine.md)
ENGINE_VERSION = "0.2.0"

__all__ = ["ENGINE_VERSION"]

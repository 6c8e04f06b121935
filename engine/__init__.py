"""demcal engine: DEM simulator, measurements, design-of-experiments statistics, gap diagnosis.

Pure computation; importable without the service. SI units throughout.
"""

ENGINE_VERSION = "0.1.0"

__all__ = ["ENGINE_VERSION"]

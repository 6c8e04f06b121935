"""Measurements on a final pile state: angle of repose by several methods, profile, output files.

``measure_pile`` is the one call a scene needs; the single methods and the file writers are
exported for notebooks and tests. Inputs are SI arrays; mm and degrees only in output records.
"""

from engine.measure.output import plot_side_view, save_state_npz, write_vtp
from engine.measure.repose import (
    FlankLine,
    PileMeasurement,
    SilhouetteResult,
    height_ratio_angle,
    measure_pile,
    pile_base_radius,
    pile_height,
    pile_members,
    pile_profile,
    silhouette_angle,
    silhouette_outline,
    surface_angle,
    surface_heights,
)

__all__ = [
    "FlankLine",
    "PileMeasurement",
    "SilhouetteResult",
    "height_ratio_angle",
    "measure_pile",
    "pile_base_radius",
    "pile_height",
    "pile_members",
    "pile_profile",
    "silhouette_angle",
    "silhouette_outline",
    "surface_angle",
    "surface_heights",
    "plot_side_view",
    "save_state_npz",
    "write_vtp",
]

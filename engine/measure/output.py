"""Output files for a measured pile: side-view PNG, ParaView VTP of the spheres, state .npz.

Inputs are SI arrays as in ``engine.measure.repose``; the PNG is drawn in mm because people read
it. Matplotlib is used through its object API with the Agg canvas (no pyplot state), so worker
processes and threads can plot without a display.
"""

from __future__ import annotations

import math
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from engine.measure.repose import PileMeasurement, silhouette_outline

__all__ = ["plot_side_view", "write_vtp", "save_state_npz"]


def plot_side_view(path, sphere_pos, sphere_radius, measurement: PileMeasurement,
                   view_index: int = 0, title: str | None = None, sphere_body=None,
                   du: float | None = None) -> Path:
    """Write a PNG of the pile as a side photo sees it from view ``view_index``.

    Spheres are drawn as their projected disks, the upper outline as a line, the fitted flank
    lines of that view (solid over the fitted window, dashed to the apex and toe) with their
    angles. ``sphere_pos`` (n, 3) m, ``sphere_radius`` (n,) m; with ``sphere_body`` (n,) the
    spheres outside ``measurement.pile_mask`` are drawn faint and left out of the outline.
    Returns the path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import EllipseCollection
    from matplotlib.figure import Figure

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pos = np.asarray(sphere_pos, dtype=np.float64).reshape(-1, 3)
    rad = np.asarray(sphere_radius, dtype=np.float64).reshape(-1)
    n_views = len(measurement.view_azimuth_deg)
    if not 0 <= view_index < max(n_views, 1):
        raise ValueError(f"view_index {view_index} out of range (0..{n_views - 1})")
    azimuth = measurement.view_azimuth_deg[view_index] if n_views else 0.0
    in_pile = np.ones(rad.size, dtype=bool)
    if sphere_body is not None:
        body = np.asarray(sphere_body).reshape(-1).astype(np.int64)
        mask = measurement.pile_mask
        in_pile = (body < mask.size) & mask[np.minimum(body, max(mask.size - 1, 0))]
    ax_x, ax_y = measurement.axis_xy
    a = math.radians(azimuth)
    u_mm = (-math.sin(a) * (pos[:, 0] - ax_x) + math.cos(a) * (pos[:, 1] - ax_y)) * 1e3
    z_mm = (pos[:, 2] - measurement.plate_z) * 1e3

    fig = Figure(figsize=(8.0, 4.8), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for sel, colour, alpha in ((~in_pile, "0.75", 0.4), (in_pile, "tab:olive", 0.55)):
        if sel.any():
            ax.add_collection(EllipseCollection(
                2e3 * rad[sel], 2e3 * rad[sel], np.zeros(sel.sum()), units="xy",
                offsets=np.column_stack([u_mm[sel], z_mm[sel]]), offset_transform=ax.transData,
                facecolors=colour, edgecolors="none", alpha=alpha))
    if in_pile.any():
        u, h = silhouette_outline(pos[in_pile], rad[in_pile], azimuth, measurement.axis_xy,
                                  measurement.plate_z, du)
        ax.plot(u * 1e3, h * 1e3, color="k", lw=0.8, label="outline")
    for flank in measurement.flanks:
        if flank.view_index != view_index:
            continue
        # z above the plate of the fitted line z = intercept + slope * u
        def line(uu, f=flank):
            return (f.intercept_m + f.slope * uu - measurement.plate_z) * 1e3
        left = flank.side == "left"
        crest_side = flank.u_end_m if left else flank.u_start_m
        toe_side = flank.u_start_m if left else flank.u_end_m
        # solid over the fitted window, dashed over the excluded ends up to crest and toe
        for u0, u1, style in ((flank.u_start_m, flank.u_end_m, "-"),
                              (toe_side, flank.toe_u_m, "--"), (crest_side, flank.crest_u_m, "--")):
            uu = np.array([u0, u1])
            ax.plot(uu * 1e3, line(uu), style, color="tab:red", lw=1.6)
        um = 0.5 * (flank.u_start_m + flank.u_end_m)
        ax.annotate(f"{flank.angle_deg:.1f}\N{DEGREE SIGN}", (um * 1e3, float(line(um))),
                    xytext=(-28 if flank.side == "left" else 8, 8), textcoords="offset points",
                    color="tab:red", fontsize=11, fontweight="bold")
    ax.axhline(0.0, color="0.3", lw=1.0)
    if rad.size:
        ax.set_xlim(float((u_mm - 1e3 * rad).min()) - 5, float((u_mm + 1e3 * rad).max()) + 5)
        ax.set_ylim(-3, float((z_mm + 1e3 * rad).max()) * 1.15 + 5)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("horizontal position in the view plane (mm)")
    ax.set_ylabel("height above plate (mm)")
    if title is None:
        sil, surf = measurement.silhouette, measurement.surface
        title = (f"side view at azimuth {azimuth:.1f}\N{DEGREE SIGN}: silhouette "
                 f"{sil.mean_deg:.1f} \N{PLUS-MINUS SIGN} {sil.sd_deg:.1f}\N{DEGREE SIGN}, "
                 f"surface {surf.mean_deg:.1f} \N{PLUS-MINUS SIGN} {surf.sd_deg:.1f}"
                 f"\N{DEGREE SIGN} ({measurement.n_in_pile} in pile)")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, format="png")
    return path


def _ascii(values: np.ndarray, fmt: str) -> str:
    """Rows of a DataArray, one point per line."""
    arr = np.asarray(values)
    if arr.ndim == 1:
        arr = arr[:, None]
    line = " ".join([fmt] * arr.shape[1])
    return "\n".join(line % tuple(row) for row in arr.tolist())


def write_vtp(path, sphere_pos, sphere_radius, sphere_body, velocity=None) -> Path:
    """Write the spheres as a ParaView PolyData file (ASCII XML .vtp).

    One vertex per sphere: points ``sphere_pos`` (n, 3) m, point data ``radius`` (n,) m,
    ``body_id`` (n,) int and, when given, ``velocity`` (n, 3) m/s. In ParaView use a Glyph
    filter (sphere, scale by ``radius``, scale factor 2) to see the spheres.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pos = np.asarray(sphere_pos, dtype=np.float64).reshape(-1, 3)
    rad = np.asarray(sphere_radius, dtype=np.float64).reshape(-1)
    body = np.asarray(sphere_body).reshape(-1).astype(np.int64)
    n = pos.shape[0]
    if rad.size != n or body.size != n:
        raise ValueError("sphere_pos, sphere_radius and sphere_body must have the same length")
    arrays = [("radius", "Float64", 1, _ascii(rad, "%.9g")),
              ("body_id", "Int64", 1, _ascii(body, "%d"))]
    if velocity is not None:
        vel = np.asarray(velocity, dtype=np.float64).reshape(-1, 3)
        if vel.shape[0] != n:
            raise ValueError("velocity must have shape (n, 3)")
        arrays.append(("velocity", "Float64", 3, _ascii(vel, "%.9g")))
    point_data = "\n".join(
        f'        <DataArray type="{t}" Name={quoteattr(name)} NumberOfComponents="{c}" '
        f'format="ascii">\n{text}\n        </DataArray>'
        for name, t, c, text in arrays
    )
    xml = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">\n'
        "  <PolyData>\n"
        f'    <Piece NumberOfPoints="{n}" NumberOfVerts="{n}" NumberOfLines="0" '
        'NumberOfStrips="0" NumberOfPolys="0">\n'
        '      <PointData Scalars="radius">\n'
        f"{point_data}\n"
        "      </PointData>\n"
        "      <Points>\n"
        '        <DataArray type="Float64" NumberOfComponents="3" format="ascii">\n'
        f"{_ascii(pos, '%.9g')}\n"
        "        </DataArray>\n"
        "      </Points>\n"
        "      <Verts>\n"
        '        <DataArray type="Int64" Name="connectivity" format="ascii">\n'
        f"{_ascii(np.arange(n), '%d')}\n"
        "        </DataArray>\n"
        '        <DataArray type="Int64" Name="offsets" format="ascii">\n'
        f"{_ascii(np.arange(1, n + 1), '%d')}\n"
        "        </DataArray>\n"
        "      </Verts>\n"
        "    </Piece>\n"
        "  </PolyData>\n"
        "</VTKFile>\n"
    )
    path.write_text(xml, encoding="ascii")
    return path


def save_state_npz(path, **arrays) -> Path:
    """Save named arrays (e.g. sphere_pos, sphere_radius, sphere_body, quaternions) to a
    compressed .npz; returns the path written (numpy appends ``.npz`` if missing)."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]
    return path

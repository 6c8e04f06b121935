"""Angle of repose and pile geometry measured on a final pile state.

Inputs are plain arrays in SI units:

- ``sphere_pos`` (n, 3) float, m: element-sphere centres (clump elements or plain spheres);
- ``sphere_radius`` (n,) float, m;
- ``sphere_body`` (n,) int: index of the rigid body each sphere belongs to (0 .. n_bodies-1);
- ``axis_xy`` (2,) m: the vertical axis the pile formed on (the lifted cylinder's axis);
- ``plate_z`` m: height of the plate the pile stands on. Gravity is along -z.

Methods (docs/physics.md "Angle of repose"; docs/study.md section 2 for how the lab measured):

``surface_angle``
    N azimuthal sectors about the axis (default 8), radial bins of width ``bin_width``
    (default one particle size, taken as 2 x the mean element radius: a sphere's diameter, 11 mm
    for the study's nut, whose width is 15 mm and length 25 mm). A sphere counts in every
    (sector, bin) cell its horizontal disk reaches, with the height of its highest point over
    that cell, z + sqrt(r^2 - d^2), d the horizontal distance from its centre to the cell (0
    inside). So each cell holds the true highest point of the pile surface over it, not the top
    of whichever sphere happens to be centred in it; on a slope that point sits at the cell's
    uphill edge in every bin alike, which shifts the line but not its slope. (Counting spheres
    in their centre cell only biased the angle low by 1-1.7 deg on synthetic nut cones:
    the small cells near the axis hold few centres and so read low.) Bins whose centre lies
    between 15 % and 85 % of the pile base radius are fitted with z = a + b r by least squares,
    angle = atan|b| per sector (at least 3 bins); mean and sample sd over sectors.
    Known bias: on a grain-rough surface the highest point of a cell rises with the number of
    grains in it, more so in the larger outer cells, so the angle reads slightly low (-0.4 deg
    for a cone of spheres roughened by +-0.3 r, about -1 deg for +-1 r).
``silhouette_angle``
    What a side photo sees (the lab's CAD measurement): for view azimuths spread over 180 deg
    (default 8) the spheres are projected on the vertical plane of the view; the upper outline
    at horizontal coordinate u is max_s z_s + sqrt(r_s^2 - (u - u_s)^2), on a grid of spacing
    ``du`` (default mean radius / 8). The apex (reported) is the median u of outline points
    within 10 % of the top height. Each flank runs from its crest, the outermost outline point
    on its side within 10 % of the top height (so a flat or rounded top is not taken for flank;
    on a sharp cone the crest is next to the apex), to the outermost covered u (the toe); the
    straight line is fitted to outline points between 15 % and 85 % of the flank's *horizontal*
    extent measured from the crest. A heap whose crest-to-toe width is under 3 particle sizes (a
    flat layer is all "top") takes its flanks from the apex instead. The horizontal window is
    chosen over a height window because it stays correct for low piles: a flat layer's outline
    is flat over its whole width, and a height window would fit the round end of its last
    sphere. Angle = atan|slope| per flank; mean and sample sd over all flanks of all views. The
    outline is the upper envelope over the pile's whole depth, as on a photo, so grain roughness
    biases it low too, somewhat less than the surface method (-0.3 deg at +-0.3 r).
    ``flank_from="axis"`` starts every flank at the pile's axis instead of its crest (the window
    is then 15-85 % of the axis-to-toe distance, as in the surface method) and fits it by
    Theil-Sen (the median of pairwise slopes) rather than least squares. The stacking scene
    uses it: its pile forms round the tube's axis, and a nut left standing on end near the top
    (a "spire", which the type A rolling torque with the centre-of-mass lever can hold) would
    otherwise become the crest of one flank and move that flank's whole window outward (seen:
    one flank at 24 deg next to 30 deg on the other side of the same view).
``height_ratio_angle``
    atan(2H / D), H the pile height above the plate (top of the highest pile sphere), D twice the
    base radius: a sanity bound, exact for an ideal cone.

Base radius: the 98th percentile of the horizontal outer extent |xy - axis| + r of the pile
spheres in the bottom layer (sphere bottom less than one mean element radius above the plate).
Only the bottom layer, because the fraction of a cone's volume near its rim vanishes (a
percentile over all spheres would put the "base" at about 0.9 R); 98 % and not the maximum so a
single nut at the toe does not set the window for all sectors.

Piles are "measurable" when their own base radius (the same 98 % figure about the bottom
layer's centroid) is at least 3 particle sizes (3 bins); smaller or empty piles give NaN angles
with n = 0 and never raise. Pass the main pile only to the single methods (``pile_members``);
``measure_pile`` does that itself. Arithmetic is SI; mm and degrees appear only in the output
records (``PileMeasurement``, ``AngleEstimate``, ``PileProfile``).

Cost: a few vectorised passes per sector/bin offset and per view; about 0.02 s for a pile of
2500 spheres (8 sectors, 8 views).

Why this module is longer than 500 lines: the three angle methods (surface, silhouette,
atan(2H/D)) share the pile membership, the base radius and the line fits, and
``measure_pile`` runs them together; they read best side by side.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from engine.result import AngleEstimate, PileProfile

__all__ = [
    "FlankLine",
    "SilhouetteResult",
    "PileMeasurement",
    "pile_members",
    "pile_height",
    "pile_base_radius",
    "surface_heights",
    "surface_angle",
    "silhouette_outline",
    "silhouette_angle",
    "height_ratio_angle",
    "pile_profile",
    "measure_pile",
]

# A pile narrower than this many particle sizes (base radius / bin width) has no flanks to speak
# of: 3 radial bins is the fewest the surface fit accepts inside the 15-85 % window.
MIN_PILE_RADIUS_BINS = 3.0
#: Where a silhouette flank starts: its crest (shoulder of the top) or the pile's axis.
FLANK_REFERENCES = ("crest", "axis")
# Fewest outline points a flank fit accepts.
_MIN_FLANK_POINTS = 5


# --------------------------------------------------------------------------------------------
# records


@dataclass(frozen=True)
class FlankLine:
    """One fitted flank of one silhouette view, for plotting (SI, degrees only in angle_deg).

    In the view plane, u is the horizontal coordinate along (-sin a, cos a, 0) from the axis,
    a = ``azimuth_deg`` the viewing direction; the line is z = intercept_m + slope * u over
    u_start_m <= u <= u_end_m (absolute z, m). ``side`` is "left" (u below the apex) or "right";
    the flank runs from ``crest_u_m`` (the shoulder of the top, or the apex) to ``toe_u_m``.
    """

    view_index: int
    azimuth_deg: float
    side: str
    slope: float
    intercept_m: float
    u_start_m: float
    u_end_m: float
    angle_deg: float
    crest_u_m: float
    toe_u_m: float


@dataclass
class SilhouetteResult:
    """Silhouette method output.

    ``estimate``: mean/sd over all fitted flanks. ``view_azimuth_deg`` (n_views,);
    ``per_view_deg`` (n_views, 2) left and right flank angles, NaN where no fit;
    ``apex_u_m`` (n_views,) apex position in each view; ``flanks`` the fitted lines.
    """

    estimate: AngleEstimate
    view_azimuth_deg: np.ndarray
    per_view_deg: np.ndarray
    apex_u_m: np.ndarray
    flanks: list[FlankLine] = field(default_factory=list)


@dataclass
class PileMeasurement:
    """Everything measured on one pile; mm and degrees, except the SI geometry for plotting.

    ``pile_mask`` (n_bodies,) bool: bodies in the main pile. ``flanks``: fitted silhouette lines
    (SI, see ``FlankLine``). ``silhouette_per_view_deg`` (n_views, 2) left/right, NaN if unfitted.
    ``bin_width_m`` and ``pile_base_radius_m`` are the SI values the methods used.
    """

    surface: AngleEstimate
    silhouette: AngleEstimate
    height_ratio_angle_deg: float
    pile_height_mm: float
    pile_base_radius_mm: float
    profile: PileProfile
    n_in_pile: int
    pile_mask: np.ndarray
    flanks: list[FlankLine]
    view_azimuth_deg: list[float]
    silhouette_per_view_deg: np.ndarray
    axis_xy: tuple[float, float]
    plate_z: float
    bin_width_m: float
    pile_base_radius_m: float


# --------------------------------------------------------------------------------------------
# input handling and small helpers


def _spheres(sphere_pos, sphere_radius) -> tuple[np.ndarray, np.ndarray]:
    """Validated (n, 3) and (n,) float arrays; non-finite spheres are dropped (not in a pile)."""
    pos = np.asarray(sphere_pos, dtype=np.float64).reshape(-1, 3)
    rad = np.asarray(sphere_radius, dtype=np.float64).reshape(-1)
    if rad.shape[0] != pos.shape[0]:
        raise ValueError(
            f"sphere_pos has {pos.shape[0]} rows but sphere_radius has {rad.shape[0]} entries"
        )
    ok = np.all(np.isfinite(pos), axis=1) & np.isfinite(rad) & (rad > 0.0)
    if not ok.all():
        pos, rad = pos[ok], rad[ok]
    return pos, rad


def _axis(axis_xy) -> tuple[float, float]:
    ax = np.asarray(axis_xy, dtype=np.float64).reshape(-1)
    if ax.shape != (2,) or not np.all(np.isfinite(ax)):
        raise ValueError(f"axis_xy must be two finite numbers, got {axis_xy!r}")
    return float(ax[0]), float(ax[1])


def _default_bin_width(rad: np.ndarray) -> float:
    """One particle size: 2 x the mean element radius (a sphere's diameter)."""
    return 2.0 * float(rad.mean()) if rad.size else float("nan")


def _nan_estimate(method: str) -> AngleEstimate:
    return AngleEstimate(method=method, mean_deg=float("nan"), sd_deg=float("nan"), n=0,
                         values_deg=[])


def _estimate(method: str, values_deg: np.ndarray) -> AngleEstimate:
    v = np.asarray(values_deg, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return _nan_estimate(method)
    sd = float(np.std(v, ddof=1)) if v.size > 1 else float("nan")
    return AngleEstimate(method=method, mean_deg=float(v.mean()), sd_deg=sd, n=int(v.size),
                         values_deg=[float(x) for x in v])


def _line_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares y = a + b x; returns (a, b). Closed form: no warnings on degenerate x."""
    xm, ym = x.mean(), y.mean()
    sxx = np.sum((x - xm) ** 2)
    if sxx <= 0.0:
        return float("nan"), float("nan")
    b = float(np.sum((x - xm) * (y - ym)) / sxx)
    return float(ym - b * xm), b


def _robust_line_fit(x: np.ndarray, y: np.ndarray, max_points: int = 400) -> tuple[float, float]:
    """Theil-Sen line (median of pairwise slopes): a protrusion covering under about a quarter
    of the points does not tilt it, as a line drawn by eye along a flank ignores a nut standing
    on end. At most ``max_points`` evenly spaced points enter (cost O(n^2))."""
    from scipy.stats import theilslopes

    if x.size > max_points:
        keep = np.linspace(0, x.size - 1, max_points).round().astype(np.int64)
        x, y = x[keep], y[keep]
    slope, intercept = theilslopes(y, x)[:2]
    return float(intercept), float(slope)


def _bottom_layer(pos: np.ndarray, rad: np.ndarray, plate_z: float,
                  layer: float | None = None) -> np.ndarray:
    """(n,) bool: spheres whose bottom is less than ``layer`` (default mean radius) above the
    plate; all spheres if none is."""
    layer = float(rad.mean()) if layer is None else float(layer)
    bottom = (pos[:, 2] - rad - plate_z) < layer
    if not bottom.any():
        bottom[:] = True
    return bottom


def _measurable(pos: np.ndarray, rad: np.ndarray, plate_z: float, size: float) -> bool:
    """Whether the pile is wide enough to have flanks: its own base radius (98 % of the bottom
    layer's outer extent about the layer's centroid, so an off-axis heap is judged by its own
    size) is at least ``MIN_PILE_RADIUS_BINS`` particle sizes."""
    if rad.size == 0 or not (np.isfinite(size) and size > 0.0):
        return False
    bottom = _bottom_layer(pos, rad, plate_z)
    centre = pos[bottom, :2].mean(axis=0)
    extent = np.hypot(*(pos[bottom, :2] - centre).T) + rad[bottom]
    return bool(np.quantile(extent, 0.98) >= MIN_PILE_RADIUS_BINS * size)


# --------------------------------------------------------------------------------------------
# pile membership and size


def pile_members(sphere_pos, sphere_radius, sphere_body, gap: float = 1e-3,
                 axis_xy=(0.0, 0.0), n_bodies: int | None = None) -> np.ndarray:
    """Bodies in the main pile: (n_bodies,) bool.

    Two bodies are linked when any of their spheres are closer than ``gap`` (m, surface to
    surface; overlapping contacts count). The pile is the connected cluster with the most
    bodies; on a tie, the one holding the sphere nearest the axis horizontally. Nuts that rolled
    away and lie apart are not in it. ``n_bodies`` defaults to max(sphere_body) + 1; bodies with
    no (finite) sphere are never members.
    """
    pos = np.asarray(sphere_pos, dtype=np.float64).reshape(-1, 3)
    rad = np.asarray(sphere_radius, dtype=np.float64).reshape(-1)
    body = np.asarray(sphere_body).reshape(-1).astype(np.int64)
    if not (pos.shape[0] == rad.shape[0] == body.shape[0]):
        raise ValueError("sphere_pos, sphere_radius and sphere_body must have the same length")
    if body.size and body.min() < 0:
        raise ValueError("sphere_body indices must be >= 0")
    nb = int(n_bodies) if n_bodies is not None else (int(body.max()) + 1 if body.size else 0)
    if body.size and body.max() >= nb:
        raise ValueError(f"sphere_body has index {int(body.max())} >= n_bodies={nb}")
    mask = np.zeros(nb, dtype=bool)
    ok = np.all(np.isfinite(pos), axis=1) & np.isfinite(rad) & (rad > 0.0)
    pos, rad, body = pos[ok], rad[ok], body[ok]
    if body.size == 0:
        return mask
    ax, ay = _axis(axis_xy)
    tree = cKDTree(pos)
    pairs = tree.query_pairs(r=2.0 * float(rad.max()) + float(gap), output_type="ndarray")
    if pairs.size:
        i, j = pairs[:, 0], pairs[:, 1]
        dist = np.linalg.norm(pos[i] - pos[j], axis=1)
        link = (dist - rad[i] - rad[j] < gap) & (body[i] != body[j])
        bi, bj = body[i[link]], body[j[link]]
    else:
        bi = bj = np.zeros(0, dtype=np.int64)
    graph = coo_matrix((np.ones(bi.size), (bi, bj)), shape=(nb, nb))
    _, labels = connected_components(graph, directed=False)
    has_sphere = np.zeros(nb, dtype=bool)
    has_sphere[body] = True
    size = np.bincount(labels[has_sphere], minlength=labels.max() + 1)
    best = np.flatnonzero(size == size.max())
    if best.size > 1:
        # tie: the cluster holding the sphere nearest the axis
        dxy = np.hypot(pos[:, 0] - ax, pos[:, 1] - ay)
        sphere_label = labels[body]
        cand = np.isin(sphere_label, best)
        label = sphere_label[cand][np.argmin(dxy[cand])]
    else:
        label = best[0]
    mask[:] = (labels == label) & has_sphere
    return mask


def pile_height(sphere_pos, sphere_radius, plate_z: float = 0.0) -> float:
    """Pile height H (m) above the plate: top of the highest sphere. NaN when empty."""
    pos, rad = _spheres(sphere_pos, sphere_radius)
    if rad.size == 0:
        return float("nan")
    return float(np.max(pos[:, 2] + rad) - plate_z)


def pile_base_radius(sphere_pos, sphere_radius, axis_xy=(0.0, 0.0), plate_z: float = 0.0,
                     quantile: float = 0.98, layer: float | None = None) -> float:
    """Base radius (m): ``quantile`` of |xy - axis| + r over the bottom-layer spheres.

    Bottom layer: sphere bottom (z - r) less than ``layer`` above the plate (default one mean
    element radius); if no sphere qualifies, all spheres are used. NaN when empty.
    """
    pos, rad = _spheres(sphere_pos, sphere_radius)
    if rad.size == 0:
        return float("nan")
    ax, ay = _axis(axis_xy)
    bottom = _bottom_layer(pos, rad, plate_z, layer)
    extent = np.hypot(pos[bottom, 0] - ax, pos[bottom, 1] - ay) + rad[bottom]
    return float(np.quantile(extent, quantile))


# --------------------------------------------------------------------------------------------
# surface method


def _distance_to_cells(rho, phi, r0, r1, phi0, phi1):
    """Horizontal distance (m) from points (rho, phi) to annular-sector cells, elementwise.

    Cell: radii [r0, r1], azimuths [phi0, phi1] (phi1 - phi0 <= 2 pi). Inside the azimuth range
    the nearest point is radial; outside it lies on one of the two bounding radial segments.
    """
    width = phi1 - phi0
    inside = np.mod(phi - phi0, 2.0 * np.pi) <= width
    d_radial = np.maximum(np.maximum(r0 - rho, rho - r1), 0.0)
    d_edge = np.full(rho.shape, np.inf)
    for edge in (phi0, phi1):
        along = rho * np.cos(phi - edge)
        across = rho * np.sin(phi - edge)
        d_edge = np.minimum(d_edge, np.hypot(along - np.clip(along, r0, r1), across))
    return np.where(inside, d_radial, d_edge)


def surface_heights(sphere_pos, sphere_radius, axis_xy=(0.0, 0.0), plate_z: float = 0.0,
                    n_sectors: int = 8, bin_width: float | None = None,
                    sector_overlap: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Highest surface point per (sector, radial bin), above the plate.

    Returns ``r_centre`` (n_bins,) m, the bin centres, and ``height`` (n_sectors, n_bins) m,
    NaN where no sphere reaches the cell. Sector k covers azimuths [k, k+1) * 2 pi / n_sectors
    from +x; bin j covers radii [j, j+1) * bin_width from the axis. A sphere counts in every
    cell its horizontal disk reaches, with the height of its highest point over the cell,
    z + sqrt(r^2 - d^2), d the horizontal distance from its centre to the cell: the cell holds
    the true highest point of the pile surface over it. ``sector_overlap=False`` counts a
    sphere only in its centre's sector (radial reach still counted), for comparison.
    """
    if int(n_sectors) < 1:
        raise ValueError(f"n_sectors must be >= 1, got {n_sectors}")
    n_sectors = int(n_sectors)
    pos, rad = _spheres(sphere_pos, sphere_radius)
    ax, ay = _axis(axis_xy)
    if rad.size == 0:
        return np.zeros(0), np.zeros((n_sectors, 0))
    w = _default_bin_width(rad) if bin_width is None else float(bin_width)
    if not (np.isfinite(w) and w > 0.0):
        raise ValueError(f"bin_width must be positive, got {bin_width!r}")
    dx, dy = pos[:, 0] - ax, pos[:, 1] - ay
    rs = np.hypot(dx, dy)
    phi = np.mod(np.arctan2(dy, dx), 2.0 * np.pi)
    sector_width = 2.0 * np.pi / n_sectors
    sector = np.minimum((phi / sector_width).astype(np.int64), n_sectors - 1)
    zc = pos[:, 2] - plate_z
    n_bins = int(np.ceil(np.max(rs + rad) / w)) + 1
    best = np.full((n_sectors, n_bins), -np.inf)
    centre_bin = np.floor(rs / w).astype(np.int64)
    reach = int(np.ceil(rad.max() / w)) + 1
    if sector_overlap and n_sectors > 1:
        # Angular reach of a disk seen from the axis; a disk over the axis reaches every sector.
        half_angle = np.where(rs > rad, np.arcsin(np.minimum(rad / np.maximum(rs, 1e-300), 1.0)),
                              np.pi)
        s_reach = min(int(np.ceil(half_angle.max() / sector_width)) + 1, n_sectors // 2 + 1)
    else:
        s_reach = 0
    # One pass per (bin offset, sector offset) from the centre's cell, vectorised over spheres;
    # revisiting a cell (offsets wrapping round the axis) is harmless under a maximum.
    for s_off in range(-s_reach, s_reach + 1):
        k = np.mod(sector + s_off, n_sectors)
        phi0 = k * sector_width
        for off in range(-reach, reach + 1):
            j = centre_bin + off
            valid = (j >= 0) & (j < n_bins)
            lo = j * w
            if s_off == 0:
                d = np.maximum(np.maximum(lo - rs, rs - (lo + w)), 0.0)
            else:
                d = _distance_to_cells(rs, phi, lo, lo + w, phi0, phi0 + sector_width)
            ok = valid & (d < rad)
            if not ok.any():
                continue
            h = zc[ok] + np.sqrt(rad[ok] ** 2 - d[ok] ** 2)
            np.maximum.at(best, (k[ok], j[ok]), h)
    best[~np.isfinite(best)] = np.nan
    return (np.arange(n_bins) + 0.5) * w, best


def _surface_from_heights(r_centre, height, base_radius, window):
    """Per-sector angles (deg), NaN for sectors with fewer than 3 usable bins."""
    n_sectors = height.shape[0]
    angles = np.full(n_sectors, np.nan)
    if not np.isfinite(base_radius):
        return angles
    lo, hi = window[0] * base_radius, window[1] * base_radius
    in_window = (r_centre >= lo) & (r_centre <= hi)
    for k in range(n_sectors):
        use = in_window & np.isfinite(height[k])
        if use.sum() < 3:
            continue
        _, b = _line_fit(r_centre[use], height[k, use])
        angles[k] = np.degrees(np.arctan(abs(b)))
    return angles


def surface_angle(sphere_pos, sphere_radius, axis_xy=(0.0, 0.0), plate_z: float = 0.0,
                  n_sectors: int = 8, bin_width: float | None = None,
                  window: tuple[float, float] = (0.15, 0.85),
                  base_radius: float | None = None) -> AngleEstimate:
    """Surface-method angle of repose (deg) over ``n_sectors`` sectors.

    Pass the pile's spheres only (see ``pile_members``). ``bin_width`` m (default 2 x mean
    radius); ``window`` the fitted range as fractions of the base radius (``base_radius`` m,
    default ``pile_base_radius``). NaN with n = 0 for empty or too small piles.
    """
    pos, rad = _spheres(sphere_pos, sphere_radius)
    if rad.size == 0:
        return _nan_estimate("surface")
    w = _default_bin_width(rad) if bin_width is None else float(bin_width)
    big_r = (pile_base_radius(pos, rad, axis_xy, plate_z) if base_radius is None
             else float(base_radius))
    if not _measurable(pos, rad, plate_z, w):
        return _nan_estimate("surface")
    r_c, h = surface_heights(pos, rad, axis_xy, plate_z, n_sectors, w)
    return _estimate("surface", _surface_from_heights(r_c, h, big_r, window))


# --------------------------------------------------------------------------------------------
# silhouette method


def _view_u(pos: np.ndarray, axis: tuple[float, float], azimuth: float) -> np.ndarray:
    """Horizontal view-plane coordinate (m) of points for a view along azimuth (rad)."""
    return -np.sin(azimuth) * (pos[:, 0] - axis[0]) + np.cos(azimuth) * (pos[:, 1] - axis[1])


def silhouette_outline(sphere_pos, sphere_radius, azimuth_deg: float, axis_xy=(0.0, 0.0),
                       plate_z: float = 0.0, du: float | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Upper outline of the pile seen along azimuth ``azimuth_deg`` (deg from +x).

    Returns ``u`` (m,) m, the grid of horizontal view-plane coordinates (along (-sin a, cos a, 0)
    from the axis, spacing ``du``, default mean radius / 8), and ``height`` (m,) m above the
    plate, max over spheres of z + sqrt(r^2 - (u - u_s)^2); NaN where no sphere covers u.
    """
    pos, rad = _spheres(sphere_pos, sphere_radius)
    if rad.size == 0:
        return np.zeros(0), np.zeros(0)
    axis = _axis(axis_xy)
    step = float(rad.mean()) / 8.0 if du is None else float(du)
    if not (np.isfinite(step) and step > 0.0):
        raise ValueError(f"du must be positive, got {du!r}")
    us = _view_u(pos, axis, np.radians(float(azimuth_deg)))
    zc = pos[:, 2] - plate_z
    u0 = float(np.min(us - rad))
    n = int(np.floor((np.max(us + rad) - u0) / step)) + 1
    u = u0 + step * np.arange(n)
    out = np.full(n, -np.inf)
    first = np.ceil((us - rad - u0) / step).astype(np.int64)
    last = np.floor((us + rad - u0) / step).astype(np.int64)
    span = int(np.max(last - first)) + 1 if rad.size else 0
    # One pass per grid offset within a sphere's shadow, vectorised over the spheres.
    for k in range(span):
        i = first + k
        ok = (i <= last) & (i >= 0) & (i < n)
        if not ok.any():
            continue
        q = rad[ok] ** 2 - (u[i[ok]] - us[ok]) ** 2
        h = zc[ok] + np.sqrt(np.maximum(q, 0.0))
        np.maximum.at(out, i[ok], h)
    out[~np.isfinite(out)] = np.nan
    return u, out


def _fit_flanks(u: np.ndarray, h: np.ndarray, window: tuple[float, float], min_width: float,
                flank_from: str = "crest"):
    """Apex u and the (a, b, u_start, u_end, crest, toe) fits of the left and right flanks.

    A flank runs from its crest to its toe, the toe being the outermost covered u. With
    ``flank_from="crest"`` the crest is the outermost outline point on that side within 10 % of
    the top height (the shoulder of a flat or rounded top; next to the apex on a sharp cone);
    if crest-to-toe is narrower than ``min_width`` (a flat heap is all "top"), the flank is taken
    from the apex instead. With ``flank_from="axis"`` every flank starts at the pile's axis
    (u = 0, where the tube stood), so a nut standing on end near the top (a spire) cannot move
    the window, and the line is a Theil-Sen fit, so a protrusion inside the window does not tilt
    it either. A fit that cannot be made is None.
    """
    covered = np.isfinite(h)
    if covered.sum() < 2 * _MIN_FLANK_POINTS:
        return float("nan"), [None, None]
    top = np.nanmax(h)
    near_top = covered & (h >= 0.9 * top)
    apex = float(np.median(u[near_top]))
    u_cov = u[covered]
    shoulders = (float(u[near_top].min()), float(u[near_top].max()))
    fits: list[tuple[float, float, float, float, float, float] | None] = []
    for toe, shoulder in zip((float(u_cov.min()), float(u_cov.max())), shoulders, strict=True):
        if flank_from == "axis":
            crest = 0.0
        else:
            crest = shoulder if abs(toe - shoulder) >= min_width else apex
        extent = abs(toe - crest)
        if extent < min_width:
            fits.append(None)
            continue
        sign = np.sign(toe - crest)
        a_lo, a_hi = crest + sign * window[0] * extent, crest + sign * window[1] * extent
        u_start, u_end = min(a_lo, a_hi), max(a_lo, a_hi)
        use = covered & (u >= u_start) & (u <= u_end)
        if use.sum() < _MIN_FLANK_POINTS:
            fits.append(None)
            continue
        if flank_from == "axis":
            a, b = _robust_line_fit(u[use], h[use])
        else:
            a, b = _line_fit(u[use], h[use])
        fits.append(None if not np.isfinite(b) else (a, b, u_start, u_end, crest, toe))
    return apex, fits


def silhouette_angle(sphere_pos, sphere_radius, axis_xy=(0.0, 0.0), plate_z: float = 0.0,
                     n_views: int = 8, du: float | None = None,
                     window: tuple[float, float] = (0.15, 0.85),
                     particle_size: float | None = None,
                     flank_from: str = "crest") -> SilhouetteResult:
    """Silhouette angle of repose: left and right flanks of ``n_views`` side views.

    Views at azimuths k * 180 / n_views deg (k = 0 .. n_views-1; 180 deg on is the mirror
    image). Pass the pile's spheres only. ``window``: fitted part of each flank as fractions of
    its horizontal extent from the crest, or from the axis with ``flank_from="axis"`` (module
    docstring). ``particle_size`` m (default
    2 x mean radius): a flank narrower than 3 particle sizes is not fitted. NaN with n = 0 for
    empty or tiny piles.
    """
    if int(n_views) < 1:
        raise ValueError(f"n_views must be >= 1, got {n_views}")
    if flank_from not in FLANK_REFERENCES:
        raise ValueError(f"flank_from must be one of {FLANK_REFERENCES}, got {flank_from!r}")
    n_views = int(n_views)
    pos, rad = _spheres(sphere_pos, sphere_radius)
    azimuths = np.arange(n_views) * 180.0 / n_views
    per_view = np.full((n_views, 2), np.nan)
    apex_u = np.full(n_views, np.nan)
    flanks: list[FlankLine] = []
    if rad.size == 0:
        return SilhouetteResult(_nan_estimate("silhouette"), azimuths, per_view, apex_u, flanks)
    size = _default_bin_width(rad) if particle_size is None else float(particle_size)
    if not _measurable(pos, rad, plate_z, size):
        return SilhouetteResult(_nan_estimate("silhouette"), azimuths, per_view, apex_u, flanks)
    for v, az in enumerate(azimuths):
        u, h = silhouette_outline(pos, rad, az, axis_xy, plate_z, du)
        apex, fits = _fit_flanks(u, h, window, MIN_PILE_RADIUS_BINS * size, flank_from)
        apex_u[v] = apex
        for side_index, (side, fit) in enumerate(zip(("left", "right"), fits, strict=True)):
            if fit is None:
                continue
            a, b, u_start, u_end, crest, toe = fit
            angle = float(np.degrees(np.arctan(abs(b))))
            per_view[v, side_index] = angle
            flanks.append(FlankLine(view_index=v, azimuth_deg=float(az), side=side, slope=b,
                                    intercept_m=a + plate_z, u_start_m=u_start, u_end_m=u_end,
                                    angle_deg=angle, crest_u_m=crest, toe_u_m=toe))
    return SilhouetteResult(_estimate("silhouette", per_view.ravel()), azimuths, per_view,
                            apex_u, flanks)


# --------------------------------------------------------------------------------------------
# height ratio and profile


def height_ratio_angle(sphere_pos, sphere_radius, axis_xy=(0.0, 0.0), plate_z: float = 0.0,
                       base_radius: float | None = None,
                       particle_size: float | None = None) -> float:
    """atan(2H / D) in degrees: H pile height, D = 2 x base radius. NaN for tiny piles."""
    pos, rad = _spheres(sphere_pos, sphere_radius)
    if rad.size == 0:
        return float("nan")
    big_r = (pile_base_radius(pos, rad, axis_xy, plate_z) if base_radius is None
             else float(base_radius))
    size = _default_bin_width(rad) if particle_size is None else float(particle_size)
    if not _measurable(pos, rad, plate_z, size):
        return float("nan")
    return float(np.degrees(np.arctan2(2.0 * pile_height(pos, rad, plate_z), 2.0 * big_r)))


def pile_profile(sphere_pos, sphere_radius, axis_xy=(0.0, 0.0), plate_z: float = 0.0,
                 n_sectors: int = 8, bin_width: float | None = None) -> PileProfile:
    """h(r): highest surface point per radial bin, mean over the sectors that have one (mm).

    Bins as in ``surface_heights``; bins no sector reaches are left out.
    """
    r_c, h = surface_heights(sphere_pos, sphere_radius, axis_xy, plate_z, n_sectors, bin_width)
    return _profile_from_heights(r_c, h)


def _profile_from_heights(r_c: np.ndarray, h: np.ndarray) -> PileProfile:
    have = np.isfinite(h)
    count = have.sum(axis=0)
    keep = count > 0
    mean = np.where(have, h, 0.0).sum(axis=0)[keep] / count[keep]
    return PileProfile(r_mm=[float(x) for x in r_c[keep] * 1e3],
                       h_mm=[float(x) for x in mean * 1e3])


# --------------------------------------------------------------------------------------------
# all together


def measure_pile(sphere_pos, sphere_radius, sphere_body, axis_xy=(0.0, 0.0),
                 plate_z: float = 0.0, n_sectors: int = 8, n_views: int = 8, *,
                 gap: float = 1e-3, bin_width: float | None = None,
                 surface_window: tuple[float, float] = (0.15, 0.85),
                 flank_window: tuple[float, float] = (0.15, 0.85),
                 du: float | None = None, n_bodies: int | None = None,
                 flank_from: str = "crest") -> PileMeasurement:
    """Measure a final pile state (all spheres of the scene; SI arrays, see module docstring).

    Finds the main pile (``pile_members``), then measures on its spheres only: surface and
    silhouette angles, atan(2H/D), height, base radius and profile. Never raises for empty or
    tiny piles: their angles are NaN with n = 0.
    """
    pos = np.asarray(sphere_pos, dtype=np.float64).reshape(-1, 3)
    rad = np.asarray(sphere_radius, dtype=np.float64).reshape(-1)
    body = np.asarray(sphere_body).reshape(-1).astype(np.int64)
    axis = _axis(axis_xy)
    plate_z = float(plate_z)
    mask = pile_members(pos, rad, body, gap=gap, axis_xy=axis, n_bodies=n_bodies)
    in_pile = mask[body] if body.size else np.zeros(0, dtype=bool)
    p_pos, p_rad = _spheres(pos[in_pile], rad[in_pile])

    w = _default_bin_width(p_rad) if bin_width is None else float(bin_width)
    big_r = pile_base_radius(p_pos, p_rad, axis, plate_z)
    height = pile_height(p_pos, p_rad, plate_z)
    r_c, h = surface_heights(p_pos, p_rad, axis, plate_z, n_sectors, w if p_rad.size else None)
    if _measurable(p_pos, p_rad, plate_z, w):
        surface = _estimate("surface", _surface_from_heights(r_c, h, big_r, surface_window))
    else:
        surface = _nan_estimate("surface")
    sil = silhouette_angle(p_pos, p_rad, axis, plate_z, n_views, du, flank_window, w,
                           flank_from)
    ratio = height_ratio_angle(p_pos, p_rad, axis, plate_z, big_r, w) if p_rad.size else np.nan
    return PileMeasurement(
        surface=surface,
        silhouette=sil.estimate,
        height_ratio_angle_deg=float(ratio),
        pile_height_mm=float(height * 1e3),
        pile_base_radius_mm=float(big_r * 1e3),
        profile=_profile_from_heights(r_c, h),
        n_in_pile=int(mask.sum()),
        pile_mask=mask,
        flanks=sil.flanks,
        view_azimuth_deg=[float(a) for a in sil.view_azimuth_deg],
        silhouette_per_view_deg=sil.per_view_deg,
        axis_xy=axis,
        plate_z=plate_z,
        bin_width_m=float(w),
        pile_base_radius_m=float(big_r),
    )

"""Rigid multi-sphere clump templates: mass properties of the union volume, principal axes.

A template is a rigid set of overlapping element spheres. Its mass, centre of mass and inertia
tensor are those of the *union* of the spheres (overlaps counted once, docs/physics.md "Rigid
clumps"); summing the spheres instead overstates the volume of two unit spheres 1 r apart by
18.5 %. The template is stored in its principal-axis body frame, centred on the centre of mass,
so the rigid-body integrator needs only the three principal moments.

Two integrators, both deterministic:

- ``axial`` (all centres on one line, e.g. the study's nut): the union's cross-section normal to
  the line is a disk of radius rho(t) = max_k sqrt(r_k^2 - (t - t_k)^2). Between the breakpoints
  (sphere ends t_k +- r_k and the crossings of two profiles) a single sphere dominates, so
  rho^2 is a quadratic in t and every moment integrand is a polynomial of degree <= 6;
  8-point Gauss-Legendre per piece is exact to rounding.
- ``grid`` (general layouts): columns on a fine 2-D grid normal to the longest extent; along each
  column the union is a union of intervals, integrated exactly; the 2-D quadrature is the
  midpoint rule over the columns (the "sub-cell sampling" is exact in the column direction).
  Relative error is about 1e-5 at the default ``n_grid=600`` (tests compare with the exact
  two-sphere values), run time well under 1 s for 7 spheres, memory bounded by chunking.

Units: templates are SI (m). ``make_template`` takes mm by default because that is how users
type clump tables (docs/study.md section 3).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "ClumpTemplate",
    "make_template",
    "sphere_template",
    "template_from_spec",
    "NUT_SPHERES_MM",
    "NUT_TEMPLATE",
]

# Gauss-Legendre rule used on each polynomial piece of the axial integrand (exact to degree 15).
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(8)

# Relative tolerance under which two principal moments are treated as equal (degenerate axes):
# inside a degenerate subspace the axes are chosen closest to the input axes, so symmetric
# templates get a deterministic frame instead of one picked by quadrature noise (the grid
# integrator's is ~1e-5). Merging moments that truly differ by < 1e-4 leaves off-diagonal terms
# below 1e-4 of the trace, far under the 0.1 % accuracy the integration promises.
_DEGENERATE_RTOL = 1e-4

# Bound on the temporary (columns x spheres) arrays of the grid integrator, elements per chunk
# (about 10 float64 arrays of this size live at once: ~130 MB).
_GRID_CHUNK_ELEMENTS = 1_600_000


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class ClumpTemplate:
    """A rigid clump in its principal-axis body frame, SI units.

    Attributes
    ----------
    name : str
    sphere_pos : (k, 3) float, m
        Element-sphere centres in the body frame (principal axes, centre of mass at the origin).
    sphere_radius : (k,) float, m
    volume : float, m^3
        Volume of the union of the spheres (overlaps counted once).
    inertia_unit_density : (3,) float, m^5
        Principal moments of inertia for density 1 (I = density * inertia_unit_density),
        ordered I1 <= I2 <= I3 about body axes x, y, z.
    bounding_radius : float, m
        max_k |sphere_pos_k| + r_k: radius of the sphere about the COM enclosing the clump.
    rotation : (3, 3) float
        Proper rotation from the input frame to the body frame:
        ``sphere_pos = (input_pos - input_com) @ rotation.T``.
    input_com : (3,) float, m
        Centre of mass in the input frame.

    Equality and hashing are by identity (``eq=False``): templates hold arrays, and the engine
    keys tables by template object or index, never by value. Arrays are read-only.
    """

    name: str
    sphere_pos: np.ndarray
    sphere_radius: np.ndarray
    volume: float
    inertia_unit_density: np.ndarray
    bounding_radius: float
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    input_com: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        # Frozen dataclass: set the read-only copies through object.__setattr__.
        for name in ("sphere_pos", "sphere_radius", "inertia_unit_density", "rotation",
                     "input_com"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))
        object.__setattr__(self, "volume", float(self.volume))
        object.__setattr__(self, "bounding_radius", float(self.bounding_radius))
        if self.sphere_pos.ndim != 2 or self.sphere_pos.shape[1] != 3:
            raise ValueError(f"sphere_pos must have shape (k, 3), got {self.sphere_pos.shape}")
        if self.sphere_radius.shape != (self.sphere_pos.shape[0],):
            raise ValueError("sphere_radius must have shape (k,) matching sphere_pos")
        if self.inertia_unit_density.shape != (3,):
            raise ValueError("inertia_unit_density must have shape (3,)")

    @property
    def n_spheres(self) -> int:
        return int(self.sphere_radius.shape[0])

    def mass(self, density: float) -> float:
        """Mass (kg) at ``density`` (kg/m^3)."""
        return float(density) * self.volume

    def inertia(self, density: float) -> np.ndarray:
        """Principal moments (3,) in kg m^2 at ``density`` (kg/m^3)."""
        return float(density) * self.inertia_unit_density

    def scaled(self, s: float) -> ClumpTemplate:
        """The same shape scaled by length factor ``s`` (volume s^3, inertia s^5)."""
        s = float(s)
        if not (np.isfinite(s) and s > 0.0):
            raise ValueError(f"scale factor must be a positive finite number, got {s}")
        return ClumpTemplate(
            name=self.name,
            sphere_pos=self.sphere_pos * s,
            sphere_radius=self.sphere_radius * s,
            volume=self.volume * s**3,
            inertia_unit_density=self.inertia_unit_density * s**5,
            bounding_radius=self.bounding_radius * s,
            rotation=self.rotation,
            input_com=self.input_com * s,
        )

    def to_dict(self) -> dict:
        """JSON-serialisable description (SI units)."""
        return {
            "name": self.name,
            "units": "m",
            "n_spheres": self.n_spheres,
            "sphere_pos": self.sphere_pos.tolist(),
            "sphere_radius": self.sphere_radius.tolist(),
            "volume": self.volume,
            "inertia_unit_density": self.inertia_unit_density.tolist(),
            "bounding_radius": self.bounding_radius,
            "rotation": self.rotation.tolist(),
            "input_com": self.input_com.tolist(),
        }


# --------------------------------------------------------------------------------------------
# input handling


def _parse_spheres(spheres: Iterable[Sequence[float]], scale: float) -> np.ndarray:
    """(k, 4) float array of (x, y, z, r) in m, with errors naming the offending sphere."""
    rows = list(spheres)
    if len(rows) == 0:
        raise ValueError("a clump template needs at least one sphere")
    out = np.empty((len(rows), 4), dtype=np.float64)
    for i, row in enumerate(rows):
        try:
            values = np.asarray(row, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"sphere {i}: expected 4 numbers (x, y, z, r), got {row!r}") from exc
        if values.shape != (4,):
            raise ValueError(f"sphere {i}: expected 4 numbers (x, y, z, r), got {row!r}")
        if not np.all(np.isfinite(values)):
            raise ValueError(f"sphere {i}: all of x, y, z, r must be finite, got {row!r}")
        if values[3] <= 0.0:
            raise ValueError(f"sphere {i}: radius must be positive, got {values[3]!r}")
        out[i] = values * scale
    return out


# --------------------------------------------------------------------------------------------
# integrators: both return (volume, centre of mass (3,), inertia tensor about the COM (3, 3)),
# density 1, in the frame of the given centres.


def _collinear_direction(centres: np.ndarray, radii: np.ndarray) -> np.ndarray | None:
    """Unit direction of the line through all centres, or None if they are not collinear."""
    rel = centres - centres.mean(axis=0)
    if np.max(np.abs(rel), initial=0.0) <= 1e-12 * radii.max():
        return np.array([1.0, 0.0, 0.0])  # one centre (or coincident ones): any axis works
    _, _, vt = np.linalg.svd(rel, full_matrices=False)
    u = vt[0]
    perp = rel - np.outer(rel @ u, u)
    if np.max(np.linalg.norm(perp, axis=1)) > 1e-9 * radii.max():
        return None
    return u


def _integrate_axial(centres: np.ndarray, radii: np.ndarray, u: np.ndarray):
    """Exact-to-rounding mass properties of a union of spheres whose centres lie on line u."""
    c0 = centres.mean(axis=0)
    t = (centres - c0) @ u
    r2 = radii**2
    # Breakpoints: sphere ends, and where two profiles r_i^2-(s-t_i)^2 = r_j^2-(s-t_j)^2 cross
    # (a linear equation in s, hence one crossing per pair).
    points = [t - radii, t + radii]
    i, j = np.triu_indices(t.size, k=1)
    dt = t[j] - t[i]
    ok = np.abs(dt) > 0.0
    s_cross = 0.5 * (t[i][ok] + t[j][ok]) + (r2[i][ok] - r2[j][ok]) / (2.0 * dt[ok])
    points.append(s_cross)
    lo, hi = (t - radii).min(), (t + radii).max()
    br = np.unique(np.clip(np.concatenate(points), lo, hi))
    a, b = br[:-1], br[1:]
    half = 0.5 * (b - a)
    mid = 0.5 * (b + a)
    s = mid[:, None] + half[:, None] * _GL_NODES[None, :]  # (pieces, nodes)
    w = half[:, None] * _GL_WEIGHTS[None, :]
    rho2 = np.max(r2[None, None, :] - (s[..., None] - t[None, None, :]) ** 2, axis=-1)
    rho2 = np.maximum(rho2, 0.0)
    vol = np.pi * np.sum(w * rho2)
    s1 = np.pi * np.sum(w * rho2 * s)
    s2 = np.pi * np.sum(w * rho2 * s * s)
    q = np.pi * np.sum(w * rho2 * rho2)
    tc = s1 / vol
    i_axial = 0.5 * q  # sum of thin disks: (1/2) rho^2 dm
    i_trans = 0.25 * q + (s2 - vol * tc * tc)  # (1/4) rho^2 dm + parallel axis
    com = c0 + tc * u
    uu = np.outer(u, u)
    tensor = i_axial * uu + i_trans * (np.eye(3) - uu)
    return vol, com, tensor


def _integrate_grid(centres: np.ndarray, radii: np.ndarray, n_grid: int):
    """Mass properties by exact integration along columns on an n_grid x n_grid-ish 2-D grid."""
    c0 = centres.mean(axis=0)
    p = centres - c0  # centred coordinates keep the cubic moments well conditioned
    lo = (p - radii[:, None]).min(axis=0)
    hi = (p + radii[:, None]).max(axis=0)
    ext = hi - lo
    ax = int(np.argmax(ext))  # integrate along the longest extent: fewest columns
    other = [d for d in range(3) if d != ax]
    h = ext[other].max() / n_grid
    ny = max(1, int(np.ceil(ext[other[0]] / h)))
    nz = max(1, int(np.ceil(ext[other[1]] / h)))
    # Cell centres; the grid is centred on the bounding box so symmetric layouts stay symmetric.
    gy = lo[other[0]] + 0.5 * (ext[other[0]] - ny * h) + h * (np.arange(ny) + 0.5)
    gz = lo[other[1]] + 0.5 * (ext[other[1]] - nz * h) + h * (np.arange(nz) + 0.5)
    cy, cz = p[:, other[0]], p[:, other[1]]
    cx = p[:, ax]
    r2 = radii**2
    k = radii.size
    chunk = max(1, _GRID_CHUNK_ELEMENTS // k)
    yy_all, zz_all = np.meshgrid(gy, gz, indexing="ij")
    yy_all, zz_all = yy_all.ravel(), zz_all.ravel()
    acc = np.zeros(10)  # V, Sx, Sy, Sz, Sxx, Syy, Szz, Sxy, Sxz, Syz
    for start in range(0, yy_all.size, chunk):
        yy = yy_all[start:start + chunk]
        zz = zz_all[start:start + chunk]
        s = r2[None, :] - (yy[:, None] - cy[None, :]) ** 2 - (zz[:, None] - cz[None, :]) ** 2
        hit = s > 0.0
        keep = hit.any(axis=1)  # drop columns that miss every sphere (the box corners)
        if not keep.any():
            continue
        yy, zz, s, hit = yy[keep], zz[keep], s[keep], hit[keep]
        half = np.sqrt(np.where(hit, s, 0.0))
        # A missed sphere becomes a zero-length interval at its centre: it adds nothing below.
        a = cx[None, :] - half
        b = cx[None, :] + half
        order = np.argsort(a, axis=1, kind="stable")
        a = np.take_along_axis(a, order, axis=1)
        b = np.take_along_axis(b, order, axis=1)
        # Intervals sorted by start: the part of interval i not covered by intervals 0..i-1 is
        # [max(a_i, m), max(b_i, max(a_i, m))] with m the running maximum of earlier ends.
        run_end = np.maximum.accumulate(b, axis=1)
        prev_end = np.concatenate([np.full((a.shape[0], 1), -np.inf), run_end[:, :-1]], axis=1)
        new_a = np.maximum(a, prev_end)
        new_b = np.maximum(b, new_a)
        m0 = np.sum(new_b - new_a, axis=1)
        m1 = np.sum(new_b**2 - new_a**2, axis=1) / 2.0
        m2 = np.sum(new_b**3 - new_a**3, axis=1) / 3.0
        # Midpoint rule over the cell; the h^2/12 terms are the exact in-cell second moments
        # of y and z (they matter at the 1e-5 level).
        var_cell = h * h / 12.0
        acc += np.array([
            m0.sum(), m1.sum(), (yy * m0).sum(), (zz * m0).sum(), m2.sum(),
            ((yy * yy + var_cell) * m0).sum(), ((zz * zz + var_cell) * m0).sum(),
            (yy * m1).sum(), (zz * m1).sum(), (yy * zz * m0).sum(),
        ])
    acc *= h * h
    vol = acc[0]
    # Map the (column axis, other0, other1) moments back to x, y, z.
    first = np.zeros(3)
    first[ax], first[other[0]], first[other[1]] = acc[1], acc[2], acc[3]
    second = np.zeros((3, 3))
    idx = [ax, other[0], other[1]]
    second[idx[0], idx[0]] = acc[4]
    second[idx[1], idx[1]] = acc[5]
    second[idx[2], idx[2]] = acc[6]
    for (m, n), val in (((0, 1), acc[7]), ((0, 2), acc[8]), ((1, 2), acc[9])):
        second[idx[m], idx[n]] = second[idx[n], idx[m]] = val
    com_c = first / vol
    second_c = second - vol * np.outer(com_c, com_c)  # second moments about the COM
    tensor = np.trace(second_c) * np.eye(3) - second_c
    return vol, com_c + c0, tensor


# --------------------------------------------------------------------------------------------
# principal axes


def _principal_frame(tensor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal moments (3,) ascending and the rotation (3, 3) from input to body frame.

    Deterministic convention: moments I1 <= I2 <= I3 along body x, y, z. A non-degenerate axis
    points so that its largest-magnitude input component is positive (first such component on
    ties). Inside a degenerate subspace the axes are the input axes projected onto it
    (Gram-Schmidt in x, y, z order), so an axisymmetric clump laid along input x keeps y and z.
    Finally the third axis is flipped if needed to make the frame right-handed.
    """
    tensor = 0.5 * (tensor + tensor.T)
    vals, vecs = np.linalg.eigh(tensor)
    scale = max(abs(vals).max(), np.finfo(float).tiny)
    axes: list[np.ndarray] = []
    moments: list[float] = []
    i = 0
    while i < 3:
        j = i + 1
        while j < 3 and vals[j] - vals[i] <= _DEGENERATE_RTOL * scale:
            j += 1
        group = vecs[:, i:j]
        if j - i == 1:
            v = group[:, 0].copy()
            big = np.flatnonzero(np.abs(v) >= np.abs(v).max() - 1e-12)[0]
            if v[big] < 0:
                v = -v
            axes.append(v)
        else:
            proj = group @ group.T
            basis: list[np.ndarray] = []
            for e in np.eye(3):
                w = proj @ e
                for q in basis:
                    w = w - (w @ q) * q
                norm = np.linalg.norm(w)
                if norm > 1e-6:
                    basis.append(w / norm)
                if len(basis) == j - i:
                    break
            axes.extend(basis)
        moments.extend([float(vals[i:j].mean())] * (j - i))
        i = j
    frame = np.column_stack(axes)  # columns: body axes in input coordinates
    if np.linalg.det(frame) < 0:
        frame[:, 2] = -frame[:, 2]
    return np.array(moments), frame.T


# --------------------------------------------------------------------------------------------
# public constructors


def make_template(
    spheres: Iterable[Sequence[float]],
    name: str = "custom",
    units: str = "mm",
    method: str = "auto",
    n_grid: int = 600,
) -> ClumpTemplate:
    """Build a clump template from element spheres (x, y, z, r).

    Parameters
    ----------
    spheres : sequence of k rows (x, y, z, r), in ``units``
    name : str
    units : "mm" (default, as users type clump tables) or "m"
    method : "auto" (axial when all centres are collinear, else grid), "axial" or "grid"
    n_grid : columns across the largest cross extent for the grid integrator

    Returns a ``ClumpTemplate`` in SI units, moved to its principal frame. Raises ``ValueError``
    naming the sphere index for non-finite values or non-positive radii.
    """
    if units not in ("mm", "m"):
        raise ValueError(f"units must be 'mm' or 'm', got {units!r}")
    if method not in ("auto", "axial", "grid"):
        raise ValueError(f"method must be 'auto', 'axial' or 'grid', got {method!r}")
    if int(n_grid) < 16:
        raise ValueError(f"n_grid must be >= 16, got {n_grid}")
    data = _parse_spheres(spheres, 1e-3 if units == "mm" else 1.0)
    centres, radii = data[:, :3], data[:, 3]
    u = _collinear_direction(centres, radii)
    if method == "axial" and u is None:
        raise ValueError("method='axial' needs all sphere centres on one line")
    if method != "grid" and u is not None:
        vol, com, tensor = _integrate_axial(centres, radii, u)
    else:
        vol, com, tensor = _integrate_grid(centres, radii, int(n_grid))
    moments, rotation = _principal_frame(tensor)
    body_pos = (centres - com) @ rotation.T
    # Exact zeros where rounding left 1e-19 m residues (cosmetic, keeps symmetric clumps tidy).
    body_pos[np.abs(body_pos) < 1e-15] = 0.0
    bounding = float(np.max(np.linalg.norm(body_pos, axis=1) + radii))
    return ClumpTemplate(
        name=name,
        sphere_pos=body_pos,
        sphere_radius=radii,
        volume=vol,
        inertia_unit_density=moments,
        bounding_radius=bounding,
        rotation=rotation,
        input_com=com,
    )


def sphere_template(radius_m: float, name: str = "sphere") -> ClumpTemplate:
    """A one-sphere template of radius ``radius_m`` (m): V = 4/3 pi r^3, I = 2/5 m r^2."""
    r = float(radius_m)
    if not (np.isfinite(r) and r > 0.0):
        raise ValueError(f"sphere radius must be a positive finite number of metres, got {r}")
    vol = 4.0 / 3.0 * np.pi * r**3
    return ClumpTemplate(
        name=name,
        sphere_pos=np.zeros((1, 3)),
        sphere_radius=np.array([r]),
        volume=vol,
        inertia_unit_density=np.full(3, 0.4 * vol * r * r),
        bounding_radius=r,
    )


# The study's ginkgo-nut clump (docs/study.md section 3): 7 spheres on the long axis, mm.
NUT_SPHERES_MM: tuple[tuple[float, float, float, float], ...] = (
    (8.4, 0.0, 0.0, 4.0),
    (5.6, 0.0, 0.0, 5.0),
    (2.8, 0.0, 0.0, 6.5),
    (0.0, 0.0, 0.0, 7.5),
    (-2.8, 0.0, 0.0, 6.5),
    (-5.6, 0.0, 0.0, 5.0),
    (-8.4, 0.0, 0.0, 4.0),
)

NUT_TEMPLATE: ClumpTemplate = make_template(NUT_SPHERES_MM, name="nut", units="mm")


def template_from_spec(spec) -> ClumpTemplate:
    """A template from a user spec.

    ``"nut"`` (the study's 7-sphere clump), ``"sphere:R_mm"`` (one sphere of radius R in mm),
    a list of (x, y, z, r) rows in mm (or that list as JSON text), or a ``ClumpTemplate``
    (returned as is).
    """
    if isinstance(spec, ClumpTemplate):
        return spec
    if isinstance(spec, str) and spec.lstrip().startswith("["):
        # the rows as JSON text (how a stacking setting carries a custom clump)
        try:
            spec = json.loads(spec)
        except ValueError as exc:
            raise ValueError(f"template spec: not a JSON list of (x, y, z, r) rows: {exc}") \
                from exc
    if isinstance(spec, str):
        key = spec.strip().lower()
        if key == "nut":
            return NUT_TEMPLATE
        if key.startswith("sphere:"):
            text = key.split(":", 1)[1]
            try:
                r_mm = float(text)
            except ValueError as exc:
                raise ValueError(
                    f"template spec {spec!r}: radius {text!r} is not a number"
                ) from exc
            if not (np.isfinite(r_mm) and r_mm > 0.0):
                raise ValueError(f"template spec {spec!r}: radius must be positive (mm)")
            return sphere_template(r_mm * 1e-3, name=f"sphere:{r_mm:g}")
        raise ValueError(
            f"unknown template spec {spec!r}: use 'nut', 'sphere:R_mm' or a list of (x, y, z, r) mm"
        )
    try:
        rows = list(spec)
    except TypeError as exc:
        raise ValueError(
            f"template spec must be a string or a list of spheres, got {spec!r}"
        ) from exc
    return make_template(rows, name="custom", units="mm")

"""Pile measurements on synthetic piles whose surface is a known cone, and the output files.

Tolerances. The synthetic piles below are columns of spheres (or a layer of 7-sphere nuts) whose
tops lie on a cone z = (R - r) tan(theta), roughened by +-0.3 r (uniform) at the grain level.
Both the surface method and the silhouette take the *highest* point of a rough surface, in a
cell or along a line of sight, and the expected maximum of the roughness grows with the number
of grains a cell or sight line holds (more towards the toe): this biases the angle low, measured
here at -0.4 deg for the +-0.3 r sphere cones and within +-0.8 deg for the nut layers, with a
scatter of the mean over seeds of 0.1-0.3 deg (sd over sectors ~0.3 deg for spheres and ~2 deg
for nuts, over 8 sectors). A tolerance of 1.5 deg on the mean covers bias plus 3 sd of the
scatter for the sphere cones, and 2 deg for the nut layers, while still catching a wrong
method (e.g. fitting a height window over the toe, or sphere centres instead of tops, moves the
angle by several degrees).
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from engine.dem.templates import NUT_TEMPLATE
from engine.measure import (
    height_ratio_angle,
    measure_pile,
    pile_base_radius,
    pile_height,
    pile_members,
    pile_profile,
    plot_side_view,
    save_state_npz,
    silhouette_angle,
    silhouette_outline,
    surface_angle,
    surface_heights,
    write_vtp,
)
from engine.measure.repose import _distance_to_cells
from engine.result import AngleEstimate, PileProfile

# --------------------------------------------------------------------------------------------
# synthetic piles


def sphere_cone(theta_deg, big_r=0.1, r0=0.004, seed=0, roughness=0.3, centre=(0.0, 0.0),
                plate_z=0.0):
    """Columns of spheres (radius r0) on a jittered hexagonal grid; each column's top touches
    the cone (R - r) tan(theta) +- roughness * r0. Returns (pos (n, 3), radius (n,))."""
    rng = np.random.default_rng(seed)
    t = np.tan(np.radians(theta_deg))
    a = 1.9 * r0  # neighbours overlap slightly, so the pile is one connected cluster
    n = int(big_r / a) + 2
    i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    x = (a * (i + 0.5 * j)).ravel() + rng.uniform(-0.1, 0.1, i.size) * r0
    y = (a * np.sqrt(3.0) / 2.0 * j).ravel() + rng.uniform(-0.1, 0.1, i.size) * r0
    r = np.hypot(x, y)
    keep = r + r0 <= big_r
    cols = []
    for xi, yi, ri in zip(x[keep], y[keep], r[keep], strict=True):
        top = (big_r - ri) * t + rng.uniform(-roughness, roughness) * r0
        z_top = max(top - r0, r0)
        zs = np.arange(r0, z_top, 2.0 * r0)
        if zs.size == 0 or z_top - zs[-1] > 1e-12:
            zs = np.append(zs, z_top)
        cols.append(np.column_stack([np.full(zs.size, xi), np.full(zs.size, yi), zs]))
    pos = np.vstack(cols) + [centre[0], centre[1], plate_z]
    return pos, np.full(pos.shape[0], r0)


def nut_layer_cone(theta_deg, big_r=0.1, spacing=0.016, seed=0):
    """A layer of study nuts lying on a cone: COM 7.5 mm (half width) under the surface along
    its normal, long axis in a random direction of the tangent plane. Returns pos, radius,
    body (7 spheres per nut)."""
    rng = np.random.default_rng(seed)
    th = np.radians(theta_deg)
    n = int(big_r / spacing) + 2
    i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    x = (spacing * (i + 0.5 * j)).ravel()
    y = (spacing * np.sqrt(3.0) / 2.0 * j).ravel()
    pos, rad, body = [], [], []
    line = NUT_TEMPLATE.sphere_pos[:, 0]
    for xi, yi in zip(x, y, strict=True):
        r, f = np.hypot(xi, yi), np.arctan2(yi, xi)
        if r > big_r - 0.008:
            continue
        normal = np.array([np.cos(f) * np.sin(th), np.sin(f) * np.sin(th), np.cos(th)])
        e_phi = np.array([-np.sin(f), np.cos(f), 0.0])
        e_down = np.array([np.cos(f) * np.cos(th), np.sin(f) * np.cos(th), -np.sin(th)])
        psi = rng.uniform(0.0, np.pi)
        com = np.array([xi, yi, (big_r - r) * np.tan(th)]) - 0.0075 * normal
        if com[2] < 0.0075:
            continue  # a nut cannot sink into the plate
        pos.append(com + np.outer(line, np.cos(psi) * e_phi + np.sin(psi) * e_down))
        rad.append(NUT_TEMPLATE.sphere_radius)
        body.append(np.full(7, len(body)))
    return np.vstack(pos), np.concatenate(rad), np.concatenate(body)


def flat_layer(big_r=0.08, r0=0.004, seed=0):
    rng = np.random.default_rng(seed)
    a = 2.05 * r0
    n = int(big_r / a) + 2
    i, j = np.meshgrid(np.arange(-n, n + 1), np.arange(-n, n + 1), indexing="ij")
    x = (a * (i + 0.5 * j)).ravel() + rng.uniform(-0.1, 0.1, i.size) * r0
    y = (a * np.sqrt(3.0) / 2.0 * j).ravel() + rng.uniform(-0.1, 0.1, i.size) * r0
    keep = np.hypot(x, y) + r0 <= big_r
    pos = np.column_stack([x[keep], y[keep], np.full(keep.sum(), r0)])
    return pos, np.full(pos.shape[0], r0)


def nut_at(x, y):
    """One nut lying flat on the plate along x, COM at (x, y)."""
    return NUT_TEMPLATE.sphere_pos + [x, y, 0.0075], NUT_TEMPLATE.sphere_radius.copy()


# --------------------------------------------------------------------------------------------
# angles on known cones


@pytest.mark.parametrize("theta", [30.0, 40.0])
def test_sphere_cone_angles(theta):
    pos, rad = sphere_cone(theta, seed=1)
    m = measure_pile(pos, rad, np.arange(rad.size))
    assert m.n_in_pile == rad.size
    assert m.surface.n == 8 and m.silhouette.n == 16
    assert abs(m.surface.mean_deg - theta) < 1.5
    assert abs(m.silhouette.mean_deg - theta) < 1.5
    assert m.surface.sd_deg < 1.5 and m.silhouette.sd_deg < 1.5
    # an ideal cone: atan(2H/D) is the angle itself (H and R each off by < one roughness)
    assert abs(m.height_ratio_angle_deg - theta) < 1.5
    assert m.pile_base_radius_mm == pytest.approx(100.0, abs=2.0)
    assert m.pile_height_mm == pytest.approx(100.0 * np.tan(np.radians(theta)), abs=2.5)
    assert len(m.surface.values_deg) == 8
    assert len(m.flanks) == 16 and m.silhouette_per_view_deg.shape == (8, 2)


@pytest.mark.parametrize("theta", [30.0, 40.0])
def test_nut_layer_cone_angles(theta):
    pos, rad, body = nut_layer_cone(theta, seed=2)
    m = measure_pile(pos, rad, body)
    # a hollow layer: a few nuts may have no neighbour within 1 mm and drop out
    assert m.n_in_pile >= 0.9 * (body.max() + 1)
    assert abs(m.surface.mean_deg - theta) < 2.0
    assert abs(m.silhouette.mean_deg - theta) < 2.0


def test_truncated_cone_silhouette_skips_the_flat_top():
    # a 40 deg cone cut flat at 60 % of its height (top radius 40 mm of 100): the silhouette
    # fits the flank below the shoulder; the surface method's fixed 15-85 % window of the base
    # radius takes in the plateau, as docs/physics.md defines it, and reads low.
    pos, rad = sphere_cone(40.0, seed=7)
    keep = pos[:, 2] + rad <= 0.6 * 0.1 * np.tan(np.radians(40.0))
    m = measure_pile(pos[keep], rad[keep], np.arange(keep.sum()))
    assert abs(m.silhouette.mean_deg - 40.0) < 1.5
    assert m.surface.mean_deg < 35.0
    for f in m.flanks:
        assert abs(f.crest_u_m) > 0.035  # the crest is the shoulder, not the apex


def test_single_methods_agree_with_measure_pile():
    pos, rad = sphere_cone(35.0, seed=3)
    m = measure_pile(pos, rad, np.arange(rad.size), n_sectors=12, n_views=4)
    s = surface_angle(pos, rad, n_sectors=12)
    v = silhouette_angle(pos, rad, n_views=4)
    assert isinstance(s, AngleEstimate) and s.method == "surface"
    assert s.n == 12 and m.surface.n == 12
    assert s.mean_deg == pytest.approx(m.surface.mean_deg)
    assert v.estimate.mean_deg == pytest.approx(m.silhouette.mean_deg)
    assert v.estimate.n == 8
    np.testing.assert_allclose(v.view_azimuth_deg, [0, 45, 90, 135])
    assert height_ratio_angle(pos, rad) == pytest.approx(m.height_ratio_angle_deg)


def test_off_axis_and_raised_plate_give_the_same_angles():
    pos, rad = sphere_cone(40.0, seed=4)
    m0 = measure_pile(pos, rad, np.arange(rad.size))
    shifted = pos + [0.3, -0.2, 0.05]
    m1 = measure_pile(shifted, rad, np.arange(rad.size), axis_xy=(0.3, -0.2), plate_z=0.05)
    assert m1.surface.mean_deg == pytest.approx(m0.surface.mean_deg, abs=1e-6)
    assert m1.silhouette.mean_deg == pytest.approx(m0.silhouette.mean_deg, abs=1e-6)
    assert m1.pile_height_mm == pytest.approx(m0.pile_height_mm, abs=1e-6)
    assert m1.pile_base_radius_mm == pytest.approx(m0.pile_base_radius_mm, abs=1e-6)


def test_sphere_order_does_not_matter():
    pos, rad = sphere_cone(40.0, seed=5)
    perm = np.random.default_rng(0).permutation(rad.size)
    a = measure_pile(pos, rad, np.arange(rad.size))
    b = measure_pile(pos[perm], rad[perm], np.arange(rad.size))
    assert a.surface.values_deg == b.surface.values_deg
    assert a.silhouette.values_deg == b.silhouette.values_deg


def test_flat_layer_is_about_zero():
    pos, rad = flat_layer()
    m = measure_pile(pos, rad, np.arange(rad.size))
    assert m.surface.n == 8 and m.silhouette.n == 16
    assert m.surface.mean_deg < 0.5
    assert m.silhouette.mean_deg < 1.0
    # atan(2H/D) of a layer one sphere high and 160 mm wide: atan(8 / 80)
    assert m.height_ratio_angle_deg == pytest.approx(np.degrees(np.arctan(8.0 / 80.0)), abs=0.5)


def test_height_ratio_by_hand():
    # a ring of 60 spheres (r 4 mm) at 50 mm from the axis plus a central column 40 mm high:
    # H = 40 mm, base radius = 50 + 4 = 54 mm -> atan(2H/D) = atan(40/54)
    r0 = 0.004
    ang = np.linspace(0.0, 2.0 * np.pi, 60, endpoint=False)
    ring = np.column_stack([0.05 * np.cos(ang), 0.05 * np.sin(ang), np.full(60, r0)])
    column = np.column_stack([np.zeros(5), np.zeros(5), r0 + 2 * r0 * np.arange(5)])
    pos = np.vstack([ring, column])
    rad = np.full(pos.shape[0], r0)
    assert pile_height(pos, rad) == pytest.approx(0.040)
    assert pile_base_radius(pos, rad) == pytest.approx(0.054)
    assert height_ratio_angle(pos, rad) == pytest.approx(np.degrees(np.arctan(40.0 / 54.0)))


# --------------------------------------------------------------------------------------------
# membership


def test_pile_members_excludes_detached_nut():
    pos, rad = sphere_cone(40.0, seed=0)
    n = rad.size
    body = np.arange(n)
    far_pos, far_rad = nut_at(0.15, 0.0)  # rolled away: about 50 mm clear of the toe
    # a nut at the toe, 0.5 mm from the outermost sphere: in the pile (gap < 1 mm)
    toe = np.argmax(pos[:, 0] + rad)
    # (the nut lies flat: its end sphere, r 4 mm, has its centre 7.5 mm up)
    dz = 0.0075 - pos[toe, 2]
    dx = np.sqrt((rad[toe] + 0.004 + 0.0005) ** 2 - dz**2)
    near_pos, near_rad = nut_at(pos[toe, 0] + dx + 0.0084, pos[toe, 1])
    all_pos = np.vstack([pos, far_pos, near_pos])
    all_rad = np.concatenate([rad, far_rad, near_rad])
    all_body = np.concatenate([body, np.full(7, n), np.full(7, n + 1)])
    mask = pile_members(all_pos, all_rad, all_body)
    assert mask.shape == (n + 2,)
    assert mask[:n].all()
    assert not mask[n]
    assert mask[n + 1]
    m = measure_pile(all_pos, all_rad, all_body)
    assert m.n_in_pile == n + 1 and not m.pile_mask[n]
    # the detached nut changes nothing that is measured
    ref = measure_pile(np.vstack([pos, near_pos]), np.concatenate([rad, near_rad]),
                       np.concatenate([body, np.full(7, n)]))
    assert m.pile_base_radius_mm == pytest.approx(ref.pile_base_radius_mm)
    assert m.surface.values_deg == ref.surface.values_deg
    assert m.silhouette.values_deg == ref.silhouette.values_deg
    # whereas measuring all spheres blindly would take it for the toe of the pile
    blind = silhouette_angle(all_pos, all_rad)
    assert blind.estimate.values_deg != m.silhouette.values_deg


def test_pile_members_picks_the_largest_cluster_and_breaks_ties_by_the_axis():
    a_pos, a_rad = nut_at(0.0, 0.0)
    b_pos, b_rad = nut_at(0.1, 0.0)
    c_pos, c_rad = nut_at(0.1, 0.0155)  # 0.5 mm from b: cluster {1, 2} beats {0}
    pos = np.vstack([a_pos, b_pos, c_pos])
    rad = np.concatenate([a_rad, b_rad, c_rad])
    body = np.repeat([0, 1, 2], 7)
    np.testing.assert_array_equal(pile_members(pos, rad, body), [False, True, True])
    # two single nuts: the one nearer the axis wins; an empty body index is never a member
    pos2 = np.vstack([b_pos, a_pos])
    body2 = np.repeat([0, 2], 7)
    np.testing.assert_array_equal(pile_members(pos2, np.concatenate([b_rad, a_rad]), body2),
                                  [False, False, True])
    np.testing.assert_array_equal(
        pile_members(pos2, np.concatenate([b_rad, a_rad]), body2, axis_xy=(0.1, 0.0)),
        [True, False, False])


# --------------------------------------------------------------------------------------------
# robustness


def test_empty_and_tiny_piles_give_nan():
    empty = measure_pile(np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=int))
    for est in (empty.surface, empty.silhouette):
        assert np.isnan(est.mean_deg) and est.n == 0 and est.values_deg == []
    assert np.isnan(empty.height_ratio_angle_deg) and np.isnan(empty.pile_height_mm)
    assert empty.n_in_pile == 0 and empty.profile.r_mm == []
    one_pos, one_rad = nut_at(0.0, 0.0)
    one = measure_pile(one_pos, one_rad, np.zeros(7, dtype=int))
    assert one.n_in_pile == 1
    assert np.isnan(one.surface.mean_deg) and one.surface.n == 0
    assert np.isnan(one.silhouette.mean_deg) and one.silhouette.n == 0
    assert np.isnan(one.height_ratio_angle_deg)
    assert one.pile_height_mm == pytest.approx(15.0)
    # a handful of nuts far from the axis is judged by its own size, not its distance
    few = [nut_at(0.09 + 0.016 * k, 0.0) for k in range(3)]
    few_pos = np.vstack([p for p, _ in few])
    few_rad = np.concatenate([r for _, r in few])
    m = measure_pile(few_pos, few_rad, np.repeat(np.arange(3), 7))
    assert m.surface.n == 0 and m.silhouette.n == 0 and np.isnan(m.height_ratio_angle_deg)
    # blown-up (non-finite) spheres are ignored, never raise
    bad_pos, bad_rad = sphere_cone(40.0, seed=0)
    bad_pos[:5] = np.nan
    bad = measure_pile(bad_pos, bad_rad, np.arange(bad_rad.size))
    assert abs(bad.surface.mean_deg - 40.0) < 1.5
    # the records are JSON-serialisable
    json.dumps(bad.surface.model_dump())
    json.dumps(bad.profile.model_dump())


def test_bad_inputs_raise_clearly():
    pos, rad = sphere_cone(40.0, big_r=0.03)
    with pytest.raises(ValueError, match="rows"):
        surface_angle(pos, rad[:-1])
    with pytest.raises(ValueError, match="same length"):
        pile_members(pos, rad, np.arange(rad.size - 1))
    with pytest.raises(ValueError, match="n_sectors"):
        surface_angle(pos, rad, n_sectors=0)
    with pytest.raises(ValueError, match="axis_xy"):
        surface_angle(pos, rad, axis_xy=(0.0,))


# --------------------------------------------------------------------------------------------
# building blocks against hand calculations


def test_surface_heights_of_one_sphere():
    # centre at r = 25 mm, z = 10 mm, radius 6 mm; bins 10 mm wide.
    pos = np.array([[0.025, 0.0, 0.010]])
    r_c, h = surface_heights(pos, [0.006], n_sectors=8, bin_width=0.010)
    np.testing.assert_allclose(r_c[:4], [0.005, 0.015, 0.025, 0.035])
    side = 0.010 + np.sqrt(0.006**2 - 0.005**2)  # over bins 1 and 3: d = 5 mm
    assert h[0, 2] == pytest.approx(0.016)
    assert h[0, 1] == pytest.approx(side)
    assert h[0, 3] == pytest.approx(side)
    assert np.isnan(h[0, 0])
    # sector 7 (azimuth 315-360 deg) begins just below the sphere's centre line: d = 0
    assert h[7, 2] == pytest.approx(0.016)
    assert np.isnan(h[3]).all()  # the far side of the axis


def test_distance_to_cells_against_brute_force():
    rng = np.random.default_rng(9)
    n = 300
    rho = rng.uniform(0.0, 0.1, n)
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    r0 = rng.uniform(0.0, 0.08, n)
    r1 = r0 + rng.uniform(0.002, 0.02, n)
    phi0 = rng.uniform(0.0, 2.0 * np.pi, n)
    phi1 = phi0 + rng.uniform(0.1, 1.5, n)
    d = _distance_to_cells(rho, phi, r0, r1, phi0, phi1)
    # dense sampling of each cell (boundary included)
    s = np.linspace(0.0, 1.0, 200)
    rr = r0[:, None, None] + (r1 - r0)[:, None, None] * s[None, :, None]
    pp = phi0[:, None, None] + (phi1 - phi0)[:, None, None] * s[None, None, :]
    px, py = rho * np.cos(phi), rho * np.sin(phi)
    dist = np.hypot(rr * np.cos(pp) - px[:, None, None], rr * np.sin(pp) - py[:, None, None])
    brute = dist.reshape(n, -1).min(axis=1)
    assert np.all(d <= brute + 1e-12)
    np.testing.assert_allclose(d, brute, atol=2e-4)


def test_silhouette_outline_of_one_sphere_is_a_semicircle():
    pos = np.array([[0.01, 0.02, 0.005]])
    u, h = silhouette_outline(pos, [0.005], azimuth_deg=0.0, du=1e-4)
    # azimuth 0: u is the y coordinate; centre u = 0.02
    inside = np.abs(u - 0.02) < 0.005
    np.testing.assert_allclose(h[inside], 0.005 + np.sqrt(0.005**2 - (u[inside] - 0.02) ** 2))
    assert u[0] == pytest.approx(0.015) and u[-1] <= 0.025 + 1e-12


def test_profile_follows_the_cone():
    theta = 35.0
    pos, rad = sphere_cone(theta, seed=6)
    prof = pile_profile(pos, rad)
    assert isinstance(prof, PileProfile)
    r = np.array(prof.r_mm)
    h = np.array(prof.h_mm)
    use = (r > 15) & (r < 85)
    slope = np.polyfit(r[use], h[use], 1)[0]
    assert np.degrees(np.arctan(-slope)) == pytest.approx(theta, abs=1.5)
    # the highest point over each bin lies on its uphill edge, within the roughness of the cone
    expected = (100.0 - (r[use] - 4.0)) * np.tan(np.radians(theta))
    assert np.max(np.abs(h[use] - expected)) < 4.0


# --------------------------------------------------------------------------------------------
# output files


def test_output_files(tmp_path):
    import matplotlib.image

    pos, rad, body = nut_layer_cone(40.0, seed=0)
    far_pos, far_rad = nut_at(0.16, 0.0)
    pos = np.vstack([pos, far_pos])
    rad = np.concatenate([rad, far_rad])
    body = np.concatenate([body, np.full(7, body.max() + 1)])
    m = measure_pile(pos, rad, body)

    png = plot_side_view(tmp_path / "side.png", pos, rad, m, view_index=2, sphere_body=body)
    img = matplotlib.image.imread(png)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    plot_side_view(tmp_path / "plain.png", pos, rad, m, title="a title")
    assert (tmp_path / "plain.png").stat().st_size > 1000
    with pytest.raises(ValueError):
        plot_side_view(tmp_path / "bad.png", pos, rad, m, view_index=99)

    vel = np.random.default_rng(0).normal(size=(rad.size, 3))
    vtp = write_vtp(tmp_path / "pile.vtp", pos, rad, body, velocity=vel)
    root = ET.parse(vtp).getroot()
    assert root.get("type") == "PolyData"
    piece = root.find("PolyData/Piece")
    assert int(piece.get("NumberOfPoints")) == rad.size
    points = np.array(piece.find("Points/DataArray").text.split(), dtype=float).reshape(-1, 3)
    np.testing.assert_allclose(points, pos, rtol=1e-8)
    arrays = {a.get("Name"): a for a in piece.find("PointData")}
    assert set(arrays) == {"radius", "body_id", "velocity"}
    np.testing.assert_allclose(np.array(arrays["radius"].text.split(), dtype=float), rad)
    np.testing.assert_array_equal(np.array(arrays["body_id"].text.split(), dtype=int), body)
    assert len(arrays["velocity"].text.split()) == 3 * rad.size
    offsets = piece.find("Verts/DataArray[@Name='offsets']").text.split()
    assert len(offsets) == rad.size
    novel = write_vtp(tmp_path / "novel.vtp", pos, rad, body)  # velocity optional
    arrays = ET.parse(novel).getroot().find(".//PointData")
    assert {a.get("Name") for a in arrays} == {"radius", "body_id"}

    npz = save_state_npz(tmp_path / "state", sphere_pos=pos, sphere_radius=rad,
                         sphere_body=body)
    assert npz.name == "state.npz"
    with np.load(npz) as data:
        np.testing.assert_array_equal(data["sphere_pos"], pos)
        np.testing.assert_array_equal(data["sphere_body"], body)


def test_empty_pile_plot_does_not_fail(tmp_path):
    m = measure_pile(np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=int))
    plot_side_view(tmp_path / "empty.png", np.zeros((0, 3)), np.zeros(0), m)
    assert (tmp_path / "empty.png").exists()


def test_axis_referenced_flanks_ignore_a_spire_at_the_top():
    """A nut column standing off-centre on a cone's top moves the crest-referenced window of one
    flank outward; the axis-referenced flank keeps the cone's angle."""
    rng = np.random.default_rng(4)
    r = 0.004
    # a 40 deg cone of spheres, base radius 0.12 m, axis at the origin
    pts = []
    for rho in np.arange(0.0, 0.12, 0.006):
        for phi in np.linspace(0, 2 * np.pi, max(1, int(2 * np.pi * rho / 0.006)), endpoint=False):
            z = (0.12 - rho) * np.tan(np.radians(40.0))
            pts.append((rho * np.cos(phi), rho * np.sin(phi), max(z, r)))
    cone = np.array(pts) + rng.normal(0, 0.0005, (len(pts), 3))
    spire = np.array([[0.03, 0.0, cone[:, 2].max() + k * 2 * r] for k in range(1, 5)])
    pos = np.vstack([cone, spire])
    rad = np.full(len(pos), r)
    plain = silhouette_angle(cone, rad[: len(cone)], n_views=8, flank_from="axis")
    crest = silhouette_angle(pos, rad, n_views=8, flank_from="crest")
    axis = silhouette_angle(pos, rad, n_views=8, flank_from="axis")
    assert abs(plain.estimate.mean_deg - 40.0) < 1.5  # a rough cone reads a little low
    assert abs(axis.estimate.mean_deg - plain.estimate.mean_deg) < 0.5
    # the crest rule takes the spire for the top: on the views that see it beside the axis one
    # flank's window starts at the spire, not at the cone's apex
    assert max(abs(f.crest_u_m) for f in crest.flanks) > 0.02
    assert all(f.crest_u_m == 0.0 for f in axis.flanks)

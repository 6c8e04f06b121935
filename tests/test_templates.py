"""Clump templates: union mass properties, principal frames, scaling, input validation."""

from __future__ import annotations

import numpy as np
import pytest

from engine.dem.templates import (
    NUT_SPHERES_MM,
    NUT_TEMPLATE,
    ClumpTemplate,
    _integrate_grid,
    make_template,
    sphere_template,
    template_from_spec,
)

# docs/physics.md "Rigid clumps": two unit spheres, centres 1 r apart, density 1.
TWO_SPHERES = [(0.0, 0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 1.0)]
TWO_V, TWO_I_AXIAL, TWO_I_TRANS = 7.06858, 3.00415, 5.21308

L_SPHERES = [(0.0, 0.0, 0.0, 1.0), (1.5, 0.0, 0.0, 1.0), (0.0, 1.5, 0.0, 0.8)]


def _monte_carlo(centres, radii, n, seed):
    """Brute-force union mass properties from uniform points in the bounding box (density 1).

    Returns (volume, its standard error, com (3,), inertia tensor about the com (3, 3)).
    Independent of the template code: only inside-any-sphere tests on random points.
    """
    rng = np.random.default_rng(seed)
    lo = (centres - radii[:, None]).min(axis=0)
    hi = (centres + radii[:, None]).max(axis=0)
    box = float(np.prod(hi - lo))
    pts = lo + (hi - lo) * rng.random((n, 3))
    inside = np.zeros(n, dtype=bool)
    for c, r in zip(centres, radii, strict=True):
        inside |= np.sum((pts - c) ** 2, axis=1) < r * r
    p = inside.mean()
    vol = box * p
    vol_se = box * np.sqrt(p * (1.0 - p) / n)
    q = pts[inside]
    com = q.mean(axis=0)
    d = q - com
    second = vol * (d.T @ d) / len(q)
    tensor = np.trace(second) * np.eye(3) - second
    return vol, vol_se, com, tensor


@pytest.mark.parametrize("method", ["axial", "grid"])
def test_two_unit_spheres_match_physics_md(method):
    t = make_template(TWO_SPHERES, units="m", method=method)
    # The reference values are given to 6 digits; both integrators land within 3e-5 of them.
    assert t.volume == pytest.approx(TWO_V, rel=1e-3)
    i1, i2, i3 = t.inertia_unit_density
    assert i1 == pytest.approx(TWO_I_AXIAL, rel=1e-3)
    assert i2 == pytest.approx(TWO_I_TRANS, rel=1e-3)
    assert i3 == pytest.approx(TWO_I_TRANS, rel=1e-3)
    # the much tighter figure each integrator actually reaches
    tol = 2e-6 if method == "axial" else 5e-5
    assert abs(t.volume / TWO_V - 1) < tol
    assert abs(i1 / TWO_I_AXIAL - 1) < tol
    assert abs(i2 / TWO_I_TRANS - 1) < tol
    # centred on the COM, long axis along body x
    np.testing.assert_allclose(t.sphere_pos, [[-0.5, 0, 0], [0.5, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(t.input_com, [0.5, 0, 0], atol=1e-12)
    assert t.bounding_radius == pytest.approx(1.5)


def test_sum_of_spheres_would_be_wrong():
    # The union is what matters: the naive sum overstates the volume by 18.5 % (docs/physics.md).
    t = make_template(TWO_SPHERES, units="m")
    assert 2 * 4 / 3 * np.pi / t.volume - 1 == pytest.approx(0.185, abs=0.001)


def test_single_sphere_exact():
    r = 0.0042
    for t in (sphere_template(r), make_template([(1.0, 2.0, 3.0, r * 1e3)], units="mm")):
        v = 4.0 / 3.0 * np.pi * r**3
        assert t.volume == pytest.approx(v, rel=1e-12)
        np.testing.assert_allclose(t.inertia_unit_density, 0.4 * v * r * r, rtol=1e-12)
        np.testing.assert_allclose(t.sphere_pos, 0.0, atol=1e-15)
        np.testing.assert_allclose(t.rotation, np.eye(3), atol=1e-15)
        assert t.bounding_radius == pytest.approx(r)
    t = sphere_template(r)
    density = 875.4
    assert t.mass(density) == pytest.approx(density * 4 / 3 * np.pi * r**3)
    np.testing.assert_allclose(t.inertia(density), 0.4 * t.mass(density) * r * r)


def test_nut_template_against_monte_carlo():
    t = NUT_TEMPLATE
    assert t.n_spheres == 7 and t.name == "nut"
    # collinear along x, symmetric: COM at the middle sphere, frame = input frame
    np.testing.assert_allclose(t.input_com, 0.0, atol=1e-15)
    np.testing.assert_allclose(t.rotation, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(t.sphere_pos[:, 0] * 1e3, [8.4, 5.6, 2.8, 0, -2.8, -5.6, -8.4])
    assert t.bounding_radius == pytest.approx(0.0124)
    # docs/study.md: 1000 nuts weigh 2031.6 g at 875.4 kg/m3, so one nut is about 2.3 cm3
    assert 2.3e-6 < t.volume < 2.5e-6

    data = np.array(NUT_SPHERES_MM, dtype=float)
    vol, vol_se, _, tensor = _monte_carlo(data[:, :3], data[:, 3], 1_000_000, seed=7)
    # 1e6 points in the 24.8 x 15 x 15 mm box: relative standard error ~1.1e-3; allow 4 sigma.
    assert abs(t.volume * 1e9 - vol) < 4.0 * vol_se
    # the inertia from the same points, looser (its error is a few times that of the volume)
    mc_moments = np.sort(np.linalg.eigvalsh(tensor)) * 1e-15  # mm^5 -> m^5
    np.testing.assert_allclose(t.inertia_unit_density, mc_moments, rtol=1e-2)
    # the general (grid) integrator agrees with the axial one to far better than 0.1 %
    g = make_template(NUT_SPHERES_MM, method="grid")
    assert g.volume == pytest.approx(t.volume, rel=1e-4)
    np.testing.assert_allclose(g.inertia_unit_density, t.inertia_unit_density, rtol=1e-4)


def test_l_shaped_template_principal_frame():
    t = make_template(L_SPHERES, units="m")
    i1, i2, i3 = t.inertia_unit_density
    assert i1 < i2 < i3  # non-axisymmetric, ascending order
    assert np.linalg.det(t.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(t.rotation @ t.rotation.T, np.eye(3), atol=1e-12)
    # body positions are the input positions moved to the COM and rotated
    data = np.array(L_SPHERES)
    np.testing.assert_allclose((data[:, :3] - t.input_com) @ t.rotation.T, t.sphere_pos,
                               atol=1e-12)

    # Re-integrating the body-frame clump: COM at the origin, inertia tensor diagonal.
    vol, com, tensor = _integrate_grid(t.sphere_pos, t.sphere_radius, 600)
    assert vol == pytest.approx(t.volume, rel=5e-5)  # another grid: quadrature error ~1e-5
    assert np.max(np.abs(com)) < 1e-5 * t.bounding_radius
    off = tensor - np.diag(np.diag(tensor))
    assert np.max(np.abs(off)) < 1e-5 * np.trace(tensor)
    np.testing.assert_allclose(np.diag(tensor), t.inertia_unit_density, rtol=5e-5)

    # An independent Monte Carlo check in the body frame (4e5 points: se of the COM ~1e-3 r).
    mc_vol, mc_se, mc_com, mc_tensor = _monte_carlo(t.sphere_pos, t.sphere_radius, 400_000, 3)
    assert abs(mc_vol - t.volume) < 4 * mc_se
    assert np.max(np.abs(mc_com)) < 5e-3
    mc_off = mc_tensor - np.diag(np.diag(mc_tensor))
    assert np.max(np.abs(mc_off)) < 5e-3 * np.trace(mc_tensor)


def test_rotated_input_gives_the_same_body():
    rng = np.random.default_rng(11)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    data = np.array(L_SPHERES)
    moved = np.column_stack([data[:, :3] @ q.T + [3.0, -2.0, 5.0], data[:, 3]])
    a = make_template(L_SPHERES, units="m")
    b = make_template(moved, units="m")
    np.testing.assert_allclose(b.inertia_unit_density, a.inertia_unit_density, rtol=1e-4)
    assert b.volume == pytest.approx(a.volume, rel=1e-4)
    # same body up to the sign of each axis (the sign convention is tied to the input frame)
    np.testing.assert_allclose(np.abs(b.sphere_pos), np.abs(a.sphere_pos), atol=1e-4)
    np.testing.assert_allclose(b.input_com, a.input_com @ q.T + [3.0, -2.0, 5.0], atol=1e-4)


def test_deterministic():
    a = make_template(L_SPHERES, units="m")
    b = make_template(L_SPHERES, units="m")
    assert np.array_equal(a.sphere_pos, b.sphere_pos)
    assert np.array_equal(a.inertia_unit_density, b.inertia_unit_density)


def test_scaling_laws():
    s = 1.7
    t = NUT_TEMPLATE
    u = t.scaled(s)
    assert u.volume == pytest.approx(t.volume * s**3, rel=1e-12)
    np.testing.assert_allclose(u.inertia_unit_density, t.inertia_unit_density * s**5, rtol=1e-12)
    np.testing.assert_allclose(u.sphere_pos, t.sphere_pos * s)
    np.testing.assert_allclose(u.sphere_radius, t.sphere_radius * s)
    assert u.bounding_radius == pytest.approx(t.bounding_radius * s)
    # and it agrees with building the scaled clump from scratch
    direct = make_template([(x * s, y * s, z * s, r * s) for x, y, z, r in NUT_SPHERES_MM])
    assert direct.volume == pytest.approx(u.volume, rel=1e-10)
    np.testing.assert_allclose(direct.inertia_unit_density, u.inertia_unit_density, rtol=1e-10)
    mm = make_template(TWO_SPHERES, units="mm")
    m = make_template(TWO_SPHERES, units="m")
    assert mm.volume == pytest.approx(m.volume * 1e-9, rel=1e-12)
    with pytest.raises(ValueError):
        t.scaled(0.0)


def test_arrays_are_read_only_and_dict_is_json():
    import json

    t = NUT_TEMPLATE
    with pytest.raises(ValueError):
        t.sphere_pos[0, 0] = 1.0
    d = json.loads(json.dumps(t.to_dict()))
    assert d["name"] == "nut" and len(d["sphere_radius"]) == 7 and d["units"] == "m"


def test_template_from_spec():
    assert template_from_spec("nut") is NUT_TEMPLATE
    assert template_from_spec(" NUT ") is NUT_TEMPLATE
    s = template_from_spec("sphere:7.5")
    assert s.sphere_radius[0] == pytest.approx(0.0075)
    c = template_from_spec([[0, 0, 0, 5], [6, 0, 0, 5]])
    assert isinstance(c, ClumpTemplate) and c.n_spheres == 2
    assert c.sphere_radius[0] == pytest.approx(0.005)
    assert template_from_spec(c) is c
    # the same rows as JSON text (how a stacking setting carries a custom clump)
    j = template_from_spec(" [[0, 0, 0, 5], [6, 0, 0, 5]]")
    assert np.array_equal(j.sphere_pos, c.sphere_pos) and j.volume == c.volume
    for bad in ("cube", "sphere:abc", "sphere:-1", 42, "[[0, 0, 0, 5]", "[[0, 0, 0, -5]]"):
        with pytest.raises(ValueError):
            template_from_spec(bad)


@pytest.mark.parametrize(
    ("spheres", "message"),
    [
        ([], "at least one sphere"),
        ([(0, 0, 0, 1), (1, 0, 0, 0)], "sphere 1: radius must be positive"),
        ([(0, 0, 0, 1), (1, 0, 0, -2)], "sphere 1: radius must be positive"),
        ([(np.nan, 0, 0, 1)], "sphere 0: all of x, y, z, r must be finite"),
        ([(0, 0, 0, 1), (0, 0, 0, 1), (0, np.inf, 0, 1)], "sphere 2"),
        ([(0, 0, 1)], "sphere 0: expected 4 numbers"),
        ([(0, 0, 0, "a")], "sphere 0"),
    ],
)
def test_validation_names_the_sphere(spheres, message):
    with pytest.raises(ValueError, match=message):
        make_template(spheres)


def test_bad_options():
    with pytest.raises(ValueError, match="units"):
        make_template(TWO_SPHERES, units="cm")
    with pytest.raises(ValueError, match="axial"):
        make_template(L_SPHERES, method="axial")

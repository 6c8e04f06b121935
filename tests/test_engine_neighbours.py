"""Neighbour search against an O(N^2) naive reference on random dense packings."""

from __future__ import annotations

import numpy as np
import pytest

from engine.dem.materials import Material, PairProperties
from engine.dem.simulation import Simulation, random_quaternions
from engine.dem.state import STAT_NPAIRS
from engine.dem.templates import NUT_TEMPLATE, make_template

NUT = Material("nut", 875.4, 0.3, 7.5e6)
PAIR = PairProperties(0.4, 0.5, 0.3)


def _naive_pairs(sim: Simulation, extra: float) -> set[tuple[int, int]]:
    """All sphere pairs of different bodies with gap < extra, by brute force."""
    sim.refresh()
    act = np.isin(sim.s_body[: sim.ns], sim.active())
    idx = np.flatnonzero(act)
    p = sim.s_pos[idx]
    r = sim.s_radius[idx]
    b = sim.s_body[idx]
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    close = (d < r[:, None] + r[None, :] + extra) & (b[:, None] != b[None, :])
    i, j = np.nonzero(np.triu(close, 1))
    return set(zip(idx[i].tolist(), idx[j].tolist(), strict=True))


def _random_packing(seed: int, n: int, box: float, templates) -> Simulation:
    rng = np.random.default_rng(seed)
    sim = Simulation([NUT], {("nut", "nut"): PAIR}, dt=2e-5, gravity=(0, 0, -9.81))
    quats = random_quaternions(rng, n)
    for k in range(n):
        tpl = templates[k % len(templates)]
        sim.add_body(tpl, "nut", rng.random(3) * box, quats[k], scale=float(rng.uniform(0.9, 1.1)))
    return sim


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_verlet_list_matches_naive_search_on_dense_random_packing(seed):
    odd = make_template([(0, 0, 0, 6.0), (9.0, 0, 0, 4.0), (0, 7.0, 3.0, 3.0)], name="odd")
    sim = _random_packing(seed, 120, 0.09, [NUT_TEMPLATE, odd])
    sim.rebuild_neighbours()
    # the list holds exactly the pairs within the skin, and so every contact
    assert sim.verlet_pairs() == _naive_pairs(sim, sim.skin)
    contacts = sim.contact_pairs()
    assert contacts == _naive_pairs(sim, 0.0)
    assert len(contacts) > 200  # dense: the test means something
    # sorted by key (the merge that carries histories over relies on it), without a sort
    n = int(sim.stats[STAT_NPAIRS])
    assert n > 1000
    keys = sim.p_key[:n]
    assert np.all(np.diff(keys) > 0)
    assert np.array_equal(keys, sim.p_i[:n] * sim.s_radius.shape[0] + sim.p_j[:n])


def test_list_stays_complete_while_bodies_move():
    # a loose random cloud collapsing under gravity on a floor: after many steps, with lists
    # rebuilt only on the skin criterion, the contacts found equal the naive ones
    sim = _random_packing(7, 80, 0.12, [NUT_TEMPLATE])
    sim.add_plane((0, 0, 0), (0, 0, 1), "nut")
    for _ in range(6):
        sim.run(400)
        assert sim.contact_pairs() == _naive_pairs(sim, 0.0)
    assert sim.stats[1] > 1  # the list was rebuilt along the way


def test_pair_given_in_both_orders_with_different_values_is_refused():
    from engine.dem.materials import build_pair_tables
    from engine.params import ParameterError

    steel = Material("steel", 7850.0, 0.3, 7e10)
    with pytest.raises(ParameterError) as err:
        build_pair_tables([NUT, steel], {("nut", "steel"): PAIR,
                                         ("steel", "nut"): PairProperties(0.4, 1.5, 0.3),
                                         ("nut", "nut"): PAIR, ("steel", "steel"): PAIR})
    assert err.value.field == "pairs.steel-nut"  # the second, conflicting entry


def _naive_wall_rows(sim: Simulation) -> set[int]:
    """Rows s * nw + w of every sphere of an active body touching an active wall (overlap
    > 0), by direct geometry: a plate's distance along its normal within its extent, a tube's
    distance to its shell (axial coordinate clamped to its length, out at its radius)."""
    sim.refresh()
    rows = set()
    act = np.isin(sim.s_body[: sim.ns], sim.active())
    for s in np.flatnonzero(act):
        p, r = sim.s_pos[s], sim.s_radius[s]
        for w in range(sim.nw):
            if not sim.w_active[w]:
                continue
            o = p - sim.w_point[w]
            axis = sim.w_dir[w]
            along = float(o @ axis)
            radial = o - along * axis
            if sim.w_kind[w] == 0:
                touch = -r < along < r and np.linalg.norm(radial) <= sim.w_radius[w]
            else:
                rho = np.linalg.norm(radial)
                h = min(max(along, 0.0), sim.w_length[w])
                gap = np.hypot(along - h, rho - sim.w_radius[w])
                touch = 0 < gap < r and rho > 0
            if touch:
                rows.add(int(s * sim.nw + w))
    return rows


def test_wall_candidates_hold_every_wall_contact_while_bodies_and_walls_move():
    """The sphere-wall candidate rows (engine/dem/walls.py) are a superset of the touching
    rows after every chunk of steps, ascending, while nuts fall onto a plate round a tube
    that rises fast (the wall-displacement trigger), and after the tube is switched off."""
    sim = _random_packing(11, 60, 0.08, [NUT_TEMPLATE])
    sim.b_pos[: sim.nb] += (-0.04, -0.04, 0.01)
    plate = sim.add_plane((0, 0, 0), (0, 0, 1), "nut", extent=0.06)
    tube = sim.add_cylinder((0, 0, 0), (0, 0, 1), 0.03, 0.05, "nut")
    touched = 0
    for chunk in range(12):
        if chunk == 4:
            sim.set_wall_velocity(tube, (0.0, 0.0, 0.5))
        if chunk == 9:
            sim.w_active[tube] = 0
        sim.run(300)
        n = int(sim.stats[7])
        cand = sim.w_cand[:n]
        assert np.all(np.diff(cand) > 0)
        naive = _naive_wall_rows(sim)
        assert naive <= set(cand.tolist()), chunk
        touched += len(naive)
        # a row outside the list carries no history
        outside = np.setdiff1d(np.arange(sim.ns * sim.nw), cand)
        assert not np.any(sim.s_wall_hist[outside]), chunk
    assert touched > 50 and plate == 0


def test_a_wall_moving_onto_a_body_at_rest_is_felt():
    """Nothing else moves, so only the wall's own displacement can trigger the rebuild that
    brings the row into the candidates: a plate pressing down onto a floating nut pushes it."""
    sim = Simulation([NUT], {("nut", "nut"): PAIR}, dt=2e-5, gravity=(0, 0, 0))
    sim.add_body(NUT_TEMPLATE, "nut", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    sim.add_plane((0, 0, 0.03), (0, 0, -1), "nut", velocity=(0.0, 0.0, -0.5))
    seen = 0
    for _ in range(40):
        sim.run(100)
        n = int(sim.stats[7])
        naive = _naive_wall_rows(sim)
        assert naive <= set(sim.w_cand[:n].tolist())
        seen += len(naive)
    assert seen > 0 and sim.b_vel[0, 2] < -0.1  # pushed along with the plate


def _shooting_gallery() -> Simulation:
    """Four nuts far apart flying fast at each other and at a plate: contacts that begin
    between rebuilds."""
    sim = Simulation([NUT], {("nut", "nut"): PAIR}, dt=2e-5, gravity=(0, 0, -9.81))
    quats = random_quaternions(np.random.default_rng(5), 4)
    starts = [(-0.06, 0.0, 0.03), (0.06, 0.002, 0.031), (0.0, -0.06, 0.028), (0.0, 0.0, 0.09)]
    speeds = [(3.0, 0.0, 0.0), (-3.0, 0.0, 0.0), (0.0, 3.0, 0.0), (0.0, 0.0, -3.0)]
    for k in range(4):
        b = sim.add_body(NUT_TEMPLATE, "nut", starts[k], quats[k])
        sim.b_vel[b] = speeds[k]
    sim.add_plane((0, 0, 0), (0, 0, 1), "nut")
    return sim


def test_forces_do_not_depend_on_when_the_list_is_rebuilt():
    """A listed pair that does not touch contributes nothing and the list is summed in key
    order, so when the list is rebuilt must not matter: a run that rebuilds at every step gives
    the same trajectories to the last bit (docs/engine.md, "Neighbour search")."""
    lazy, eager = _shooting_gallery(), _shooting_gallery()
    touched = 0
    for _ in range(60):
        for _ in range(25):
            lazy.run(1)
            eager.stats[2] = 1  # STAT_NEED_REBUILD
            eager.run(1)
            touched += lazy.stats[4]  # STAT_NCONTACTS
        assert lazy.contact_pairs() == _naive_pairs(lazy, 0.0)
        assert np.array_equal(lazy.b_pos[: lazy.nb], eager.b_pos[: eager.nb])
        assert np.array_equal(lazy.b_angmom[: lazy.nb], eager.b_angmom[: eager.nb])
    assert touched > 100  # the nuts met: contact-steps, sphere pairs and sphere-wall rows
    assert 1 < lazy.stats[1] < 0.2 * eager.stats[1]  # the lazy run did rebuild, rarely


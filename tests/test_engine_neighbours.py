"""Neighbour search against an O(N^2) naive reference on random dense packings."""

from __future__ import annotations

import numpy as np
import pytest

from engine.dem.materials import Material, PairProperties
from engine.dem.simulation import Simulation, random_quaternions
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

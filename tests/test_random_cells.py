"""The planners' invariants on random cells of the third generator (random maps,
limits, weights and starts; planning.random_cells), kept small for the suite;
bench/planner_sweep.py runs full-size ones."""

import numpy as np
import pytest

from scancell.planning.random_cells import check_cell, random_cell

SEEDS = range(8)


@pytest.mark.parametrize("seed", SEEDS)
def test_planners_keep_their_invariants_on_a_random_cell(seed):
    cell = random_cell(seed, max_angles=90, max_locations=60)
    r = check_cell(cell)
    assert r["problems"] == [], f"{cell.name}: {r['problems']}"
    assert "optimum" in r["costs"], f"{cell.name}: the optimum refused: {r['errors']}"


def test_the_generator_is_seeded_and_covers_fast_tables():
    a, b = random_cell(5), random_cell(5)
    np.testing.assert_array_equal(a.cmap.values, b.cmap.values)
    assert (a.theta0, a.limits, a.weights) == (b.theta0, b.limits, b.weights)
    cells = [random_cell(s, max_angles=36, max_locations=8) for s in range(60)]
    # tables too fast for their acceleration at the default 15 lattice speed steps occur
    fast = [c for c in cells if c.limits.omega_max / 15 > c.limits.accel_max * c.cmap.dt]
    assert len(fast) >= 3
    for c in cells:
        assert c.cmap.values[:, 0][int(round(c.theta0 / c.cmap.d_theta)) % c.cmap.n_angles] > 0


def test_a_pause_landing_is_never_a_black_node():
    # the landing costs clipped a black node's inf to the no-path cost, so where no node had a
    # path every node tied and a pause could land on black (Ray Shooting + value and the
    # policy did, 165 locations, on a random cell whose tables' lattice was coarser than its map)
    from scancell.planning.configuration_map import ConfigurationMap
    from scancell.planning.optimal import CostToGo, PauseLandings, cost_to_go
    from scancell.planning.table_trajectory import CostWeights

    v = np.full((36, 12), 0.5)
    v[:, 6] = 0.0
    v[20, 6] = 0.5
    cmap = ConfigurationMap.from_array(v, 0.1)
    tables = cost_to_go(cmap)
    no_path = CostToGo(lattice=tables.lattice, V=np.full_like(tables.V, 1e9), node_cost=tables.node_cost, time=0.0)
    for t in (tables, no_path):
        cost, target = PauseLandings(t, CostWeights()).option(5, 0.0, 0.0)
        assert np.isfinite(cost) and cmap.inrange(target, 6)

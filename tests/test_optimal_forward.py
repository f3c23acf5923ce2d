"""The optimum's forward pass (``optimal._forward``, blocked and vectorized) against the
same DP written plainly in numpy: every decision, pause source and final cost bit for
bit, so its tie-breaking (the smallest m of a tie, a pause only when strictly cheaper)
is the plain rule's."""

import numba
import numpy as np
import pytest

from scancell.planning import optimal
from scancell.planning.cost import step_costs
from scancell.planning.random_maps import random_map
from scancell.planning.table_trajectory import CostWeights, TableLimits


def _inputs(seed, n_theta, accel_max, dtype, c_turn, pauses, ties, n_loc=24):
    limits = TableLimits(omega_max=2.0, accel_max=accel_max)
    cmap, theta0 = random_map(seed, n_angles=48, n_locations=n_loc, dt=0.1, limits=limits)
    weights = CostWeights(c_pause=0.5, c_turn=c_turn)
    if ties:  # grey costs 0, 1/4 or 1/2 and no motion costs: sums exact, many equal
        cmap.values = np.where(cmap.values > 0, 0.5 + 0.25 * (cmap.values > np.median(cmap.values)), 0.0)
        cmap.values[:, 0] = 1.0
        theta0 = 0.0
        weights = CostWeights(k_a=0.0, k_w=0.0, c_pause=0.5, c_turn=c_turn)
    lat = optimal.make_lattice(cmap.dt, limits, 0.0, n_theta=n_theta)
    node_cost = optimal._node_costs(cmap, theta0, lat, dtype)
    speed_cost = step_costs(0.0, lat.speeds, weights).astype(dtype)
    accel_cost = step_costs(lat.accels, 0.0, weights).astype(dtype)
    rest = optimal._rest_index(lat) if pauses else -1
    D = np.full((lat.n_speeds, lat.n_theta), np.inf, dtype=dtype)
    D[-lat.q_min, 0] = node_cost[0, 0]
    return (node_cost, speed_cost, accel_cost, lat.q_min, lat.m_max, rest, dtype(weights.c_pause),
            dtype(weights.c_turn * lat.d_theta), D), lat


def _plain_forward(node_cost, speed_cost, accel_cost, q_min, M, rest, c_pause, turn_cell, D, pause_code):
    """One layer at a time: per target node, its sources over m = -M..M in that order
    (strictly cheaper wins), then the pause into the rest row where strictly cheaper.
    The pause landings E come from the module's own ``_pause_sources``.  Also returns
    how many times a source (or pause) cost exactly what the best so far did."""
    L, N = node_cost.shape
    S = D.shape[0]
    dec = np.zeros((L, S, N), dtype=np.uint8)
    psrc = np.full((L, N), -1, dtype=np.int64)
    ph = np.arange(N)
    n_ties = 0
    E, Ei = np.empty(N, dtype=D.dtype), np.zeros(N, dtype=np.int64)
    for t in range(L - 1):
        B = np.full((S, N), np.inf, dtype=D.dtype)
        C = np.zeros((S, N), dtype=np.uint8)
        for m in range(-M, M + 1):
            r = (m * (2 * t + 1)) % N
            for qd in range(S):
                qs = qd - m
                if 0 <= qs < S:
                    v = D[qs, (ph + r) % N] + (speed_cost[qs] + accel_cost[m + M])
                    lt = v < B[qd]
                    n_ties += int(np.count_nonzero((v == B[qd]) & (v < np.inf)))
                    B[qd, lt] = v[lt]
                    C[qd, lt] = m + M
        if rest >= 0:
            row_min = D.min(axis=1)
            optimal._pause_sources(np.concatenate([D, D], axis=1), row_min, speed_cost, q_min, t, c_pause,
                                   turn_cell, E, Ei)
            off = (2 * (q_min + rest) * (t + 1)) % N
            at = (ph - off) % N  # landing angle u -> sheared phi of the rest row
            lt = E < B[rest, at]
            n_ties += int(np.count_nonzero((E == B[rest, at]) & (E < np.inf)))
            B[rest, at[lt]] = E[lt]
            C[rest, at[lt]] = pause_code
            psrc[t + 1, lt] = Ei[lt]
        off = (2 * (q_min + np.arange(S)[:, None]) * (t + 1)) % N
        D = B + node_cost[t + 1][(ph[None, :] + off) % N]
        dec[t + 1] = np.where(B < np.inf, C, 0)
    return D, dec, psrc, n_ties


def _unpack(arg, N):
    if arg.shape[2] == N:
        return arg
    out = np.empty(arg.shape[:2] + (2 * arg.shape[2],), dtype=np.uint8)
    out[..., 0::2] = arg & 15
    out[..., 1::2] = arg >> 4
    return out[..., :N]


@pytest.mark.parametrize("seed, n_theta, accel_max, dtype, c_turn, pauses, ties", [
    (1, 1203, 3.0, np.float32, 0.0, True, False),  # odd N over three blocks, 4-bit decisions
    (2, 1203, 3.0, np.float64, 0.4, True, False),  # turns priced: per-angle pause landings
    (3, 640, 7.5, np.float32, 0.0, True, False),  # 15 accelerations: a byte each
    (4, 517, 3.0, np.float64, 0.0, False, False),  # no pause edges
    (5, 300, 9.0, np.float32, 0.2, True, False),  # one short block
    (6, 1203, 3.0, np.float32, 0.0, True, True),  # exact ties everywhere
    (7, 640, 7.5, np.float64, 0.25, True, True),
])
def test_forward_pass_equals_the_plain_dp_bit_for_bit(seed, n_theta, accel_max, dtype, c_turn, pauses, ties):
    args, lat = _inputs(seed, n_theta, accel_max, dtype, c_turn, pauses, ties)
    n_layers, N = args[0].shape
    assert optimal.BLOCK < N or n_theta < optimal.BLOCK
    packed = 2 * lat.m_max + 1 < 15
    D_ref, dec_ref, psrc_ref, n_ties = _plain_forward(*args, pause_code=15 if packed else 255)
    assert np.isfinite(D_ref).any()
    if ties:  # the tie rule matters: many nodes have a later source as cheap as the best so far
        assert n_ties > 1000
    before = numba.get_num_threads()
    try:
        for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
            numba.set_num_threads(threads)
            D = args[-1].copy()
            arg = optimal.decision_store(n_layers, lat)
            assert (arg.shape[2] < N) == packed
            psrc = np.zeros((n_layers, N), dtype=np.int32)
            optimal._forward(*args[:-1], D, arg, psrc)
            np.testing.assert_array_equal(D, D_ref)
            np.testing.assert_array_equal(_unpack(arg, N), dec_ref)
            paused = psrc_ref >= 0
            assert paused.any() == pauses
            np.testing.assert_array_equal(psrc[paused], psrc_ref[paused])
    finally:
        numba.set_num_threads(before)


@pytest.mark.parametrize("seed, n_angles, omega0, tiny", [(1, 36, 0.0, False), (2, 360, 0.05, False),
                                                          (3, 7, -0.3, False), (4, 36, 0.0, True)])
def test_node_costs_look_at_both_sides_of_every_node_as_the_plain_rule_does(seed, n_angles, omega0, tiny):
    """The node-cost kernel skips the side lookups away from half-cell boundaries; the
    plain rule (black if map_value is 0 at the node or NODE_EDGE either side of it)
    gives the same table, bit for bit, also on a map with a denormal cell value."""
    from scancell.planning.configuration_map import ConfigurationMap, map_values

    cmap, theta0 = random_map(seed, n_angles=n_angles, n_locations=30, dt=0.1)
    if tiny:
        v = cmap.values.copy()
        v[v > 0.0] = np.where(np.random.default_rng(seed).random(np.count_nonzero(v > 0.0)) < 0.3, 5e-324,
                              v[v > 0.0])
        cmap = ConfigurationMap.from_array(v, cmap.dt)
    lat = optimal.make_lattice(cmap.dt, TableLimits(), omega0)
    t = np.arange(cmap.n_locations)[:, None]
    theta = theta0 + lat.omega0 * t * lat.dt + np.arange(lat.n_theta)[None, :] * lat.d_theta
    f = map_values(cmap.values, cmap.d_theta, theta, t)
    black = ((f <= 0.0) | (map_values(cmap.values, cmap.d_theta, theta - optimal.NODE_EDGE, t) <= 0.0)
             | (map_values(cmap.values, cmap.d_theta, theta + optimal.NODE_EDGE, t) <= 0.0))
    plain = np.where(black, np.inf, 1.0 - f)
    assert black.any() and (~black).any()
    np.testing.assert_array_equal(optimal._node_costs(cmap, theta0, lat), plain)
    np.testing.assert_array_equal(optimal._node_costs(cmap, theta0, lat, np.float32), plain.astype(np.float32))

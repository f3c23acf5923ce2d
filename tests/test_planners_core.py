"""Motion model, the one scorer, and the exact optimum against scipy's Dijkstra."""

import numpy as np
import pytest

from scancell.planning.configuration_map import ConfigurationMap
from scancell.planning.cost import path_cost
from scancell.planning.optimal import _lattice_optimum, dijkstra_optimum, make_lattice, plan_optimal
from scancell.planning.random_maps import random_map
from scancell.planning.table_trajectory import (
    CostWeights,
    TableLimits,
    TableTrajectory,
    rollout,
    saturated_rays,
    step,
)

# A coarse lattice (~50 angle nodes) so the explicit graph stays small.
SMALL_LIMITS = TableLimits(omega_max=2.0, accel_max=3.0)


def test_rollout_and_integrate_are_repeated_steps():
    rng = np.random.default_rng(1)
    accel = rng.uniform(-1, 1, 50)
    th, om = 0.3, -0.2
    ths, oms = [], []
    for a in accel:
        th, om = step(th, om, a, 0.1)
        ths.append(th)
        oms.append(om)
    r_th, r_om = rollout(0.3, -0.2, accel, 0.1)
    np.testing.assert_allclose(r_th, ths, atol=1e-12)
    np.testing.assert_allclose(r_om, oms, atol=1e-12)
    traj = TableTrajectory.integrate(0.3, -0.2, accel, 0.1, pause_thetas={20: 1.0})
    assert traj.theta[21] == 1.0 and traj.omega[21] == 0.0 and traj.accel[20] == 0.0
    assert max(traj.motion_errors()) < 1e-12
    # without the pause, step 20 would not obey Eq. 3-4 as stored: the residual check sees it
    traj.pauses = ()
    assert max(traj.motion_errors()) > 1e-3


def test_saturated_rays_hold_the_speed_limit():
    acc = saturated_rays(0.4, np.array([-2.0, 0.0, 2.0]), 10, 0.1, 0.5)
    _, om = rollout(0.0, 0.4, acc, 0.1)
    assert np.all(np.abs(om) <= 0.5 + 1e-12)
    assert np.all(np.abs(acc) <= 2.0 + 1e-12)
    assert om[2, -1] == pytest.approx(0.5) and om[0, -1] == pytest.approx(-0.5)


def test_path_cost_terms():
    v = np.full((8, 4), 0.5)
    cmap = ConfigurationMap.from_array(v, dt=0.5)
    w = CostWeights(k_a=2.0, k_w=3.0, c_pause=7.0)
    traj = TableTrajectory.integrate(0.0, 0.1, [0.2, 0.0, -0.2], 0.5, pause_thetas={1: 0.0})
    c = path_cost(traj, cmap, w)
    assert c.c_gray == pytest.approx(4 * 0.5)
    expected_acc = 2.0 * (0.04 + 0.0 + 0.04) + 3.0 * np.sum(traj.omega[:-1] ** 2)
    assert c.c_acc == pytest.approx(expected_acc)
    assert c.c_pause == 7.0 and c.c_path == pytest.approx(c.c_acc + c.c_gray + 7.0)


def _small_map(seed, n_angles=24, n_loc=14, black=0.25):
    rng = np.random.default_rng(seed)
    v = rng.uniform(0.05, 1.0, (n_angles, n_loc))
    v[rng.uniform(size=v.shape) < black] = 0.0
    v[0, 0] = 0.7
    return ConfigurationMap.from_array(v, dt=0.5)


@pytest.mark.parametrize("seed", range(6))
def test_optimum_equals_scipy_dijkstra_on_small_graphs(seed):
    cmap = _small_map(seed)
    omega0 = [0.0, 0.37, -0.9][seed % 3]
    weights = CostWeights(c_pause=3.0, c_turn=[0.0, 0.7][seed % 2])  # cheap pauses: some plans take them
    lat = make_lattice(cmap.dt, SMALL_LIMITS, omega0, speed_steps=4)
    pauses = abs(omega0 / lat.d_omega - round(omega0 / lat.d_omega)) < 1e-9  # rest on the speed grid
    assert pauses == (omega0 == 0.0)
    ref = dijkstra_optimum(cmap, 0.0, lat, weights, pauses=pauses)
    # the DP on this lattice (from an off-grid speed: pause-free, no rest node)
    try:
        traj, info = _lattice_optimum(cmap, 0.0, omega0, SMALL_LIMITS, weights, lat, True, None)
    except ValueError:
        assert not np.isfinite(ref)
    else:
        assert info["pauses_possible"] == pauses
        assert lat.n_theta * lat.n_speeds * cmap.n_locations > 1000
        assert path_cost(traj, cmap, weights).c_path == pytest.approx(ref, rel=1e-9)
        assert info["lattice_cost"] == pytest.approx(ref, rel=1e-9)  # the DP's own value, start included
    # plan_optimal: the same at rest; from a moving start it may also lead in onto the rest grid
    try:
        opt = plan_optimal(cmap, 0.0, omega0, SMALL_LIMITS, weights, speed_steps=4, refine=False)
    except ValueError:
        assert not np.isfinite(ref)
        return
    if pauses:
        assert opt.info["lattice_cost"] == pytest.approx(ref, rel=1e-9)
    else:
        assert opt.info["lattice_cost"] <= ref * (1 + 1e-9)


def test_optimum_trajectory_is_exact_and_off_black():
    for seed in range(3):
        cmap, theta0 = random_map(seed, n_angles=72, n_locations=80)
        traj = plan_optimal(cmap, theta0, 0.1, refine=False)
        assert traj.theta[0] == theta0 and traj.omega[0] == 0.1
        assert max(traj.motion_errors()) < 1e-9
        om_x, a_x = traj.limit_excess(TableLimits())
        assert om_x <= 1 + 1e-9 and a_x <= 1 + 1e-9
        assert cmap.inrange(traj.theta, np.arange(cmap.n_locations)).all()
        assert path_cost(traj, cmap).c_path == pytest.approx(traj.info["lattice_cost"], rel=1e-9)


def test_optimum_beats_random_feasible_lattice_paths():
    """The DP is a minimum: no random walk on the same lattice is cheaper."""
    cmap = ConfigurationMap.from_array(np.random.default_rng(3).uniform(0.1, 1, (24, 12)), dt=0.5)
    best = path_cost(plan_optimal(cmap, 0.0, 0.0, SMALL_LIMITS, speed_steps=4, refine=False), cmap).c_path
    lat = make_lattice(0.5, SMALL_LIMITS, 0.0, speed_steps=4)
    rng = np.random.default_rng(0)
    for _ in range(200):
        q, ms = 0, []
        for _ in range(cmap.n_locations - 1):
            m = rng.choice([m for m in range(-lat.m_max, lat.m_max + 1) if lat.q_min <= q + m <= lat.q_max])
            q += m
            ms.append(m)
        traj = TableTrajectory.integrate(0.0, 0.0, np.array(ms) * lat.d_omega / lat.dt, 0.5)
        assert path_cost(traj, cmap).c_path >= best - 1e-9


def test_refinement_only_lowers_the_lattice_cost():
    for seed in range(3):
        cmap, theta0 = random_map(20 + seed, n_angles=90, n_locations=120)
        traj = plan_optimal(cmap, theta0, 0.0)
        lattice = traj.info["lattice_trajectory"]
        assert path_cost(traj, cmap).c_path <= path_cost(lattice, cmap).c_path + 1e-9
        assert path_cost(lattice, cmap).c_path == pytest.approx(traj.info["lattice_cost"], rel=1e-9)
        assert max(traj.motion_errors()) < 1e-9
        assert cmap.inrange(traj.theta, np.arange(cmap.n_locations)).all()


def _walls(free_at_deg, wall_locations, n_loc=60, n_angles=72, value=0.8):
    """A uniform map with full black walls, each with a single free cell."""
    v = np.full((n_angles, n_loc), value)
    for j, deg in zip(wall_locations, free_at_deg):
        v[:, j] = 0.0
        v[int(round(deg / 360 * n_angles)) % n_angles, j] = value
    return ConfigurationMap.from_array(v, dt=0.1)


@pytest.mark.parametrize("walls", [((180,), (10,)), ((180, 0, 180), (10, 25, 40))], ids=["1 pause", "3 pauses"])
def test_optimum_pauses_where_the_map_needs_it(walls):
    """Walls 1.5 s apart whose only free cell is 180 deg from the last: no motion
    within the limits gets there (180 deg takes > 6 s), so each wall costs a pause."""
    from scancell.planning.ray_shooting import plan_ray_shooting

    cmap = _walls(*walls)
    traj = plan_optimal(cmap, 0.0, 0.0)
    assert len(traj.pauses) == len(walls[0])
    bounds = (0,) + walls[1]
    for lo, hi in zip(bounds[:-1], bounds[1:]):  # one pause before each wall, after the last one
        assert sum(lo <= k < hi for k in traj.pauses) == 1, traj.pauses
    assert cmap.inrange(traj.theta, np.arange(cmap.n_locations)).all()
    assert max(traj.motion_errors()) < 1e-9
    for k in traj.pauses:
        assert traj.omega[k + 1] == 0.0 and traj.accel[k] == 0.0
    rs = plan_ray_shooting(cmap, 0.0, 0.0)
    assert len(rs.pauses) >= len(walls[0])
    c_opt, c_rs = path_cost(traj, cmap).c_path, path_cost(rs, cmap).c_path
    assert c_opt <= c_rs + 1e-9
    assert path_cost(traj.info["lattice_trajectory"], cmap).c_path == pytest.approx(traj.info["lattice_cost"], rel=1e-9)


def test_pause_with_a_turn_cost_takes_the_short_way_and_is_priced_once():
    cmap = _walls((90,), (10,), n_loc=30)
    w = CostWeights(c_turn=2.0)
    traj = plan_optimal(cmap, 0.0, 0.0, weights=w, refine=False)
    (k,) = traj.pauses
    turn = traj.theta[k + 1] - traj.theta[k]
    assert abs(turn) <= np.pi
    c = path_cost(traj, cmap, w)
    assert c.c_pause == pytest.approx(w.c_pause + w.c_turn * abs(turn))
    assert c.c_path == pytest.approx(traj.info["lattice_cost"], rel=1e-9)


def reversal_map(n_loc=140, n_angles=360, width_deg=12.0, amplitude_deg=45.0):
    """Black everywhere but a corridor that turns +amplitude and back (the table must
    reverse), lighter along its centre line."""
    j = np.arange(n_loc)
    centre = amplitude_deg * np.sin(np.pi * j / (n_loc - 1))  # 0 -> +A -> 0 deg
    ang = np.arange(n_angles) * 360.0 / n_angles
    d = np.abs((ang[:, None] - centre[None, :] + 180.0) % 360.0 - 180.0)
    v = np.where(d <= width_deg / 2, 1.0 - 0.8 * d / width_deg, 0.0)
    return ConfigurationMap.from_array(v, dt=0.1)


def test_optimum_reverses_the_table_where_the_corridor_turns_back():
    from scancell.planning.ray_shooting import plan_ray_shooting

    cmap = reversal_map()
    traj = plan_optimal(cmap, 0.0, 0.0)
    assert not traj.pauses
    assert cmap.inrange(traj.theta, np.arange(cmap.n_locations)).all()
    assert traj.omega.max() > np.deg2rad(10) and traj.omega.min() < -np.deg2rad(10)  # out and back
    assert np.rad2deg(traj.theta.max()) > 35
    rs = plan_ray_shooting(cmap, 0.0, 0.0)
    assert path_cost(traj, cmap).c_path <= path_cost(rs, cmap).c_path + 1e-9


def test_float32_layers_find_the_same_path_cost():
    cmap, theta0 = random_map(4, n_angles=72, n_locations=60)
    a = plan_optimal(cmap, theta0, 0.0, refine=False, single=False)
    b = plan_optimal(cmap, theta0, 0.0, refine=False, single=True)
    assert a.info["layer_dtype"] == "float64" and b.info["layer_dtype"] == "float32"
    assert b.info["lattice_cost"] == pytest.approx(path_cost(b, cmap).c_path, rel=1e-12)  # re-scored in float64
    assert b.info["lattice_cost"] == pytest.approx(a.info["lattice_cost"], rel=1e-5)


def test_lattice_nodes_on_a_half_cell_boundary_next_to_black_are_black():
    """Lattice angles fall exactly on half-cell boundaries (0.1 deg nodes, 10 deg cells):
    the integrated plan equals them only to rounding, so such a node next to a black
    cell must count as black, or the plan can land on it."""
    from scancell.planning.optimal import _node_costs

    v = np.full((36, 3), 0.5)
    v[1, 1] = 0.0  # the cell centred on 10 deg is black at location 1
    cmap = ConfigurationMap.from_array(v, dt=0.1)
    lat = make_lattice(0.1, TableLimits(), 0.0)
    nc = _node_costs(cmap, 0.0, lat)
    at_5deg = int(round(np.deg2rad(5.0) / lat.d_theta))
    assert np.isclose(at_5deg * lat.d_theta, np.deg2rad(5.0))
    assert np.isinf(nc[1, at_5deg]) and np.isfinite(nc[1, at_5deg - 1]) and np.isfinite(nc[0, at_5deg])


@pytest.mark.parametrize("accel_max, packed", [(3.0, True), (8.0, False)])
def test_decision_store_and_thread_count_keep_the_scipy_optimum(accel_max, packed):
    """4-bit decisions (up to 14 acceleration levels) or a byte each beyond, and the
    layer's rows computed by 1 or 2 threads: the same plan, equal to scipy's optimum."""
    import numba

    from scancell.planning.optimal import decision_store

    limits = TableLimits(omega_max=2.0, accel_max=accel_max)
    cmap = _small_map(11, black=0.2)
    weights = CostWeights(c_pause=3.0)
    lat = make_lattice(cmap.dt, limits, 0.0, speed_steps=4)
    assert (decision_store(cmap.n_locations, lat).shape[2] < lat.n_theta) == packed
    plans = []
    before = numba.get_num_threads()
    try:
        for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
            numba.set_num_threads(threads)
            plans.append(plan_optimal(cmap, 0.0, 0.0, limits, weights, speed_steps=4, refine=False))
    finally:
        numba.set_num_threads(before)
    ref = dijkstra_optimum(cmap, 0.0, lat, weights)
    for tr in plans:
        assert tr.info["lattice_cost"] == pytest.approx(ref, rel=1e-9)
        np.testing.assert_array_equal(tr.accel, plans[0].accel)
        assert tr.pauses == plans[0].pauses


def test_a_long_scan_fits_the_default_lattice_limit_and_beyond_is_a_clear_error():
    """360 x 5000 locations at dt 0.1 s (558 M cells, ~0.4 GB of DP) plans without
    raising the limit; five times that is refused before anything is allocated."""
    from scancell.planning.optimal import check_lattice_size

    lat = make_lattice(0.1, TableLimits(), 0.0)
    check_lattice_size(lat, 5000)
    with pytest.raises(ValueError, match=r"lattice of 3600 angles x 31 speeds x 25000 locations: .* more than the "
                                         r"limit of .*SCANCELL_MAX_LATTICE_CELLS"):
        check_lattice_size(lat, 25000)


def test_a_table_fast_for_its_acceleration_gets_a_lattice_that_can_accelerate():
    # 90 deg/s but 30 deg/s^2 at dt 0.1 s: a_max*dt = 3 deg/s, below the 6 deg/s speed step of
    # 15 speed steps, so that lattice would hold no acceleration; it is refined instead
    limits = TableLimits(omega_max=np.deg2rad(90.0), accel_max=np.deg2rad(30.0))
    lat = make_lattice(0.1, limits, 0.0, speed_steps=15)
    assert lat.m_max >= 1 and lat.d_omega <= limits.accel_max * 0.1 * (1 + 1e-9)
    assert lat.q_max * lat.d_omega <= limits.omega_max * (1 + 1e-9)
    # an explicit angle count is kept, and its lattice refused
    with pytest.raises(ValueError, match="too coarse"):
        make_lattice(0.1, limits, 0.0, n_theta=120)
    from scancell.planning.optimal_policy import plan_policy
    from scancell.planning.ray_shooting import VALUE_PARAMS, plan_ray_shooting

    cmap, theta0 = random_map(3, n_angles=36, n_locations=30, dt=0.1)
    rs = plan_ray_shooting(cmap, theta0, 0.0, limits)
    opt = plan_optimal(cmap, theta0, 0.0, limits)  # raised "lattice too coarse" before
    rsv = plan_ray_shooting(cmap, theta0, 0.0, limits, params=VALUE_PARAMS)
    pol = plan_policy(cmap, theta0, 0.0, limits)
    c_opt = path_cost(opt, cmap).c_path
    for other in (rs, rsv, pol):
        assert path_cost(other, cmap).n_black == 0
        assert c_opt <= path_cost(other, cmap).c_path * (1 + 1e-9)
    assert np.abs(np.asarray(opt.accel)).max() <= limits.accel_max * (1 + 1e-9)


def test_the_optimum_is_never_above_ray_shooting_whose_plan_it_refines():
    # a small cell where the lattice optimum's corridor, refined, stays above Ray Shooting's
    # plan (found by a random sweep of maps, limits and weights)
    from scancell.planning.ray_shooting import VALUE_PARAMS, plan_ray_shooting

    limits = TableLimits(omega_max=np.deg2rad(38.0), accel_max=np.deg2rad(134.0))
    weights = CostWeights(k_a=25.5, k_w=4.8, c_pause=28.7)
    cmap, theta0 = random_map(25, n_angles=72, n_locations=26)
    rs = min(path_cost(plan_ray_shooting(cmap, theta0, 0.0, limits, weights, p), cmap, weights).c_path
             for p in (None, VALUE_PARAMS))
    alone = plan_optimal(cmap, theta0, 0.0, limits, weights, planner_starts=False)
    assert path_cost(alone, cmap, weights).c_path > rs * (1 + 1e-4)
    opt = plan_optimal(cmap, theta0, 0.0, limits, weights)
    assert path_cost(opt, cmap, weights).c_path <= rs * (1 + 1e-12)
    assert opt.info["refined_from"].startswith("ray_shooting")
    assert max(opt.motion_errors()) < 1e-9 and path_cost(opt, cmap, weights).n_black == 0


@pytest.mark.parametrize("omega0_deg", [25.3, -7.77])
def test_a_moving_start_off_the_speed_grid_still_gets_an_optimum_with_pauses(omega0_deg):
    # the lattice around an off-grid start speed has no rest node (no pause edge); the optimum
    # leads in with one continuous step onto a grid that holds rest, or pauses right away
    from scancell.planning.ray_shooting import plan_ray_shooting

    omega0 = np.deg2rad(omega0_deg)
    v = np.full((72, 30), 0.6)
    v[:, 12] = 0.0
    v[40:43, 12] = 0.7  # a wall 1.1 s ahead, its one gap at 200-210 deg
    v[:, 22] = 0.0
    v[4:7, 22] = 0.7  # and another, its gap half a turn away: at least one pause
    cmap = ConfigurationMap.from_array(v, 0.1)
    rs = plan_ray_shooting(cmap, 0.0, omega0)
    opt = plan_optimal(cmap, 0.0, omega0)  # raised "no lattice path ... without pauses" before
    assert opt.omega[0] == omega0 and opt.theta[0] == 0.0
    assert len(opt.pauses) >= 1 and path_cost(opt, cmap).n_black == 0
    assert max(opt.motion_errors()) < 1e-9
    assert path_cost(opt, cmap).c_path <= path_cost(rs, cmap).c_path * (1 + 1e-9)


def test_a_moving_start_into_a_wall_pauses_at_once_and_turns_the_short_way():
    from scancell.planning.ray_shooting import plan_ray_shooting

    v = np.full((72, 30), 0.6)
    v[:, 1] = 0.0
    v[40:43, 1] = 0.7  # location 1: only 200-210 deg free, out of reach in one step
    cmap = ConfigurationMap.from_array(v, 0.1)
    weights = CostWeights(c_turn=3.0)
    opt = plan_optimal(cmap, 0.0, np.deg2rad(25.3), weights=weights)
    assert opt.pauses[0] == 0 and opt.info["lead_in"] == {"pause": True}
    assert -160.0 <= np.rad2deg(opt.theta[1]) <= -150.0  # turned back 150-160 deg, not on 200-210
    rs = plan_ray_shooting(cmap, 0.0, np.deg2rad(25.3), weights=weights)
    assert path_cost(opt, cmap, weights).c_path <= path_cost(rs, cmap, weights).c_path * (1 + 1e-9)


def test_a_coarse_angle_step_does_not_miss_a_one_cell_gap():
    # 85 deg/s at dt 0.25 s: 15 speed steps give 0.71 deg angle nodes, wider than this map's
    # 0.5 deg cells, so no node lay in a one-cell gap and the optimum refused the map (Ray
    # Shooting, continuous, passed); the lattice now has at least the map's angle count
    limits = TableLimits(omega_max=np.deg2rad(85.0), accel_max=np.deg2rad(160.0))
    lat = make_lattice(0.25, limits, 0.0, speed_steps=15)
    assert lat.n_theta < 720
    assert make_lattice(0.25, limits, 0.0, speed_steps=15, min_angles=720).n_theta >= 720
    v = np.full((720, 16), 0.6)
    v[:, 8] = 0.0
    v[301, 8] = 0.9
    cmap = ConfigurationMap.from_array(v, 0.25)
    opt = plan_optimal(cmap, 0.0, 0.0, limits)
    assert path_cost(opt, cmap).n_black == 0
    assert abs(np.rad2deg(opt.theta[8]) % 360 - 150.5) <= 0.25

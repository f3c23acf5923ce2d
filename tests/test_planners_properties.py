"""Every planner on random maps: limits, Eq. 3-4, off black, start state; the optimum
below the others; Ray Shooting online = offline; smoothing; local maxima's excess."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scancell.planning.baselines import plan_local_maxima, plan_still
from scancell.planning.cost import path_cost
from scancell.planning.optimal import plan_optimal
from scancell.planning.random_maps import random_map
from scancell.planning.ray_shooting import (
    RayShootingParams,
    RayShootingStepper,
    plan_ray_shooting,
    ray_costs_numpy,
)
from scancell.planning.smoothing import smooth
from scancell.planning.table_trajectory import CostWeights, TableLimits

LIMITS = TableLimits()
PLANNERS = {
    "optimal": plan_optimal,
    "ray_shooting": plan_ray_shooting,
    "still": plan_still,
}


def check_valid(traj, cmap, theta0, omega0, limits=LIMITS):
    assert traj.theta[0] == theta0 and traj.omega[0] == omega0
    om_err, th_err = traj.motion_errors()
    assert om_err < 1e-9 and th_err < 1e-9, traj.planner
    om_x, a_x = traj.limit_excess(limits)
    assert om_x <= 1 + 1e-9 and a_x <= 1 + 1e-9, (traj.planner, om_x, a_x)
    # off black everywhere: a pause lands on an allowed angle too
    assert cmap.inrange(traj.theta, np.arange(traj.n)).all(), traj.planner
    for k in traj.pauses:
        assert traj.omega[k + 1] == 0.0 and traj.accel[k] == 0.0


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), omega_frac=st.floats(-1.0, 1.0), planner=st.sampled_from(sorted(PLANNERS)))
def test_every_planner_is_valid_on_random_maps(seed, omega_frac, planner):
    cmap, theta0 = random_map(seed, n_angles=90, n_locations=80)
    omega0 = omega_frac * LIMITS.omega_max
    try:
        traj = PLANNERS[planner](cmap, theta0, omega0)
    except ValueError as err:  # only the optimum, started off its speed grid (no pause edges)
        assert planner == "optimal" and "without pauses" in str(err)
        return
    check_valid(traj, cmap, theta0, omega0)
    if planner != "ray_shooting":
        sm = smooth(traj, cmap)
        check_valid(sm, cmap, theta0, omega0)


@pytest.mark.parametrize("seed", range(4))
def test_optimum_is_cheapest(seed):
    cmap, theta0 = random_map(100 + seed, n_angles=120, n_locations=150)
    costs = {name: path_cost(f(cmap, theta0, 0.0), cmap).c_path for name, f in PLANNERS.items()}
    rs = plan_ray_shooting(cmap, theta0, 0.0)
    costs["smoothed"] = path_cost(smooth(rs, cmap), cmap).c_path
    costs["local_maxima"] = path_cost(plan_local_maxima(cmap, theta0, 0.0), cmap).c_path
    for name, c in costs.items():  # the refined optimum, pauses included, is the cheapest
        assert costs["optimal"] <= c + 1e-9, (name, costs)


def test_ray_shooting_online_steps_reproduce_the_plan():
    cmap, theta0 = random_map(7, n_angles=90, n_locations=120)
    plan = plan_ray_shooting(cmap, theta0, 0.05)
    stepper = RayShootingStepper(cmap)
    th, om = theta0, 0.05
    pauses = []
    for k in range(cmap.n_locations - 1):
        s = stepper.step(k, th, om)
        th, om = s.theta_next, s.omega_next
        if s.paused:
            pauses.append(k)
        assert th == plan.theta[k + 1] and om == plan.omega[k + 1]
    assert tuple(pauses) == plan.pauses


def test_online_stepper_from_a_disturbed_state_never_lands_on_black():
    cmap, theta0 = random_map(11, n_angles=90, n_locations=100)
    stepper = RayShootingStepper(cmap)
    rng = np.random.default_rng(0)
    for k in rng.integers(0, cmap.n_locations - 1, 60):
        th, om = rng.uniform(0, 2 * np.pi), rng.uniform(-1, 1) * LIMITS.omega_max
        s = stepper.step(int(k), th, om)
        assert cmap.inrange(s.theta_next, k + 1)
        assert abs(s.omega_next) <= LIMITS.omega_max + 1e-12
        if not s.paused:
            assert abs(s.accel) <= LIMITS.accel_max + 1e-12


def test_numba_ray_scores_match_numpy():
    cmap, _ = random_map(5, n_angles=90, n_locations=100)
    stepper = RayShootingStepper(cmap)
    if not stepper._numba:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(2)
    for growing in (True, False):
        for _ in range(20):
            k = int(rng.integers(0, 98))
            th, om = rng.uniform(0, 7), rng.uniform(-0.5, 0.5)
            stepper.params = RayShootingParams(growing_penalty=growing)
            nb = stepper.ray_costs(k, th, om).copy()
            h = min(stepper.params.lookahead, cmap.n_locations - 1 - k)
            ref, _ = ray_costs_numpy(cmap.values, cmap.d_theta, th, om, stepper.rays, k, h, cmap.dt,
                                     LIMITS.omega_max, CostWeights(), stepper.params.c_big, growing)
            np.testing.assert_allclose(nb, ref, rtol=1e-9, atol=1e-9)


def test_growing_penalty_cuts_pauses():
    maps = [random_map(s, n_angles=120, n_locations=200) for s in (3, 10, 12, 14)]
    pauses = {}
    for growing in (True, False):
        p = RayShootingParams(growing_penalty=growing)
        pauses[growing] = sum(len(plan_ray_shooting(m, th0, 0.0, params=p).pauses) for m, th0 in maps)
    assert pauses[True] < pauses[False], pauses


def test_still_baseline_pauses_only_where_black():
    cmap, theta0 = random_map(3, n_angles=90, n_locations=150)
    traj = plan_still(cmap, theta0, 0.0)
    for k in range(traj.n - 1):
        if k in traj.pauses:
            assert not cmap.inrange(traj.theta[k], k + 1)  # staying would be on black
        else:
            assert traj.theta[k + 1] == traj.theta[k]


def test_local_maxima_follows_column_maxima_and_reports_its_excess():
    cmap, theta0 = random_map(2, n_angles=90, n_locations=100)
    traj = plan_local_maxima(cmap, theta0, 0.0)
    j = np.arange(1, cmap.n_locations)
    assert np.allclose(cmap.values[cmap.cell_index(traj.theta[1:]), j], cmap.values[:, 1:].max(axis=0))
    om_x, a_x = traj.info["limit_excess"]
    assert a_x > 1.0  # it jumps between maxima: beyond the table's acceleration
    rs = plan_ray_shooting(cmap, theta0, 0.0)
    assert path_cost(traj, cmap).c_acc > 10 * path_cost(rs, cmap).c_acc


def test_smoothing_lowers_ray_shooting_jerk_without_cost():
    for seed in (0, 1, 3):
        cmap, theta0 = random_map(seed, n_angles=120, n_locations=200)
        rs = plan_ray_shooting(cmap, theta0, 0.0)
        sm = smooth(rs, cmap)
        check_valid(sm, cmap, theta0, 0.0)
        assert sm.pauses == rs.pauses
        assert sm.jerk_peak() < rs.jerk_peak()
        assert path_cost(sm, cmap).c_path <= path_cost(rs, cmap).c_path + 1e-9

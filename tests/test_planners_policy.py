"""The closed-loop optimal policy (cost-to-go tables used online) and the certified
lower bound of the continuous problem."""

import numpy as np
import pytest

from scancell.planning.cost import path_cost
from scancell.planning.lower_bound import continuous_lower_bound
from scancell.planning.optimal import plan_optimal
from scancell.planning.optimal_policy import OptimalPolicyParams, OptimalPolicyStepper, plan_policy
from scancell.planning.random_maps import random_map
from scancell.planning.ray_shooting import plan_ray_shooting
from scancell.planning.table_trajectory import TableLimits
from tests.test_planners_core import _walls, reversal_map
from tests.test_planners_properties import check_valid


@pytest.mark.parametrize("seed", [3, 9])
def test_policy_plan_is_valid_and_near_the_optimum(seed):
    cmap, theta0 = random_map(seed, n_angles=120, n_locations=150)
    opt = path_cost(plan_optimal(cmap, theta0, 0.0), cmap).c_path
    pol = plan_policy(cmap, theta0, 0.0)
    check_valid(pol, cmap, theta0, 0.0)
    assert opt <= path_cost(pol, cmap).c_path <= 1.15 * opt


def test_policy_pauses_where_the_map_needs_it_and_survives_off_lattice_starts():
    cmap = _walls((180, 0, 180), (10, 25, 40))
    stepper = OptimalPolicyStepper(cmap)
    pol = plan_policy(cmap, 0.0, 0.0, stepper=stepper)
    assert len(pol.pauses) == 3
    check_valid(pol, cmap, 0.0, 0.0)
    # a start off the lattice (angle and speed between nodes) and moving
    off = plan_policy(cmap, 0.0123, 0.0377, stepper=stepper)
    check_valid(off, cmap, 0.0123, 0.0377)
    assert len(off.pauses) == 3


def test_policy_follows_the_corridor_back_and_rejects_bad_measurements():
    cmap = reversal_map()
    stepper = OptimalPolicyStepper(cmap)
    pol = plan_policy(cmap, 0.0, 0.0, stepper=stepper)
    check_valid(pol, cmap, 0.0, 0.0)
    assert not pol.pauses and pol.omega.min() < -np.deg2rad(5)
    with pytest.raises(ValueError, match="finite"):
        stepper.step(3, np.nan, 0.0)
    with pytest.raises(ValueError, match="step index"):
        stepper.step(cmap.n_locations - 1, 0.0, 0.0)
    a, b = stepper.step(5, 0.1, 0.2), stepper.step(5, 0.1, 0.2)  # no state changes between calls
    assert a.accel == b.accel and a.theta_next == b.theta_next


def test_policy_under_measurement_noise_stays_off_black_and_close():
    cmap, theta0 = random_map(4, n_angles=120, n_locations=150)
    stepper = OptimalPolicyStepper(cmap)
    clean = path_cost(plan_policy(cmap, theta0, 0.0, stepper=stepper), cmap).c_path
    rng = np.random.default_rng(0)
    noisy = plan_policy(cmap, theta0, 0.0, stepper=stepper,
                        measure=lambda k, th, om: (th, om + np.deg2rad(0.5) * rng.standard_normal()))
    assert cmap.inrange(noisy.theta, np.arange(cmap.n_locations)).all()
    assert path_cost(noisy, cmap).c_path <= 1.25 * clean  # it reacts to noise it cannot tell from motion
    pushed = plan_policy(cmap, theta0, 0.0, stepper=stepper,
                         disturb=lambda k, th, om: (th, om + np.deg2rad(0.5) * rng.standard_normal()))
    assert cmap.inrange(pushed.theta, np.arange(cmap.n_locations)).all()
    assert path_cost(pushed, cmap).c_path <= 1.10 * clean


def test_table_memory_bound_coarsens_the_lattice_or_says_why():
    cmap, _ = random_map(1, n_angles=90, n_locations=100)
    big = OptimalPolicyStepper(cmap)
    small = OptimalPolicyStepper(cmap, params=OptimalPolicyParams(max_table_bytes=big.table_bytes / 3))
    assert small.table_bytes <= big.table_bytes / 3 + 1
    with pytest.raises(ValueError, match="max_table_bytes"):
        OptimalPolicyStepper(cmap, params=OptimalPolicyParams(max_table_bytes=1000))


@pytest.mark.parametrize("seed", [0, 5])
def test_lower_bound_is_below_every_plan(seed):
    cmap, theta0 = random_map(seed, n_angles=90, n_locations=100)
    lb = continuous_lower_bound(cmap, theta0, 0.0)
    opt = plan_optimal(cmap, theta0, 0.0)
    rs = plan_ray_shooting(cmap, theta0, 0.0)
    pol = plan_policy(cmap, theta0, 0.0)
    costs = [opt.info["refined_cost"], opt.info["lattice_cost"], path_cost(rs, cmap).c_path, path_cost(pol, cmap).c_path]
    assert 0 < lb <= min(costs)
    assert lb >= 0.85 * opt.info["refined_cost"]  # a bound that says something (the first version: 0.7)
    # nested cells (every bin of the finer grid inside one of the coarser) give a bound at least as high
    coarse = continuous_lower_bound(cmap, theta0, 0.0, angle_bins=900, speed_bins=30, single=False)
    fine = continuous_lower_bound(cmap, theta0, 0.0, angle_bins=1800, speed_bins=60, single=False)
    assert coarse <= fine + 1e-9
    # float32 with its rounding allowance stays below float64 and within 1e-4 of it
    f32 = continuous_lower_bound(cmap, theta0, 0.0, angle_bins=1800, speed_bins=60)
    assert fine * (1 - 1e-4) <= f32 <= fine


@pytest.mark.parametrize("seed", range(4))
def test_lower_bound_below_the_lattice_and_refined_optimum_on_small_random_maps(seed):
    """Small maps with fast limits and turn costs (pauses priced by the turn), the
    lattice optimum and its refinement both above the bound."""
    from scancell.planning.table_trajectory import CostWeights

    cmap, theta0 = random_map(100 + seed, n_angles=36, n_locations=40, dt=0.2)
    weights = CostWeights(c_pause=5.0, c_turn=[0.0, 1.0][seed % 2])
    opt = plan_optimal(cmap, theta0, 0.0, weights=weights, policy_start=False)
    lb = continuous_lower_bound(cmap, theta0, 0.0, weights=weights)
    assert 0 < lb <= opt.info["refined_cost"] <= opt.info["lattice_cost"] + 1e-9
    assert "fine_lattice" in opt.info["refined_costs"]  # the finer lattice's path was refined too


def test_lower_bound_on_pause_maps_counts_the_pauses():
    cmap = _walls((180, 0, 180), (10, 25, 40))
    lb = continuous_lower_bound(cmap, 0.0, 0.0, TableLimits())
    assert 3 * 50.0 <= lb <= path_cost(plan_optimal(cmap, 0.0, 0.0), cmap).c_path


def test_ray_shooting_with_a_terminal_value_matches_numpy_and_is_valid():
    from scancell.planning.ray_shooting import RayShootingParams, RayShootingStepper

    cmap, theta0 = random_map(6, n_angles=120, n_locations=150)
    params = RayShootingParams(terminal_value=True, lookahead=15)
    a = RayShootingStepper(cmap, params=params)
    b = RayShootingStepper(cmap, params=RayShootingParams(terminal_value=True, lookahead=15, use_numba=False))
    for k, th, om in ((0, theta0, 0.0), (40, theta0 + 0.3, -0.2), (140, theta0, 0.1)):
        np.testing.assert_allclose(a.ray_costs(k, th, om), b.ray_costs(k, th, om), rtol=1e-9)
    traj = plan_ray_shooting(cmap, theta0, 0.0, params=params)
    check_valid(traj, cmap, theta0, 0.0)
    # the cost-to-go makes the rays see past their lookahead: not worse than plain here
    assert path_cost(traj, cmap).c_path <= path_cost(plan_ray_shooting(cmap, theta0, 0.0), cmap).c_path * 1.02


def test_speed_estimate_filters_small_discrepancies_and_takes_large_ones():
    from scancell.planning.optimal_policy import estimate_state

    p = OptimalPolicyParams(speed_noise=np.deg2rad(0.5), speed_gain=0.3)
    pred = (1.0, 0.2)
    small = 0.2 + np.deg2rad(1.0)  # 2 sigma: blended
    assert estimate_state((1.01, small), pred, p) == pytest.approx((1.01, 0.2 + 0.3 * np.deg2rad(1.0)))
    large = 0.2 + np.deg2rad(2.0)  # 4 sigma: a real discrepancy (lag, push): taken as measured
    assert estimate_state((1.01, large), pred, p) == (1.01, large)
    assert estimate_state((1.01, small), None, p) == (1.01, small)  # no prediction: the measurement
    off = OptimalPolicyParams(speed_noise=0.0)
    assert estimate_state((1.01, small), pred, off) == (1.01, small)


def test_policy_following_the_optimum_beats_v_alone_under_speed_noise():
    """With the refined optimum as reference and the speed estimator, the policy run
    from a disturbed start with 0.5 deg/s speed noise (on the true speed, or on its
    measurement) costs less than the policy on V alone, unfiltered, with the same
    noise; undisturbed it reproduces the optimum."""
    import dataclasses

    rng = np.random.default_rng(1)
    for seed in (3, 4):
        cmap, theta0 = random_map(seed, n_angles=120, n_locations=150)
        opt = plan_optimal(cmap, theta0, 0.0)
        c_opt = path_cost(opt, cmap).c_path
        follow = OptimalPolicyStepper(cmap, reference=opt)
        v_only = follow.with_options(reference=None, params=dataclasses.replace(OptimalPolicyParams(), speed_noise=0.0))
        clean = plan_policy(cmap, theta0, 0.0, stepper=follow)
        assert path_cost(clean, cmap).c_path <= 1.001 * c_opt
        kicks = np.deg2rad(0.5) * rng.standard_normal(cmap.n_locations)
        noise = lambda k, th, om: (th, om + kicks[k])  # noqa: E731
        for kind in ("disturb", "measure"):
            ours, theirs = (path_cost(plan_policy(cmap, theta0 + 0.01, np.deg2rad(1.0), stepper=st, **{kind: noise}),
                                      cmap) for st in (follow, v_only))
            assert ours.n_black == 0
            assert ours.c_path < theirs.c_path
            assert ours.c_path <= 1.05 * c_opt


def test_rejoin_cancels_a_deviation_from_the_reference():
    """From a state off the reference, the rejoin candidate's corrections bring angle
    and speed back onto it after its span (least squares, within the limits)."""
    from scancell.planning.optimal_policy import _reference_arrays, _rejoin
    from scancell.planning.table_trajectory import CostWeights, TableTrajectory

    cmap, theta0 = random_map(2, n_angles=120, n_locations=80)
    opt = plan_optimal(cmap, theta0, 0.0, refine=False)
    ref = TableTrajectory.integrate(opt.theta[0], 0.0, np.zeros(79), cmap.dt)  # standing still: no pauses
    arrays = _reference_arrays(ref, cmap, CostWeights())
    lim = TableLimits()
    th, om = theta0 + np.deg2rad(0.3), np.deg2rad(0.8)
    H = 16
    c, a0 = _rejoin(np.ascontiguousarray(cmap.values), cmap.d_theta, th, om, om, om, 0, H, cmap.dt, lim.accel_max,
                    lim.omega_max, 10.0, 1.0, *arrays)
    assert np.isfinite(c) and a0 < 0  # brakes first
    # replay its corrections: alpha + beta*(H - i - 1/2) from the two end conditions
    import scipy.linalg

    w = H - np.arange(H) - 0.5
    A = np.array([[cmap.dt * H, cmap.dt * w.sum()], [cmap.dt ** 2 * w.sum(), cmap.dt ** 2 * (w ** 2).sum()]])
    alpha, beta = scipy.linalg.solve(A, [-om, -(np.deg2rad(0.3) + H * cmap.dt * om)])
    acc = alpha + beta * w
    assert acc[0] == pytest.approx(a0)
    tr = TableTrajectory.integrate(th, om, acc, cmap.dt)
    assert tr.theta[-1] == pytest.approx(ref.theta[H], abs=1e-9) and tr.omega[-1] == pytest.approx(0.0, abs=1e-9)


def test_filtered_policy_never_steps_on_black_through_narrow_gaps_under_pushes():
    """A map whose walls leave narrow gaps (an unseen-style "pause" map, a seed outside
    the compare suite), the true speed pushed by 0.5 deg/s each step: the speed
    estimate lags the push, so the next location must be off black for the measured
    speed too (``decide``'s second speed).  Without that check this map's policy
    stepped on black under 2 of these 3 push sequences (measured); with it, never."""
    from scancell.planning.suite_maps import unseen_map

    cmap, theta0 = unseen_map(60006, 180, 200, kind="pause")
    opt = plan_optimal(cmap, theta0, 0.0, policy_start=False, fine_start=0)
    stepper = OptimalPolicyStepper(cmap, reference=opt)
    for seed in range(3):
        kicks = np.deg2rad(0.5) * np.random.default_rng(seed).standard_normal(cmap.n_locations)
        tr = plan_policy(cmap, theta0, 0.0, stepper=stepper, disturb=lambda k, th, om: (th, om + kicks[k]))
        assert cmap.inrange(tr.theta, np.arange(cmap.n_locations)).all()

"""Bad input: a clear ValueError (or, online, a recorded pause), never a silent wrong path."""

import numpy as np
import pytest

from scancell.planning.baselines import plan_local_maxima, plan_still
from scancell.planning.configuration_map import ConfigurationMap
from scancell.planning.optimal import plan_optimal
from scancell.planning.ray_shooting import RayShootingParams, RayShootingStepper, plan_ray_shooting
from scancell.planning.table_trajectory import CostWeights, TableLimits

PLANNERS = [plan_optimal, plan_ray_shooting, plan_still, plan_local_maxima]


def _map(n_angles=36, n_loc=30):
    v = np.full((n_angles, n_loc), 0.8)
    v[10:20, 12:18] = 0.0
    return ConfigurationMap.from_array(v, dt=0.1)


@pytest.mark.parametrize("kw", [dict(omega_max=0.0), dict(accel_max=-1.0), dict(omega_max=np.nan),
                                dict(accel_max=np.inf)])
def test_limits_must_be_positive_and_finite(kw):
    with pytest.raises(ValueError, match="table limit"):
        TableLimits(**kw)


def test_weights_and_params_are_checked():
    with pytest.raises(ValueError):
        CostWeights(k_a=-1.0)
    with pytest.raises(ValueError):
        RayShootingParams(lookahead=0)


@pytest.mark.parametrize("planner", PLANNERS)
@pytest.mark.parametrize("theta0, omega0", [(np.nan, 0.0), (0.0, np.nan), (np.inf, 0.0)])
def test_nan_start_is_an_error(planner, theta0, omega0):
    with pytest.raises(ValueError, match="finite"):
        planner(_map(), theta0, omega0)


@pytest.mark.parametrize("planner", PLANNERS)
def test_start_on_black_is_an_error(planner):
    cmap = _map()
    cmap.values[5, 0] = 0.0
    with pytest.raises(ValueError, match="black"):
        planner(cmap, 5 * cmap.d_theta, 0.0)


@pytest.mark.parametrize("planner", PLANNERS)
def test_start_faster_than_the_table_is_an_error(planner):
    with pytest.raises(ValueError, match="omega_max"):
        planner(_map(), 0.0, 2 * TableLimits().omega_max)


@pytest.mark.parametrize("planner", PLANNERS)
def test_all_black_column_is_an_error(planner):
    cmap = _map()
    cmap.values[:, 20] = 0.0
    with pytest.raises(ValueError, match=r"every table angle is black at location\(s\) \[20\]"):
        planner(cmap, 0.0, 0.0)
    with pytest.raises(ValueError, match="every table angle is black"):
        RayShootingStepper(cmap)


def test_optimum_pauses_where_no_motion_gets_through_and_says_why_when_it_cannot():
    # A wall at location 10 with one free cell 180 deg away: the table cannot get there
    # in 1 s, so no pause-free path exists; both planners pause there.
    v = np.full((36, 30), 0.8)
    v[:, 10] = 0.0
    v[18, 10] = 0.8
    cmap = ConfigurationMap.from_array(v, dt=0.1)
    opt = plan_optimal(cmap, 0.0, 0.0)
    assert len(opt.pauses) == 1 and cmap.inrange(opt.theta, np.arange(30)).all()
    traj = plan_ray_shooting(cmap, 0.0, 0.0)
    assert 9 in traj.pauses and cmap.inrange(traj.theta[10], 10)
    assert cmap.inrange(traj.theta, np.arange(30)).all()
    # started moving at a speed off the lattice's speed grid (no pause edge lands at rest on
    # its lattice): the optimum leads in onto the rest grid and pauses all the same
    moving = plan_optimal(cmap, 0.0, 0.0123)
    assert len(moving.pauses) == 1 and cmap.inrange(moving.theta, np.arange(30)).all()
    assert moving.omega[0] == 0.0123
    # where nothing gets through, even with pauses, it says so
    v[:, 20] = 0.0
    with pytest.raises(ValueError, match="black at location"):
        plan_optimal(ConfigurationMap.from_array(v, dt=0.1), 0.0, 0.0123)


def test_stepper_rejects_bad_measurements_and_pauses_from_black():
    cmap = _map()
    stepper = RayShootingStepper(cmap)
    with pytest.raises(ValueError, match="finite"):
        stepper.step(0, np.nan, 0.0)
    with pytest.raises(ValueError, match="step index"):
        stepper.step(cmap.n_locations - 1, 0.0, 0.0)
    # measured inside the black block just before it ends: the next state is allowed
    s = stepper.step(12, 15 * cmap.d_theta, 0.0)
    assert cmap.inrange(s.theta_next, 13)
    if s.paused:
        assert s.omega_next == 0.0 and s.accel == 0.0


def test_map_validation_rejects_nan_values():
    with pytest.raises(ValueError):
        ConfigurationMap.from_array(np.full((4, 4), np.nan), dt=0.1)


@pytest.mark.parametrize("seconds", [0.0, -1.0, np.nan, np.inf])
def test_compare_refuses_a_lower_bound_budget_that_is_not_a_positive_time(tmp_path, seconds):
    from scancell.planning.compare import run_compare

    with pytest.raises(ValueError, match="lower bound's time per location"):
        run_compare(tmp_path / "cmp", bound_seconds=seconds, log=lambda *a: None)
    assert not (tmp_path / "cmp").exists()  # refused before anything is written


@pytest.mark.parametrize("jobs", [0, -2, 1.5])
def test_compare_refuses_a_number_of_jobs_that_is_not_a_whole_positive_number(tmp_path, jobs):
    from scancell.planning.compare import run_compare

    with pytest.raises(ValueError, match="jobs must be a whole number >= 1"):
        run_compare(tmp_path / "cmp", jobs=jobs, log=lambda *a: None)
    assert not (tmp_path / "cmp").exists()

"""The planners in the whole diagram: the online pause path (pause, turn, resume,
finish, never on black) for Ray Shooting and the closed-loop optimal policy, and
``planner: !OptimalPolicy`` in the scenario schema."""

import dataclasses

import numpy as np
import pytest

from scancell.diagrams.builder import build_diagram, prepare_scan
from scancell.diagrams.planner_system import DONE, PAUSE, RESUME
from scancell.diagrams.policy_planner_system import OptimalPolicy, OptimalPolicyPlannerSystem
from scancell.diagrams.scenario import load_scenario
from scancell.diagrams.simulate import run_simulation
from scancell.planning.configuration_map import ConfigurationMap

WALL = 20  # location whose free angles are all >= 100 deg from the start angle


@pytest.fixture(scope="module")
def wall_scan():
    """The helix's first 40 locations (one path around the cylinder's side) with a
    wall: at location 20 only angles >= 100 deg from the start stay free (a subset of
    the real free set, so the arm reaches every location); the table cannot get there
    in time without a pause."""
    scenario = load_scenario(scenario_name="Helix", scenario_text="{max_locations: 40, map_angles: 120}")
    prepared = prepare_scan(scenario)
    v = prepared.cmap.values.copy()
    off = np.abs((prepared.cmap.angles - prepared.theta0 + np.pi) % (2 * np.pi) - np.pi)
    v[off < np.deg2rad(100), WALL] = 0.0
    assert (v[:, WALL] > 0).any()
    cmap = ConfigurationMap(values=v, dt=prepared.cmap.dt, meta=prepared.cmap.meta, path=prepared.cmap.path)
    return scenario, dataclasses.replace(prepared, cmap=cmap)


@pytest.mark.parametrize("planner", ["!RayShooting {}", "!RayShooting {terminal_value: true, lookahead: 15}",
                                     "!OptimalPolicy {horizon: 8}"])
def test_online_pause_path_pauses_turns_resumes_and_finishes_off_black(wall_scan, planner):
    scenario, prepared = wall_scan
    scenario = dataclasses.replace(scenario, planner=load_scenario(data=f"planner: {planner}").planner)
    cell = build_diagram(scenario, prepared=prepared)
    result = run_simulation(cell, progress=False)
    assert result.completed and result.ik_failures == 0 and result.firmware_errors == 0
    assert 1 <= len(result.pauses) <= 2 and min(result.pauses) < WALL
    phases = set(np.unique(result.phase).astype(int))
    assert {PAUSE, RESUME, DONE} <= phases
    # every location is scanned at an angle the map allows (decisions are made there)
    k, theta = result.plan[:, 0].astype(int), result.plan[:, 1]
    assert set(k) == set(range(len(prepared.path) - 1))
    assert prepared.cmap.inrange(theta, k).all()
    # the pause turned the table: right after it, the angle is far from the start
    p = result.pauses[0]
    after = theta[k == p + 1][0]
    assert abs((after - prepared.theta0 + np.pi) % (2 * np.pi) - np.pi) > np.deg2rad(90)


def test_optimal_policy_in_the_scenario_schema_and_the_diagram():
    scenario = load_scenario(scenario_name="Default",
                             scenario_text="{max_locations: 30, map_angles: 120, planner: !OptimalPolicy {n_actions: 21}}")
    assert scenario.planner == OptimalPolicy(n_actions=21)
    cell = build_diagram(scenario)
    assert isinstance(cell.planner, OptimalPolicyPlannerSystem)
    result = run_simulation(cell, progress=False)
    assert result.completed and result.pauses == [] and result.ik_failures == 0
    assert prepare_scan(scenario).cmap.inrange(result.plan[:, 1], result.plan[:, 0].astype(int)).all()


@pytest.mark.parametrize("text, word", [("planner: !OptimalPolicy {horizon: 0}", "planner.horizon"),
                                        ("planner: !OptimalPolicy {n_actions: 2}", "planner.n_actions"),
                                        ("planner: !OptimalPolicy {speed_step: 3}", "speed_step"),
                                        ("planner: !OptimalPolicy {rejoin_time: 0.0}", "planner.rejoin_time"),
                                        ("planner: !OptimalPolicy {speed_noise_deg_s: -1.0}",
                                         "planner.speed_noise_deg_s"),
                                        ("planner: !RayShooting {value_speed_steps: 1}", "planner.value_speed_steps"),
                                        ("planner: !RayShooting {terminal_value: 3}", "terminal_value")])
def test_bad_policy_settings_name_the_field(text, word):
    with pytest.raises(ValueError, match=word):
        load_scenario(data=text)

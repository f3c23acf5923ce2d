"""The whole-system Drake diagram with the simulated table (issue: the Drake diagram)."""

import math
from pathlib import Path

import numpy as np
import pytest

from scancell.diagrams import table_firmware as TF
from scancell.diagrams.builder import build_diagram, prepare_scan
from scancell.diagrams.planner_system import DONE
from scancell.diagrams.scenario import Scenario, SimTable, load_scenario
from scancell.diagrams.simulate import check_trajectory, run_simulation

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / "scenarios").glob("*.yaml"))
TABLE_PORTS_IN = {TF.COMMAND, TF.TRIGGER}
TABLE_PORTS_OUT = {TF.POSITION_MEASURED, TF.VELOCITY_MEASURED, TF.POSITION_LATCHED, TF.MOVING}


def _port_names(system):
    ins = {system.get_input_port(i).get_name() for i in range(system.num_input_ports())}
    outs = {system.get_output_port(i).get_name() for i in range(system.num_output_ports())}
    return ins, outs


@pytest.fixture(scope="module")
def short_run():
    scenario = load_scenario(data="max_locations: 60")
    cell = build_diagram(scenario)
    result = run_simulation(cell, progress=False)
    return cell, result


def test_scenarios_folder_has_a_default_and_one_per_driver():
    names = {p.stem for p in SCENARIOS}
    assert "default" in names
    tags = {type(load_scenario(p).table).__name__ for p in SCENARIOS if p.stem in names}
    assert "SimTable" in tags


@pytest.mark.parametrize("file", [p for p in SCENARIOS if isinstance(load_scenario(p).table, SimTable)],
                         ids=lambda p: p.stem)
def test_every_sim_scenario_builds_and_runs_a_short_simulation(file):
    scenario = load_scenario(file)
    scenario.max_locations = 8
    cell = build_diagram(scenario)
    result = run_simulation(cell, progress=False)
    assert result.completed and result.ik_failures == 0
    assert len(result.plan_t) >= 7


def test_short_scan_tracks_the_plan_and_stays_clear(short_run):
    cell, result = short_run
    assert result.completed
    assert result.pauses == []
    assert result.firmware_errors == 0, "every command the planner sent was accepted"
    err = result.tracking_errors(cell.prepared.path.dt)
    assert len(err) >= 55
    # Documented bound: executed (measured) angle within 0.2 deg of the angle planned a step before.
    assert np.abs(err).max() < math.radians(0.2)
    chk = check_trajectory(cell, result)
    assert chk.ok, (chk.min_clearance, chk.joint_margin)
    # The table did turn (the plan needs it), and the arm followed the scan.
    assert abs(result.theta[-1] - result.theta[0]) > math.radians(30)
    assert np.ptp(result.q, axis=0).max() > math.radians(10)


def test_table_firmware_ports_are_the_documented_names(short_run):
    cell, _ = short_run
    ins, outs = _port_names(cell.table)
    assert TABLE_PORTS_IN <= ins and TABLE_PORTS_OUT <= outs
    assert {"planner.progress", "table.command"} <= _port_names(cell.planner)[1]
    assert {"arm.desired_state", "arm.feedforward"} <= _port_names(cell.arm)[1]
    assert {"probe.trigger", "arm.position_latched"} <= _port_names(cell.trigger)[1]


def test_latched_table_angle_is_the_angle_at_the_trigger(short_run):
    cell, result = short_run
    # Re-run briefly and compare the firmware's latch with the plant angle at the trigger instants.
    from pydrake.systems.analysis import Simulator

    from scancell.diagrams.builder import initialize

    sim = Simulator(cell.diagram)
    ctx = sim.get_mutable_context()
    initialize(cell, ctx)
    period = cell.trigger.period
    t_trig = 10 * period
    sim.AdvanceTo(t_trig)  # the state at t_trig, before the trigger's updates
    plant_ctx = cell.plant.GetMyContextFromRoot(ctx)
    theta_at = cell.plant.GetPositions(plant_ctx)[cell.table_q_index]
    sim.AdvanceTo(t_trig + 0.5 * 1e-3)  # the updates at t_trig have run
    latched = cell.table.GetOutputPort(TF.POSITION_LATCHED).Eval(cell.table.GetMyContextFromRoot(ctx))[0]
    counts_res = cell.table.controller.rad_per_count
    assert abs(latched - theta_at) <= counts_res + 1e-12
    q_latched = cell.trigger.GetOutputPort("arm.position_latched").Eval(cell.trigger.GetMyContextFromRoot(ctx))
    np.testing.assert_allclose(q_latched, cell.plant.GetPositions(plant_ctx)[cell.q_index], atol=1e-2)


BAD = [
    ("tabel: !SimTable {}", "tabel"),
    ("dt_s: fast", "fast"),
    ("table: !SerialTable {}", "table.url"),
    ("table: !NoSuchTable {}", "NoSuchTable"),
    ("workpiece: teapot", "teapot"),
    ("planner: {accel_max_deg_s2: -1}", "accel_max_deg_s2"),
    ("flags: RIGHTY SIDEWAYS", "SIDEWAYS"),
]


@pytest.mark.parametrize("text, word", BAD)
def test_bad_scenario_files_name_the_problem(tmp_path, text, word):
    f = tmp_path / "bad.yaml"
    f.write_text(text + "\n")
    with pytest.raises(ValueError, match=word) as err:
        load_scenario(f)
    assert str(f) in str(err.value)


def test_missing_scenario_file_and_unreachable_start():
    with pytest.raises(ValueError, match="no such scenario file"):
        load_scenario("/nonexistent/scenario.yaml")
    # A start angle where the first location is out of reach: refused before building.
    scenario = load_scenario(data="max_locations: 10")
    cmap = prepare_scan(scenario).cmap
    black = np.flatnonzero(cmap.black[:, 0])
    scenario.start_angle_deg = math.degrees(cmap.angles[black[len(black) // 2]])
    with pytest.raises(ValueError, match="black cell of location 0"):
        build_diagram(scenario)

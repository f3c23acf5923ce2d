"""The whole-system Drake diagram with the simulated table: named scenarios, the flat
builder, state in the Context (replay), bad scenarios."""

import dataclasses as dc
import math
from pathlib import Path

import numpy as np
import pytest

from scancell.diagrams import table_contract as TF
from scancell.diagrams.builder import build_diagram, prepare_scan
from scancell.diagrams.planner_system import DONE
from scancell.diagrams.scenario import (Scenario, SimTable, SinglePath, WholePart, load_scenario, scenario_names,
                                        scenario_to_yaml)
from scancell.diagrams.simulate import check_trajectory, run_simulation

SCENARIOS = scenario_names()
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


def test_scenario_file_has_a_default_and_one_per_driver():
    assert "Default" in SCENARIOS
    tags = {type(load_scenario(scenario_name=n).table).__name__ for n in SCENARIOS}
    assert tags == {"SimTable", "SerialTable", "LcmTable"}
    # Default states only its scan plan (the whole part); the rest is the schema's defaults.
    default = load_scenario(scenario_name="Default")
    assert default.whole_part and not Scenario().whole_part
    assert scenario_to_yaml(dc.replace(default, scan_plan=SinglePath())) == scenario_to_yaml(Scenario())


@pytest.mark.parametrize("name", [n for n in SCENARIOS if isinstance(load_scenario(scenario_name=n).table, SimTable)])
def test_every_sim_scenario_builds_and_runs_a_short_simulation(name):
    scenario = load_scenario(scenario_name=name, scenario_text="{max_locations: 8, map_angles: 120}")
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


def test_python_systems_report_no_witness_functions_and_are_cheap_to_ask(short_run):
    """Every Python system of the scan diagram derives from CellLeafSystem (whose
    witness query pybind11 answers from its cache: diagrams/leaf_system.py); asking
    each and the whole diagram gives no witness functions (the C++ default runs: the
    marker attribute is never called), and the diagram simulated (short_run)."""
    from pydrake.systems.framework import LeafSystem

    from scancell.diagrams.leaf_system import CellLeafSystem

    from pydrake.systems.framework import Diagram

    cell, result = short_run
    ctx = result.context

    def leaves(diagram):
        for s in diagram.GetSystems():
            yield from leaves(s) if isinstance(s, Diagram) else (s,)

    python = [s for s in leaves(cell.diagram) if isinstance(s, LeafSystem) and type(s).__module__.startswith("scancell")]
    assert {type(s).__name__ for s in python} >= {"TableFirmwareSystem", "RayShootingPlannerSystem", "ArmFollower",
                                                  "ArmLatch"}
    for s in python:
        assert isinstance(s, CellLeafSystem), type(s).__name__
        assert s.GetWitnessFunctions(s.GetMyContextFromRoot(ctx)) == []
    assert cell.diagram.GetWitnessFunctions(ctx) == []
    assert result.completed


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
    ("limits: {accel_max_deg_s2: -1}", "limits.accel_max_deg_s2"),
    # Above what the table accepts (it would answer E3 mid-scan).
    ("limits: {omega_max_deg_s: 120}", "limits.omega_max_deg_s"),
    ("limits: {accel_max_deg_s2: 1000}", "limits.accel_max_deg_s2"),
    ("map_angles: 1000000", "map_angles"),
    ("table: !SimTable {loop_hz: 1.0e7}", "table.loop_hz"),
    ("table: !SimTable {firmware: z80}", "table.firmware"),
    ("plant_config: {time_step: 0}", "plant_config.time_step"),
    ("layout: {table_xy_mm: [450]}", "layout.table_xy_mm"),
    ("table: !LcmTable {lcm_bus: nowhere}", "table.lcm_bus"),
    ("standoff_mm: abc", "standoff_mm"),
    ("max_locations: -3", "max_locations"),
    ("dt_s: 0.2\ndt_s: 0.3", "line 2: duplicate key 'dt_s'"),
    ("table:\n\tloop_hz: 5", "line 2, column 1: YAML syntax error"),
    ("flags: RIGHTY SIDEWAYS", "SIDEWAYS"),
    ("scan_plan: !WholePart {step_mm: 0.1}", "scan_plan.step_mm"),
    ("scan_plan: !WholePart {adaptive_rounds: -2}", "scan_plan.adaptive_rounds"),
    ("scan_plan: !WholePart {}\npattern: planar", "pattern: 'planar' names one path"),
    ("scan_plan: !Everything {}", "Everything"),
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


TEXT_BAD = [
    ("{max_locationz: 40}", "max_locationz"),  # unknown key
    ("{max_locations: forty}", "max_locations: expected a whole number"),  # wrong type
    ("{max_locations: -478}", "max_locations"),  # negative count
    ("{duration_s: -1}", "duration_s"),
    ("{planner: !RayShooting {n_rays: abc}}", "planner.n_rays"),
]


@pytest.mark.parametrize("text, word", TEXT_BAD)
def test_bad_scenario_text_fails_before_anything_runs_naming_the_field(text, word):
    with pytest.raises(ValueError, match=word) as err:
        load_scenario(scenario_name="Default", scenario_text=text)
    assert "--scenario-text" in str(err.value)


def test_scenario_text_merges_on_top_of_a_named_scenario():
    s = load_scenario(scenario_name="SerialTable", scenario_text="{table: !SerialTable {url: /dev/pts/9}}")
    assert s.table.url == "/dev/pts/9" and s.table.poll_hz == 50  # the rest of the named scenario stays
    s = load_scenario(scenario_name="Sphere", scenario_text='{"max_locations": 40}')  # JSON works too
    assert s.workpiece == "sphere" and s.max_locations == 40
    with pytest.raises(ValueError, match="no scenario named 'Nope'"):
        load_scenario(scenario_name="Nope")


def test_layout_reaches_the_plant_and_the_plan():
    scenario = load_scenario(scenario_name="Default",
                             scenario_text="{max_locations: 6, map_angles: 90, layout: {table_xy_mm: [470, 20]}}")
    cell = build_diagram(scenario)
    ctx = cell.plant.CreateDefaultContext()
    X_WT = cell.plant.GetFrameByName("table_top").CalcPoseInWorld(ctx)
    np.testing.assert_allclose(X_WT.translation(), [0.47, 0.02, 0.10], atol=1e-12)
    assert cell.prepared.cmap.meta["layout"]["table_xy"] == [0.47, 0.02]


def test_part_setup_reaches_the_plant_and_places_the_path():
    from scancell.diagrams.builder import scan_path_of
    from scancell.planning import kinematics as K

    text = "{max_locations: 6, map_angles: 90, layout: {part_xy_mm: [20, -10], part_yaw_deg: 30}}"
    scenario = load_scenario(scenario_name="Default", scenario_text=text)
    X_TO = K.X_TO(scenario.cell_layout)
    np.testing.assert_allclose(X_TO[:3, 3], [0.02, -0.01, 0.0], atol=1e-15)
    centred = scan_path_of(load_scenario(scenario_name="Default", scenario_text="{max_locations: 6}"))
    np.testing.assert_allclose(scan_path_of(scenario).X_TP, X_TO @ centred.X_TP, atol=1e-15)
    cell = build_diagram(scenario)
    ctx = cell.plant.CreateDefaultContext()
    X_TWp = cell.plant.GetFrameByName("table_top").CalcPose(ctx, cell.plant.GetFrameByName("workpiece"))
    np.testing.assert_allclose(X_TWp.inverse().GetAsMatrix4(), X_TO, atol=1e-12)
    with pytest.raises(ValueError, match="layout"):
        load_scenario(scenario_name="Default", scenario_text="{layout: {part_xy_mm: [400, 0]}}")  # off the table


def test_the_default_scenario_scans_the_whole_part_and_others_keep_one_path():
    """Default: the cylinder's passes joined by transfers, mapped as one, the pass of
    each location known to the diagram; Helix, Sphere, MoldAdaptive: one path."""
    from scancell.diagrams.builder import scan_path_of
    from scancell.scanning.passes import join, propose_passes

    default = load_scenario(scenario_name="Default", scenario_text="{max_locations: 70, map_angles: 90}")
    assert default.scan_plan == WholePart(step_mm=6.0, adaptive_rounds=0)
    prepared = prepare_scan(default)
    path, labels = join(propose_passes("cylinder", standoff=0.150, dt=0.2, step=0.006))
    np.testing.assert_allclose(prepared.path.X_TP, path.X_TP[:70], atol=1e-15)
    np.testing.assert_array_equal(prepared.labels, labels[:70])
    assert prepared.pass_names == ["side, low band", "side, helix", "top, raster"]
    # The first 70 locations: the low band (63), then the transfer to the helix.
    assert (prepared.labels[:63] == 0).all() and (prepared.labels[63:70] == -1).all()
    assert prepared.cmap.n_locations == 70 and prepared.cmap.n_angles == 90
    for name, workpiece in (("Helix", "cylinder"), ("Sphere", "sphere"), ("MoldAdaptive", "mold")):
        one = load_scenario(scenario_name=name, scenario_text="{max_locations: 8}")
        assert not one.whole_part and one.workpiece == workpiece
        assert len(scan_path_of(one)) == 8
    # A step of the scan plan reaches the path: 12 mm apart, about half the locations.
    wide = load_scenario(scenario_name="Default", scenario_text="{scan_plan: !WholePart {step_mm: 12}}")
    assert abs(len(scan_path_of(wide)) / len(path) - 0.5) < 0.15


def test_replaying_a_cloned_context_gives_identical_planner_decisions():
    """State lives in the Context: a clone taken mid-run, replayed, makes exactly the
    decisions (and pauses) the original makes from that point."""
    from pydrake.systems.analysis import Simulator

    from scancell.diagrams.builder import initialize

    scenario = load_scenario(scenario_name="Default", scenario_text="{max_locations: 30, map_angles: 120}")
    cell = build_diagram(scenario)
    sim = Simulator(cell.diagram)
    ctx = sim.get_mutable_context()
    initialize(cell, ctx)
    sim.AdvanceTo(1.5)
    clone = ctx.Clone()
    sim.AdvanceTo(4.0)
    planner_ctx = cell.planner.GetMyContextFromRoot(ctx)
    first, first_arm = cell.planner.memory(planner_ctx), cell.arm.GetOutputPort("arm.desired_state").Eval(
        cell.arm.GetMyContextFromRoot(ctx)).copy()
    sim2 = Simulator(cell.diagram, clone)
    sim2.AdvanceTo(4.0)
    second = cell.planner.memory(cell.planner.GetMyContextFromRoot(clone))
    assert len(first.steps) >= 15
    assert first.steps == second.steps and first.pauses == second.pauses
    np.testing.assert_array_equal(
        first_arm, cell.arm.GetOutputPort("arm.desired_state").Eval(cell.arm.GetMyContextFromRoot(clone)))


def test_trigger_count_in_cpp_equals_the_formula_at_every_tick():
    """``probe.trigger`` (a SymbolicVectorSystem of time, evaluated in C++) gives
    ``count_at`` (the same formula in Python) at every 1 ms tick of 200 s, trigger
    instants included, for the default rate and an odd one."""
    from scancell.diagrams.probe_trigger import ProbeTrigger

    for rate in (25.0, 33.0):
        trig = ProbeTrigger(rate, list(range(6)), 12, np.zeros(6))
        ctx = trig.CreateDefaultContext()
        port = trig.GetOutputPort("probe.trigger")
        counts = []
        for m in range(200_000):
            ctx.SetTime(m * 1e-3)
            counts.append(port.Eval(ctx)[0])
        expected = [trig.count_at(m * 1e-3) for m in range(200_000)]
        assert counts == expected
        assert expected[-1] == math.floor(199.999 * rate + 1e-9) and len(set(expected)) > 4000

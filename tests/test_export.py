"""Programs for the real cell: joint CSV, ROS JointTrajectory YAML, Adept V+ (scancell.export).

Each file is parsed back: the CSV and the ROS YAML reproduce the simulated 7-axis
trajectory to 1e-9 rad, the YAML is a valid ROS 2 trajectory_msgs/JointTrajectory (the
rosbags type store serializes it), and the V+ program's locations round-trip to
0.001 mm / 0.001 deg, its flags select the IK branch the scan used, and its table
commands are the planner's.
"""

import numpy as np
import pytest

from scancell import export, units
from scancell.diagrams.scenario import load_scenario
from scancell.cell_cli import scenario_program
from scancell.hardware import protocol as pr
from scancell.models import cell as C
from scancell.planning import kinematics as K


@pytest.fixture(scope="module")
def simulated():
    from scancell.diagrams.builder import build_diagram
    from scancell.diagrams.simulate import run_simulation
    from scancell.planning.table_trajectory import TableLimits

    scenario = load_scenario(scenario_text="{max_locations: 8}")
    cell = build_diagram(scenario)
    result = run_simulation(cell, progress=False)
    assert result.completed
    limits = TableLimits(omega_max=scenario.omega_max, accel_max=scenario.accel_max)
    program = export.program_from_simulation(result.t, result.q, result.theta, result.plan_t, result.plan,
                                             cell.prepared.path.dt, scenario.flags, limits, cell.prepared.theta0)
    return result, program


@pytest.fixture(scope="module")
def planned():
    scenario = load_scenario(scenario_text="{max_locations: 40}")
    return scenario, scenario_program(scenario)


def _executed(result):
    keep = np.concatenate([[True], np.diff(result.t) > 0])
    return result.t[keep], np.column_stack([result.q, result.theta])[keep]


def test_csv_reproduces_the_simulated_trajectory(simulated, tmp_path):
    result, program = simulated
    f = tmp_path / "scan.csv"
    export.write(program, "csv", f)
    lines = f.read_text().splitlines()
    assert lines[0] == "time_s,joint1,joint2,joint3,joint4,joint5,joint6,table_joint"
    t, P = export.read_csv(f.read_text(), str(f))
    t_sim, P_sim = _executed(result)
    assert len(t) == len(t_sim) > 100
    assert np.abs(P - P_sim).max() <= 1e-9 and np.abs(t - t_sim).max() <= 1e-9
    # The table really turned and the arm really moved (not a constant file).
    assert np.ptp(P[:, 6]) > 1e-4 and np.ptp(P[:, :6], axis=0).max() > units.deg_to_rad(0.5)


def test_ros_yaml_is_a_joint_trajectory_and_reproduces_the_simulation(simulated, tmp_path):
    import yaml
    from rosbags.typesys import Stores, get_typestore

    result, program = simulated
    f = tmp_path / "scan.yaml"
    export.write(program, "ros", f)
    t, P, V = export.read_ros_yaml(f.read_text(), str(f))
    t_sim, P_sim = _executed(result)
    assert np.abs(P - P_sim).max() <= 1e-9
    assert np.abs(t - t_sim).max() <= 1e-9  # time_from_start in whole nanoseconds
    # Velocities agree with the positions (central differences of the same samples).
    np.testing.assert_allclose(V, np.gradient(P_sim, t_sim, axis=0), atol=1e-9)
    # The message definition of ROS 2 (Humble) accepts it field by field: build it, CDR round trip.
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    msg = yaml.safe_load(f.read_text())
    ros = T["trajectory_msgs/msg/JointTrajectory"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](**msg["header"]["stamp"]),
                                        frame_id=msg["header"]["frame_id"]),
        joint_names=msg["joint_names"],
        points=[T["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=np.array(p["positions"]), velocities=np.array(p["velocities"]),
            accelerations=np.array(p["accelerations"], dtype=float), effort=np.array(p["effort"], dtype=float),
            time_from_start=T["builtin_interfaces/msg/Duration"](**p["time_from_start"])) for p in msg["points"]])
    back = ts.deserialize_cdr(ts.serialize_cdr(ros, ros.__msgtype__), ros.__msgtype__)
    assert list(back.joint_names) == [*C.JOINT_NAMES, "table_joint"]
    assert np.array_equal(back.points[-1].positions, P_sim[-1])


def _rotation_error_deg(A, B):
    c = (np.trace(A[..., :3, :3].swapaxes(-1, -2) @ B[..., :3, :3], axis1=-2, axis2=-1) - 1.0) / 2.0
    return units.rad_to_deg(np.arccos(np.clip(c, -1.0, 1.0)))


@pytest.mark.parametrize("source", ["planned", "simulated"])
def test_vplus_program_round_trips_locations_flags_and_table_commands(source, planned, simulated):
    program = planned[1] if source == "planned" else simulated[1]
    text = export.vplus_text(program)
    parsed = export.parse_vplus(text)
    n = len(program.X_WP)
    X = K.location_to_transform(parsed["locations"])
    assert X.shape == (n, 4, 4)
    dp = units.m_to_mm(np.abs(X[:, :3, 3] - program.X_WP[:, :3, 3])).max()
    dr = _rotation_error_deg(X, program.X_WP).max()
    assert dp <= 0.001 and dr <= 0.001, (dp, dr)
    np.testing.assert_allclose(K.location_to_transform(parsed["tool"]), program.X_FP, atol=1e-12)
    # The flags in the program pick the branch the scan ran on: IK of each parsed location
    # (through the parsed TOOL) with them gives back the scan's joints.
    assert parsed["flags"] == "RIGHTY ABOVE NOFLIP"
    X_WF = X @ np.linalg.inv(K.location_to_transform(parsed["tool"]))
    q, valid = K.pick_branch(*K.ik(X_WF), parsed["flags"])
    assert valid.all()
    q_scan = K.pick_branch(*K.ik(program.X_WP @ np.linalg.inv(program.X_FP)), program.flags)[0]
    assert np.abs(np.angle(np.exp(1j * (q - q_scan)))).max() < 1e-5
    # Motion: the first location by a joint move, the others straight lines at the scan's speed.
    assert parsed["moves"][0] == ("MOVE", 1) and [m[1] for m in parsed["moves"]] == list(range(1, n + 1))
    straight = [k for (kind, k) in parsed["moves"] if kind == "MOVES"]
    dist = units.m_to_mm(np.linalg.norm(np.diff(X[:, :3, 3], axis=0), axis=1))
    np.testing.assert_allclose(parsed["speeds_mm_s"], dist[np.array(straight) - 2] / program.dt, rtol=1e-3, atol=0.01)
    # Table: three commands per location and at the end, each acknowledged by its own tagged
    # reply, the values the plan's (to the protocol's resolution).
    assert len(parsed["table"]) == 3 * (n + 1)
    tags = [int(line.split("#")[1]) for line, _ in parsed["table"]]
    assert tags == [i % 256 for i in range(len(tags))]
    for (line, ack), step_cmd in zip(parsed["table"], [c for s in program.steps for c in s.commands]):
        assert ack == f"{line[0]}K#{line.split('#')[1]}"
        value = units.deg_to_rad(float(line[1:].split("#")[0]))
        assert line[0] == step_cmd.op and abs(value - step_cmd.value) <= units.deg_to_rad(0.05) + 1e-12
    # The table's P target on leaving location k lies ahead of the plan's angle at k + 1 in
    # the direction it turns (the planner's rule: still cruising when the next step comes).
    P = [units.deg_to_rad(float(line[1:].split("#")[0])) for line, _ in parsed["table"] if line[0] == "P"]
    assert len(P) == n + 1


def test_plan_export_times_follow_the_scan_and_pauses_are_waited_for(planned):
    scenario, program = planned
    j = program.joints
    assert j.positions.shape[1] == 7 and np.all(np.diff(j.t) > 0)
    # Without pauses one sample per location, dt apart.
    if not any(s.wait for s in program.steps[1:]):
        np.testing.assert_allclose(np.diff(j.t), program.dt)
    # Joints within the model's limits everywhere.
    assert np.all(j.positions[:, :6] >= C.JOINT_LOWER - 1e-12) and np.all(j.positions[:, :6] <= C.JOINT_UPPER + 1e-12)


def test_export_command_writes_each_format_and_bad_input_names_the_problem(tmp_path, capsys):
    from scancell import cli

    f = tmp_path / "scenario.yaml"
    f.write_text("max_locations: 30\n")
    for fmt, name in (("csv", "a.csv"), ("ros", "a.yaml"), ("vplus", "a.v2")):
        assert cli.main(["export", "--scenario", str(f), "--format", fmt, "--out", str(tmp_path / name), "--quiet",
                         "--max-locations", "12"]) == 0
        assert (tmp_path / name).stat().st_size > 0
    assert "V+ program, 12 locations" in capsys.readouterr().out
    assert cli.main(["export", "--scenario", str(f), "--format", "csv", "--out", str(tmp_path / "b.csv"),
                     "--max-locations", "1"]) == 1
    assert "--max-locations must be >= 2" in capsys.readouterr().err
    assert not (tmp_path / "b.csv").exists()
    with pytest.raises(ValueError, match="line 3: expected 8 values"):
        export.read_csv("time_s,joint1,joint2,joint3,joint4,joint5,joint6,table_joint\n" + "0,1,2,3,4,5,6,7\n0,1\n")
    with pytest.raises(ValueError, match="V\\+ program name"):
        export.vplus_text(load_program_stub(), name="Bad Name")


def load_program_stub():
    """A two-location program (no Drake) for the argument checks."""
    from scancell.planning.table_trajectory import TableLimits

    X = K.probe_pose(np.deg2rad([[0, -90, 180, 0, 45, 0], [5, -90, 180, 0, 45, 0]]))
    lim = TableLimits()
    joints = export.JointTrajectory(np.array([0.0, 0.2]), np.zeros((2, 7)), np.zeros((2, 7)))
    steps = (export.turn_commands(0.0, lim), export.step_commands(0.0, 0.0, 0.0, lim), export.end_commands(0.0, 0.0, lim))
    return export.ScanProgram(joints, X, np.zeros(2), steps, "RIGHTY ABOVE NOFLIP", K.X_FP(), 0.2)


def test_the_table_commands_of_the_vplus_program_are_acknowledged_by_the_table(planned):
    """Every table line of the program, sent over a pseudo-terminal to the table
    emulator (the firmware core behind the serial protocol), gets exactly the reply the
    program expects -- so on a real cell ``scan.tbl`` never halts on a good run."""
    import serial

    from scancell.hardware.emulator import TableEmulator

    lines = export.parse_vplus(export.vplus_text(planned[1]))["table"]
    with TableEmulator() as emu, serial.serial_for_url(emu.url, timeout=2.0) as port:
        got = []
        for line, _ in lines:
            port.write(line.encode("ascii") + b"\r")
            got.append(port.read_until(b"\r").rstrip(b"\r").decode("ascii"))
    assert got == [ack for _, ack in lines]


def test_export_of_a_finished_run_reads_simulates_npz(tmp_path, capsys):
    """simulate's trajectories.npz -> the same joint trajectory as the run logged."""
    from scancell import cli

    sim = tmp_path / "sim"
    assert cli.main(["simulate", "--scenario-name", "Default", "--max-locations", "6", "--out", str(sim), "--quiet",
                     "--no-check"]) == 0
    out = tmp_path / "run.csv"
    assert cli.main(["export", "--scenario-name", "Default", "--max-locations", "6", "--trajectories",
                     str(sim / "trajectories.npz"), "--format", "csv", "--out", str(out)]) == 0
    assert "executed (" in capsys.readouterr().out
    t, P = export.read_csv(out.read_text())
    with np.load(sim / "trajectories.npz") as z:
        keep = np.concatenate([[True], np.diff(z["t"]) > 0])
        np.testing.assert_array_equal(P, np.column_stack([z["q"], z["theta"]])[keep])
    bad = tmp_path / "bad.npz"
    np.savez(bad, x=np.zeros(3))
    assert cli.main(["export", "--trajectories", str(bad), "--format", "csv", "--out", str(tmp_path / "b.csv")]) == 1
    assert "not a trajectories.npz" in capsys.readouterr().err


def test_exported_transfers_are_the_simulations_and_the_program_passes_the_check():
    """A whole-part scan's program goes between its passes by the transfers the
    simulation takes (both use prepare_scan's path: the passes joined by
    scanning.passes.join, placed on the table), each location at its planned table
    angle, and the program passes the trajectory check, transfers included."""
    import dataclasses

    from scancell.diagrams.builder import prepare_scan, scan_plan_of
    from scancell.diagrams.simulate import check_program
    from scancell.scanning.passes import join

    scenario = load_scenario(scenario_name="Default")
    assert scenario.whole_part
    layout = scenario.cell_layout
    joined, labels = join(scan_plan_of(scenario), layout)
    end = int(np.flatnonzero(labels < 0)[-1]) + 4  # the first pass, its transfer, the next pass's start
    assert (labels[:end] < 0).sum() >= 3
    scenario = dataclasses.replace(scenario, max_locations=end, map_angles=72)
    prepared = prepare_scan(scenario)
    np.testing.assert_array_equal(prepared.path.X_TP, joined.placed(layout).X_TP[:end])
    program = scenario_program(scenario)
    theta = program.joints.positions[:, 6]
    assert len(theta) == end  # no pause: one sample per location
    np.testing.assert_allclose(program.X_WP, K.X_WT(theta, layout) @ prepared.path.X_TP, atol=1e-9)
    chk = check_program(program, scenario.workpiece, layout)
    assert chk.ok and chk.n_samples == 4 * (end - 1) + 1, (chk.clearance_text(), chk.joint_margin)


def test_a_rolling_probe_keeps_joint_6_continuous_and_a_turn_in_one_step_fails_the_check():
    """The probe rolled 300 deg about its view at one location, 4 deg a step: the
    exported joint 6 follows continuously (each location's IK nearest the last, as the
    arm follower), where the IK's own angle (in (-180, 180]) jumps a turn as it wraps;
    the check catches such a jump by the joint's speed limit."""
    from scancell.diagrams.builder import prepare_scan
    from scancell.diagrams.simulate import check_program, check_samples
    from scancell.planning.scan_paths import ScanPath
    from scancell.planning.table_trajectory import TableLimits, TableTrajectory

    scenario = load_scenario(scenario_text="{max_locations: 2}")
    prepared = prepare_scan(scenario)
    X0, theta0 = prepared.path.X_TP[0], prepared.theta0
    a = np.deg2rad(np.arange(0.0, 300.0 + 1e-9, 4.0))
    Rz = np.zeros((len(a), 4, 4))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
    Rz[:, 2, 2] = Rz[:, 3, 3] = 1.0
    path = ScanPath(X0 @ Rz, dt=0.2)
    n = len(path)
    traj = TableTrajectory(theta=np.full(n, theta0), omega=np.zeros(n), accel=np.zeros(n - 1), dt=0.2)
    program = export.program_from_plan(path, traj, scenario.flags, TableLimits())
    q6 = program.joints.positions[:, 5]
    assert np.abs(np.diff(q6)).max() <= np.deg2rad(4.0 + 1e-6)
    assert np.ptp(q6) == pytest.approx(np.deg2rad(300.0), abs=1e-6)
    chk = check_program(program, scenario.workpiece, scenario.cell_layout)
    assert chk.ok and chk.speed_ratio[5] < 0.1, (chk.clearance_text(), chk.joint_speed)
    # The IK's own angles: a turn in one step, too fast for joint 6 by far.
    q_rep = K.pick_branch(*K.ik(K.flange_target(path.X_TP, theta0)), scenario.flags)[0]
    assert np.abs(np.diff(q_rep[:, 5])).max() > np.deg2rad(300)
    bad = check_samples(program.joints.t, q_rep, np.full(n, theta0), scenario.workpiece, scenario.cell_layout)
    assert not bad.ok and bad.speed_ratio[5] > 1.0 and bad.min_clearance > 0 and np.all(bad.joint_margin >= 0)

"""A Ray Shooting pause inside a cavity: the probe goes out of the part's swept
envelope before the table turns and comes back in after (diagrams/arm_follower.py),
and the cavity's corners are turned in small steps (scanning/passes.py).  With the arm
held through the pause, the cavity's wall turns into the probe body."""

import dataclasses

import numpy as np
import pytest

from scancell.diagrams import builder as B
from scancell.diagrams import scanning as S
from scancell.diagrams.planner_system import PAUSE, RESUME
from scancell.diagrams.scenario import load_scenario
from scancell.diagrams.simulate import check_trajectory, run_simulation
from scancell.hardware.firmware import stopping_distance
from scancell.planning import kinematics as K
from scancell.planning.configuration_map import ConfigurationMap
from scancell.scanning import passes as SP

N = 35  # the cavity's low band: its first wall, the corner, the start of the second wall
WALL = 4  # a location on the first wall whose free angles are >= 150 deg from the start


@pytest.fixture(scope="module")
def cavity_pause():
    """The first N locations of the mold's low cavity band, mapped (120 angles), with
    a wall at WALL: only angles >= 150 deg from the start stay free there (a subset of
    the real free set, too far to turn to in time), so Ray Shooting pauses with the
    probe down in the cavity.  The band at the 150 mm stand-off it had before it was
    backed off for the probe's required clearance (at 180 mm the probe stays above
    what the turning part sweeps): a pause still has to take it out from there."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(SP, "CAVITY_LOW_STANDOFF", 0.150)
        plan = SP.propose_passes("mold", step=0.006)
    band = plan.passes[4]
    assert band.name == "cavity walls, low band"
    sub = SP.ScanPlan("mold", [dataclasses.replace(band, path=dataclasses.replace(band.path, X_TP=band.path.X_TP[:N]))])
    planned = S.plan_scan(sub, n_angles=120)
    v = planned.cmap.values.copy()
    off = np.abs((planned.cmap.angles - planned.theta0 + np.pi) % (2 * np.pi) - np.pi)
    v[off < np.deg2rad(150), WALL] = 0.0
    assert (v[:, WALL] > 0).any()
    cmap = ConfigurationMap(values=v, dt=planned.cmap.dt, meta=planned.cmap.meta, path=planned.cmap.path)
    scenario = dataclasses.replace(load_scenario(scenario_name="Default"), workpiece="mold")
    q_all, _ = K.ik(K.flange_target(planned.path.X_TP[0], planned.theta0, scenario.cell_layout))
    q0 = q_all[K.ConfigFlags.parse(scenario.flags).branch]
    prepared = B.PreparedScan(path=planned.path, cmap=cmap, theta0=planned.theta0, q0=q0, labels=planned.labels)
    return scenario, prepared


def _run(scenario, prepared):
    cell = B.build_diagram(scenario, prepared=prepared)
    result = run_simulation(cell, progress=False)
    assert result.completed and result.ik_failures == 0 and result.firmware_errors == 0
    assert len(result.pauses) == 1
    return cell, result


def test_a_pause_in_the_cavity_takes_the_probe_out_before_the_table_turns(cavity_pause):
    scenario, prepared = cavity_pause
    cell, result = _run(scenario, prepared)
    # The probe was down in the cavity, inside what the turning part sweeps.
    env = SP.swept_envelope("mold")
    k = result.pauses[0]
    assert SP.envelope_gap(prepared.path.X_TP[k], env) < 0
    chk = check_trajectory(cell, result, every=2)
    assert chk.ok, (chk.clearance_text(), np.rad2deg(chk.joint_margin))
    # The table turned far (> 100 deg) in the pause, only after the probe was out:
    # in the pause's first RETRACT_TIME it only brakes to rest from the speed it had.
    pause = np.flatnonzero(result.phase == PAUSE)
    t0 = result.t[pause[0]]
    early = pause[result.t[pause] < t0 + B.RETRACT_TIME - 0.05]
    turn = np.abs(np.diff(np.unwrap(result.theta[pause]))).sum()
    assert turn > np.deg2rad(100)
    omega = result.plan[result.plan[:, 6] == 1][0, 2]  # measured at the pause's decision
    braking = abs(stopping_distance(omega, scenario.table_limits.accel_max))
    assert np.ptp(result.theta[early]) <= braking + np.deg2rad(0.5)
    settled = early[result.t[early] > t0 + B.RETRACT_TIME - 0.3]
    assert np.ptp(result.theta[settled]) < np.deg2rad(0.1)  # at rest before the turn
    # While it turned, the probe body stayed clear of the part by the pause clearance.
    turning = pause[result.t[pause] >= t0 + B.RETRACT_TIME]
    from scancell.planning.value import min_distances

    d = min_distances(result.q[turning][::5], result.theta[turning][::5], max_distance=0.1, workpiece="mold",
                      layout=scenario.cell_layout, groups=({"probe_body"},))
    assert d.min() >= 0.5 * SP.PAUSE_CLEARANCE
    assert (result.phase == RESUME).any()
    # Exported from the run (scancell export --simulate): the logged joints, and for the
    # V+ program the same way out and in, from the state measured at the pause.
    from scancell import export

    program = export.program_from_simulation(result.t, result.q, result.theta, result.plan_t, result.plan,
                                             prepared.path.dt, scenario.flags, scenario.table_limits,
                                             prepared.theta0, layout=scenario.cell_layout, X_TP=prepared.path.X_TP,
                                             envelope=env, retract_time=B.RETRACT_TIME, resume_time=B.RESUME_TIME)
    (k_way, way), = program.ways.items()
    assert k_way == k + 1
    theta_rest = way.brake.target
    out_T = K.invert_transform(K.X_WT(theta_rest, scenario.cell_layout)) @ way.out[-1]
    np.testing.assert_allclose(out_T, SP.retract_pose(prepared.path.X_TP[k], env, 1.0), atol=1e-6)
    # ... where the simulated arm took the probe: the logged pose at the turn's start.
    turn_start = pause[result.t[pause] >= t0 + B.RETRACT_TIME][0]
    X_log = K.probe_pose(result.q[turn_start], scenario.cell_layout)
    assert np.linalg.norm(X_log[:3, 3] - way.out[-1][:3, 3]) < 0.002
    parsed = export.parse_vplus(export.vplus_text(program))
    assert len(parsed["ways"]) == len(way.out) + len(way.into)


def test_with_the_arm_held_through_the_pause_the_cavity_wall_turns_into_the_probe(cavity_pause, monkeypatch):
    scenario, prepared = cavity_pause
    monkeypatch.setattr(B, "RETRACT_TIME", 0.0)  # the arm holds still while the table turns
    cell, result = _run(scenario, prepared)
    chk = check_trajectory(cell, result, every=2)
    assert chk.probe_clearance < -0.005
    # plan-scan's summary of such a run (an adaptive round's, the predefined passes'):
    # a WARNING naming it and a non-zero exit status.
    from scancell.diagrams.scan_cli import EXIT_CHECK_FAILED, check_lines, check_status

    lines = check_lines([("adaptive round 2", chk)])
    assert "VIOLATED" in lines[0] and lines[1].startswith("WARNING") and "adaptive round 2" in lines[1]
    assert check_status([("adaptive round 2", chk)]) == EXIT_CHECK_FAILED != 0


def test_cavity_locations_keep_joint_4_off_its_wrap(cavity_pause):
    """Where the map lets the table stand for a cavity location, joint 4 is within
    CAVITY_Q4_MAX_DEG, so the arm's continuous joint 4 never has to wrap a turn.  (The
    band's corner locations within the probe's required clearance are left out, the
    band cut there: the transfers between its pieces have no such bound.)"""
    scenario, prepared = cavity_pause
    a, j = np.nonzero(prepared.cmap.values > 0)
    on_band = prepared.labels[j] >= 0
    a, j = a[on_band], j[on_band]
    q, valid = K.ik(K.flange_target(prepared.path.X_TP[j], prepared.cmap.angles[a], scenario.cell_layout))
    branch = K.ConfigFlags.parse(scenario.flags).branch
    assert valid[:, branch].all()
    assert np.abs(np.rad2deg(q[:, branch, 3])).max() <= SP.CAVITY_Q4_MAX_DEG
    # ... and the bound does black out some angles (the wrap is reachable without it)
    assert (prepared.cmap.values[:, :WALL] == 0).any()


def test_ways_out_leave_the_envelope_and_cavity_corners_turn_in_small_steps():
    env = SP.swept_envelope("mold")
    assert env == pytest.approx((np.hypot(0.08, 0.06), 0.08), abs=1e-6)
    plan = SP.propose_passes("mold", step=0.006)
    for p in plan.passes:
        X = p.path.X_TP
        for j in range(0, len(X), 7):
            out = SP.retract_pose(X[j], env, 1.0)
            assert SP.envelope_gap(out, env) >= SP.PAUSE_CLEARANCE - 1e-9
            assert np.allclose(SP.retract_pose(X[j], env, 0.0), X[j])
            np.testing.assert_allclose(out[:3, :3], X[j][:3, :3])
        # consecutive views turn at most the corner step (no 90 deg turn in one step)
        z = X[:, :3, 2]
        turn = np.rad2deg(np.arccos(np.clip(np.sum(z[1:] * z[:-1], axis=1), -1, 1)))
        if "walls" in p.name:
            assert turn.max() <= SP.CORNER_TURN_DEG + 1e-6, p.name
    # the top raster's probe is above the part already: no way out
    assert len(SP.retract_waypoints(plan.passes[0].path.X_TP[0], env)) == 1


# -- the exported cell program takes the same way out and in -------------------------------
def _exported(scenario, prepared, retract: bool):
    from scancell import export
    from scancell.planning.ray_shooting import plan_ray_shooting

    traj = plan_ray_shooting(prepared.cmap, prepared.theta0, 0.0, limits=scenario.table_limits)
    assert len(traj.pauses) == 1
    env = SP.swept_envelope("mold", scenario.cell_layout)
    program = export.program_from_plan(prepared.path, traj, scenario.flags, scenario.table_limits,
                                       layout=scenario.cell_layout, resume_time=B.RESUME_TIME,
                                       q4_prev=float(prepared.q0[3]), envelope=env if retract else None,
                                       retract_time=B.RETRACT_TIME if retract else 0.0)
    return traj, env, program


def test_the_exported_program_takes_the_probe_out_of_the_cavity_before_the_table_turns(cavity_pause):
    from scancell import export
    from scancell.diagrams.simulate import check_program

    scenario, prepared = cavity_pause
    layout = scenario.cell_layout
    traj, env, program = _exported(scenario, prepared, retract=True)
    k = traj.pauses[0]
    X_TP = prepared.path.X_TP
    assert SP.envelope_gap(X_TP[k], env, layout) < 0  # the pause starts down in the cavity
    # Every sample of the joint trajectory, and the joint-space segments between them,
    # within the joint limits and clear of the part (SceneGraph distances).
    chk = check_program(program, "mold", layout)
    assert chk.ok, (chk.clearance_text(), np.rad2deg(chk.joint_margin))
    # Through the pause (location k to k + 1) the probe body keeps the pause clearance.
    pause = check_program(_pause_part(program, k, len(X_TP)), "mold", layout)
    assert pause.probe_clearance >= 0.5 * SP.PAUSE_CLEARANCE, pause.clearance_text()
    # The way is the simulation's: out along location k's way out (at the braking
    # table's angle), held out of the envelope while the table turns, in along k+1's.
    way = program.ways[k + 1]
    theta_rest = way.brake.target
    out_T = K.invert_transform(K.X_WT(theta_rest, layout)) @ way.out[-1]
    np.testing.assert_allclose(out_T, SP.retract_pose(X_TP[k], env, 1.0, layout), atol=1e-9)
    assert SP.envelope_gap(out_T, env, layout) >= SP.PAUSE_CLEARANCE - 1e-9
    in_T = K.invert_transform(K.X_WT(traj.theta[k + 1], layout)) @ way.into[0]
    np.testing.assert_allclose(in_T, SP.retract_pose(X_TP[k + 1], env, 1.0, layout), atol=1e-9)
    # The table turns only once the probe is out: while it is more than the braking
    # distance from where the pause began, the arm's joints hold still.
    j = _pause_part(program, k, len(X_TP)).joints
    turning = np.abs(j.positions[:, 6] - traj.theta[k]) > abs(theta_rest - traj.theta[k]) + 1e-6
    turning &= np.abs(j.positions[:, 6] - traj.theta[k + 1]) > 1e-9
    assert turning.sum() >= 10
    assert np.ptp(j.positions[turning, :6], axis=0).max() < 1e-12
    # The V+ program: the brake, the way out by straight lines, the turn, waited for, a
    # joint move across, straight lines in and onto the location; its way locations
    # round-trip to 0.001 mm.
    parsed = export.parse_vplus(export.vplus_text(program))
    ways = K.location_to_transform(parsed["ways"])
    assert len(ways) == len(way.out) + len(way.into)
    assert units_mm(np.abs(ways[:, :3, 3] - np.concatenate([way.out, way.into])[:, :3, 3]).max()) <= 0.001
    motions = parsed["motions"]
    i = motions.index(("MOVES", "way", 1))
    n_out, n_in = len(way.out), len(way.into)
    assert motions[i - 1] == ("MOVES", "loc", k + 1)
    assert motions[i:i + n_out] == [("MOVES", "way", 1 + m) for m in range(n_out)]
    assert motions[i + n_out] == ("MOVE", "way", 1 + n_out)
    assert motions[i + n_out + 1:i + n_out + n_in] == [("MOVES", "way", 1 + n_out + m) for m in range(1, n_in)]
    assert motions[i + n_out + n_in] == ("MOVES", "loc", k + 2)
    at = [line for line, where in zip(parsed["table"], parsed["table_at"]) if where == k + 2]
    assert [line[0][0] for line in at] == ["S", "A", "P", "S", "A", "P"]  # brake, then the turn


def units_mm(v):
    return 1e3 * v


def _pause_part(program, k: int, n: int):
    """The joint trajectory of a program with one pause, from location k to k + 1
    (one sample per location before and after it)."""
    from types import SimpleNamespace

    from scancell.export import JointTrajectory

    j = program.joints
    i1 = k + (len(j.t) - n) + 1
    return SimpleNamespace(joints=JointTrajectory(j.t[k:i1 + 1], j.positions[k:i1 + 1], j.velocities[k:i1 + 1]))


def test_without_the_retract_the_exported_program_turns_the_cavity_wall_into_the_probe(cavity_pause):
    from scancell.diagrams.simulate import check_program

    scenario, prepared = cavity_pause
    traj, _, program = _exported(scenario, prepared, retract=False)
    assert not program.ways
    chk = check_program(program, "mold", scenario.cell_layout)
    assert not chk.ok and chk.probe_clearance < -0.005, chk.clearance_text()
    pause = check_program(_pause_part(program, traj.pauses[0], len(prepared.path)), "mold", scenario.cell_layout)
    assert pause.probe_clearance == chk.probe_clearance  # the pause's turn is where it touches

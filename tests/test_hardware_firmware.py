"""Firmware core: trapezoid, velocity loop, stop, load rejection, composite moves, latch."""

from __future__ import annotations

import copy
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scancell.hardware import protocol as pr
from scancell.hardware.firmware import TableController, TableSim, eval_profile, plan_trapezoid
from scancell.hardware.table_params import TableParams
from scancell.units import deg_to_rad, rad_to_deg

# Documented bounds (docs/protocol.md "Motion"); measured values in the comments.
CRUISE_SPEED_ERR_DEG_S = 0.15  # |true speed - reference| at constant speed; ~0.06 measured
RAMP_SPEED_ERR_DEG_S = 0.3  # while ramping; ~0.1 measured
STOP_TOL_DEG = 0.01  # final |position - target| (the firmware's stop window); ~0.004
LOAD_STEP_NM = 5.0  # at the table: an unbalanced 5 kg part 0.1 m off axis on a tilt
LOAD_RECOVERY_S = 0.1  # speed back within LOAD_BAND of the reference; ~0.05 s measured
LOAD_BAND_DEG_S = 0.2


def _cmd(op, deg=None):
    return pr.Command(op, None if deg is None else deg_to_rad(deg))


def _record(sim, seconds, on_tick=None):
    """Step the sim, recording (t, true speed, ref speed, ref accel, true angle, moving)."""
    n = round(seconds / sim.dt)
    out = np.empty((n, 6))
    for k in range(n):
        if on_tick:
            on_tick(sim, k)
        sim.step()
        s = sim.state
        out[k] = (sim.time, sim.plant.speed, s.v_ref, s.a_ref, sim.plant.angle, s.moving)
    return out


def _move(sim, target_deg, speed_deg_s=30.0, accel_deg_s2=60.0):
    assert sim.command(_cmd("S", speed_deg_s)) == pr.ACK
    assert sim.command(_cmd("A", accel_deg_s2)) == pr.ACK
    assert sim.command(_cmd("P", target_deg)) == pr.ACK


# ------------------------------------------------------------------ profile


@settings(max_examples=300, deadline=None)
@given(x0=st.floats(-10, 10), v0=st.floats(-2, 2), target=st.floats(-10, 10),
       vmax=st.floats(0.01, 1.5), amax=st.floats(0.01, 12))
def test_trapezoid_is_continuous_limited_and_ends_at_rest_on_target(x0, v0, target, vmax, amax):
    segs = plan_trapezoid(x0, v0, target, vmax, amax)
    assert segs[-1][1:] == (target, 0.0, 0.0)
    assert segs[0][:3] == (0.0, x0, v0)
    for (t0, x, v, a), (t1, x1, v1, _) in zip(segs, segs[1:]):
        assert t1 >= t0
        assert abs(a) <= amax * (1 + 1e-12)
        tau = t1 - t0
        # Each segment ends where the next one starts: position and speed continuous.
        assert math.isclose(x + v * tau + 0.5 * a * tau * tau, x1, abs_tol=1e-9 * (1 + abs(x1)))
        assert math.isclose(v + a * tau, v1, abs_tol=1e-9)
        assert abs(v1) <= max(vmax, abs(v0)) * (1 + 1e-9)


def test_trapezoid_rest_to_rest_timing():
    # 90 deg at 30 deg/s, 60 deg/s^2: 0.5 s ramps, 2.5 s cruise.
    segs = plan_trapezoid(0.0, 0.0, deg_to_rad(90), deg_to_rad(30), deg_to_rad(60))
    assert [round(s[0], 9) for s in segs] == [0.0, 0.5, 3.0, 3.5]
    x, v, a = eval_profile(segs, 1.75)
    assert math.isclose(v, deg_to_rad(30)) and a == 0.0


# --------------------------------------------------------------- P moves


@pytest.mark.parametrize("feedforward", [True, False])
def test_p_move_follows_trapezoid_and_stops_on_target(feedforward):
    params = TableParams()
    params = replace(params, controller=replace(params.controller, feedforward=feedforward))
    sim = TableSim(params)
    _move(sim, 90.0)
    rec = _record(sim, 4.5)
    t, v, vr, ar, x, moving = rec.T
    err = np.abs(rad_to_deg(v - vr))
    cruise = (t > 0.6) & (t < 2.9)  # clear of the ramp corners by 0.1 s
    ramp = (ar != 0) & (t > 0.05)
    assert np.all(np.abs(ar[(t > 0.5) & (t < 3.0)]) == 0.0)
    assert err[cruise].max() <= CRUISE_SPEED_ERR_DEG_S
    assert err[ramp].max() <= RAMP_SPEED_ERR_DEG_S
    # The motion ends (motor off) close to the profile's end and on target.
    t_stop = t[np.argmax(moving == 0)]
    assert not moving[-1] and 3.5 <= t_stop <= 3.7
    assert abs(rad_to_deg(x[-1]) - 90.0) <= STOP_TOL_DEG
    assert sim.state.duty == 0.0


def test_heavier_stickier_table_still_tracks():
    # The plant differs from the firmware's nominal model: 4x workpiece, 2x gear drag.
    nominal = TableParams()
    real = replace(nominal, mechanics=replace(nominal.mechanics, workpiece_inertia=0.04,
                                              gear_coulomb_friction=3e-3))
    sim = TableSim(nominal)
    sim.plant = type(sim.plant)(real)
    _move(sim, -45.0, 20.0, 90.0)
    t, v, vr, ar, x, moving = _record(sim, 3.5).T
    err = np.abs(rad_to_deg(v - vr))
    assert err[(ar == 0) & (vr != 0) & (t > 0.5)].max() <= CRUISE_SPEED_ERR_DEG_S
    assert not moving[-1] and abs(rad_to_deg(x[-1]) + 45.0) <= STOP_TOL_DEG


def test_step_load_torque_at_cruise_is_rejected():
    sim = TableSim()
    _move(sim, 90.0)
    t_step = 1.5

    def load(sim, k):
        if k == round(t_step / sim.dt):
            sim.plant.load_torque = LOAD_STEP_NM

    t, v, vr, ar, x, moving = _record(sim, 2.5, load).T
    err = np.abs(rad_to_deg(v - vr))
    after = t > t_step
    assert err[after].max() > 1.0  # the step really disturbed the speed
    out_of_band = np.nonzero(after & (err > LOAD_BAND_DEG_S))[0]
    recovery = t[out_of_band[-1]] - t_step
    assert recovery <= LOAD_RECOVERY_S, recovery


def test_new_command_mid_motion_gives_continuous_speed_within_accel():
    sim = TableSim()
    accel = deg_to_rad(60.0)
    _move(sim, 90.0, 30.0, 60.0)

    def interrupt(sim, k):
        if k == 1200:  # at cruise: reverse to -20 deg with a lower top speed
            assert sim.command(_cmd("S", 15.0)) == pr.ACK
            assert sim.command(_cmd("P", -20.0)) == pr.ACK
        if k == 2500:  # while decelerating/reversing: a relative move on top
            assert sim.command(_cmd("R", 40.0)) == pr.ACK

    t, v, vr, ar, x, moving = _record(sim, 9.0, interrupt).T
    dv_ref = np.diff(vr) / sim.dt
    assert np.abs(dv_ref).max() <= accel * (1 + 1e-9)
    assert np.abs(np.diff(vr)).max() <= accel * sim.dt * (1 + 1e-9)  # no jumps
    assert vr.min() < 0 < vr.max()  # it did reverse
    # The table itself follows: its speed, averaged over 10 ms, never exceeds A by much.
    vs = np.convolve(v, np.ones(10) / 10, mode="valid")
    assert np.abs(np.diff(vs[::10]) / (10 * sim.dt)).max() <= 1.25 * accel
    assert np.abs(rad_to_deg(v - vr)).max() <= RAMP_SPEED_ERR_DEG_S
    assert not moving[-1] and abs(rad_to_deg(x[-1]) - 20.0) <= STOP_TOL_DEG


def test_lower_speed_mid_motion_decelerates_at_a():
    sim = TableSim()
    _move(sim, 180.0, 60.0, 120.0)
    sim.run(1.0)
    assert sim.command(_cmd("S", 10.0)) == pr.ACK  # only for the NEXT motion
    sim.run(0.1)
    assert math.isclose(sim.state.v_ref, deg_to_rad(60.0))
    assert sim.command(_cmd("P", 180.0)) == pr.ACK
    vr = [sim.state.v_ref]
    for _ in range(600):
        sim.step()
        vr.append(sim.state.v_ref)
    d = np.diff(vr) / sim.dt
    assert np.abs(d).max() <= deg_to_rad(120.0) * (1 + 1e-9)
    assert math.isclose(vr[-1], deg_to_rad(10.0))


# ------------------------------------------------------- commands & latch


def test_latch_returns_position_at_trigger_instant():
    sim = TableSim()
    _move(sim, 90.0, 30.0, 60.0)
    sim.run(1.0)
    rpc = sim.controller.rad_per_count
    for frac in (0.0, 0.13, 0.5, 0.87):
        t_trig = sim.time + frac * sim.dt
        truth = sim.angle_at(t_trig)
        before = sim.plant.angle
        sim.trigger(t_trig)
        sim.step()
        after = sim.plant.angle
        latched = sim.controller.latched_position(sim.state)
        # Within one count of the true angle at the instant, between the two ticks.
        assert abs(latched - truth) <= rpc
        assert before - rpc <= latched <= after
        if frac >= 0.5:
            assert latched - before > 0.3 * (after - before)  # not just the last tick
    reply = sim.command(_cmd("L"))
    assert reply == pr.PositionReply(sim.state.latched_counts * rpc)


def test_multi_turn_positions_and_relative_moves():
    sim = TableSim()
    _move(sim, 720.0, 90.0, 720.0)
    sim.run(10.0)
    assert not sim.state.moving
    h = sim.command(_cmd("H"))
    assert abs(rad_to_deg(h.angle) - 720.0) <= 0.01  # the stop window
    assert pr.format_reply(h, "H").startswith(b"H7")
    # R is relative to the last target: ten R36 steps land on 1080 exactly.
    for _ in range(10):
        assert sim.command(_cmd("R", 36.0)) == pr.ACK
        sim.run(1.5)
    assert abs(rad_to_deg(sim.command(_cmd("H")).angle) - 1080.0) <= 0.01
    assert sim.state.target_mdeg == 1080000
    assert sim.command(_cmd("P", 0.0)) == pr.ACK  # unwinds three turns
    sim.run(1.0)
    assert sim.state.v_ref < -deg_to_rad(80.0)


@pytest.mark.parametrize("op,deg,code", [
    ("S", 0.0, None), ("S", -5.0, None), ("S", 90.1, None), ("S", 90.001, None), ("P", 100000.0, None), ("P", 99999.9995, None), ("A", 0.0, None), ("A", 720.1, None),
    ("P", 100000.0, None), ("P", -100000.0, None), ("R", 100000.0, None),
])
def test_out_of_range_values_are_refused_and_change_nothing(op, deg, code):
    sim = TableSim()
    before = sim.state.copy()
    assert sim.command(_cmd(op, deg)) == pr.ErrorReply(pr.ErrorCode.OUT_OF_RANGE)
    assert sim.state == before


def test_limits_themselves_are_accepted():
    sim = TableSim()
    assert sim.command(_cmd("S", 90.0)) == pr.ACK
    assert sim.command(_cmd("A", 720.0)) == pr.ACK
    assert sim.command(_cmd("P", 99999.999)) == pr.ACK
    assert sim.command(_cmd("P", -99999.999)) == pr.ACK
    assert sim.command(_cmd("S", 90.001)) == pr.ErrorReply(pr.ErrorCode.OUT_OF_RANGE)
    assert sim.command(_cmd("S", 90.00000000001)) == pr.ACK  # the SI path rounds to 0.001 deg first


def test_relative_moves_add_in_whole_millidegrees():
    sim = TableSim()
    for _ in range(1000):
        assert sim.command(_cmd("R", 0.001)) == pr.ACK
    assert sim.state.target_mdeg == 1000
    assert sim.state.target == pytest.approx(deg_to_rad(1.0), abs=1e-15)
    assert sim.command(_cmd("P", 99999.998)) == pr.ACK
    assert sim.command(_cmd("R", 0.001)) == pr.ACK
    assert sim.command(_cmd("R", 0.001)) == pr.ErrorReply(pr.ErrorCode.OUT_OF_RANGE)  # exact integer limit


def test_controller_is_pure_given_its_state():
    """The Drake wrapper keeps the state elsewhere: same state + input, same output."""
    ctrl = TableController()
    s = ctrl.initial_state()
    ctrl.command(s, _cmd("P", 10.0))
    twin = s.copy()
    rng = np.random.default_rng(0)
    counts = np.cumsum(rng.integers(0, 60, size=300))
    out_a = [ctrl.step(s, int(c)) for c in counts]
    out_b = [ctrl.step(twin, int(c)) for c in counts]
    assert out_a == out_b and s == twin
    assert any(out_a) and all(-1.0 <= u <= 1.0 for u in out_a)
    assert all(round(u * 255) == u * 255 for u in out_a)  # 8-bit PWM steps


def test_sim_is_deterministic():
    runs = []
    for _ in range(2):
        sim = TableSim()
        _move(sim, 33.3, 40.0, 200.0)
        sim.run(0.4)
        sim.command(_cmd("R", -50.0))
        sim.run(1.0)
        runs.append((copy.copy(sim.state), sim.plant.motor_angle, sim.plant.motor_speed))
    assert runs[0] == runs[1]


def test_idle_table_rests():
    sim = TableSim()
    sim.run(1.0)
    assert sim.plant.motor_angle == 0.0 and sim.state.duty == 0.0


def test_controller_driven_from_a_joint_angle_matches_plant_counting():
    """The Drake wrapper's path: joint angle -> counts -> duty -> voltage."""
    sim = TableSim()
    _move(sim, 10.0)
    ctrl = sim.controller
    for _ in range(500):
        sim.step()
        assert abs(ctrl.counts_from_angle(sim.plant.angle) - sim.plant.counts) <= 1
    assert ctrl.voltage(sim.state.duty) == sim.state.duty * 12.0
    assert ctrl.counts_from_angle(2 * math.pi) == 983040


def test_drake_firmware_system_runs_the_same_core_tick_for_tick():
    """The Drake wrapper (numeric discrete state, state output ports) against the
    controller stepped by hand on the same encoder readings: same state vector after
    every tick, same outputs; commands, a refused command and a trigger included."""
    from pydrake.systems.analysis import Simulator

    from scancell.diagrams.table_firmware import TableFirmwareSystem
    from scancell.diagrams.table_messages import TableCommandBatch
    from scancell.hardware.firmware import STATE_SIZE, ControllerState
    from scancell.hardware.plant import motor_torque

    fw = TableFirmwareSystem(q_index=0, v_index=1, state_size=2, theta0=0.1)
    sim = Simulator(fw)
    ctx = sim.get_mutable_context()
    ctrl = TableController(fw.params)
    s = ctrl.initial_state(ctrl.counts_from_angle(0.1))
    batch = TableCommandBatch(1, (_cmd("S", 30.0), _cmd("S", 500.0), _cmd("P", 20.0)))
    fw.GetInputPort("table.command").FixValue(ctx, batch)
    rng = np.random.default_rng(2)
    theta, trig = 0.1, 0.0
    for k in range(300):
        theta += deg_to_rad(rng.uniform(0.0, 0.05))
        trig += float(k % 37 == 5)
        fw.GetInputPort("table.joint_state").FixValue(ctx, [theta, 0.3])
        fw.GetInputPort("table.trigger").FixValue(ctx, [trig])
        counts = ctrl.counts_from_angle(theta)
        if k == 0:
            replies = [ctrl.command(s, c, counts) for c in batch.commands]
        if k % 37 == 5:  # the trigger count changed: latch
            ctrl.latch(s, counts)
        ctrl.step(s, counts)
        sim.AdvanceTo((k + 0.5) * fw.params.controller.dt)  # the tick at k dt done
        mem = fw.memory(ctx)
        assert mem.ctrl == s, f"tick {k}"
        # The joint torque: gear ratio times the motor's law at the duty's voltage.
        n = fw.params.gear_ratio
        assert fw.GetOutputPort("table.actuation").Eval(ctx)[0] == n * motor_torque(
            fw.params, ctrl.voltage(s.duty), 0.3 * n), f"tick {k}"
    assert replies[1] == pr.ErrorReply(pr.ErrorCode.OUT_OF_RANGE) and s.triggers == 8
    assert mem.replies == 3 and mem.errors == 1 and mem.error_log[0][1:] == ("S500.000", 3, "out_of_range")
    assert fw.GetOutputPort("table.position_measured").Eval(ctx)[0] == ctrl.position(s)
    assert fw.GetOutputPort("table.position_latched").Eval(ctx)[0] == ctrl.latched_position(s)
    assert fw.GetOutputPort("table.velocity_measured").Eval(ctx)[0] == s.speed and s.moving
    assert fw.GetOutputPort("table.moving").Eval(ctx)[0] == 1.0 and len(s.x) == STATE_SIZE
    assert isinstance(mem.ctrl, ControllerState)

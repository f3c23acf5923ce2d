"""The hardware table drivers: !SerialTable against the emulator over a
real pty, !LcmTable through a `scancell table-bridge` process over LCM (udpm on
loopback, ttl=0), swapped for !SimTable in the same scenario.

The swap runs are ``scancell.diagrams.driver_swap.run_swap``, the harness
bench/table_drivers.py prints, so the figures it prints are the ones asserted here.  Two measures (docs/drivers.md):

- execution: each run's measured angle minus the angle planned one step before
  (``tracking_errors``): sim ≈ 0.04°, serial and LCM ≈ 0.03–0.12° (the emulator's
  physics is not the plant's joint; 0.15–0.3° with protocol v1's 0.1° H) — asserted < 0.6°;
- agreement with the sim run: the angle at each location.  The online planner
  replans from the measured state each step, so small measurement differences
  grow into slightly different (equally valid) paths; a pure-sim run started
  0.1° off already differs by ≈ 1.5° after 60 locations.  Measured over 10 runs
  of 15 locations at 50 Hz: serial max 0.35–0.75° (RMS 0.2–0.43), LCM max
  0.5–1.57° (RMS 0.35–1.05, the status up to one 20 ms period old) — asserted
  max < 3°, RMS < 2°.
"""

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from scancell.diagrams import driver_swap as swap_harness
from scancell.diagrams import table_firmware as TF
from scancell.diagrams.builder import build_diagram, prepare_scan
from scancell.diagrams.lcm_table import (LcmTableTranslator, batch_to_message, channels, make_status,
                                         message_to_batch, status_values)
from scancell.diagrams.lcmtypes import table_command_t, table_status_t
from scancell.diagrams.scenario import load_scenario
from scancell.diagrams.serial_table import SerialTableSystem, TableDriverError
from scancell.hardware.readings import motion_from_readings
from scancell.diagrams.simulate import run_simulation
from scancell.diagrams.table_messages import TableCommandBatch
from scancell.hardware import protocol as pr

ROOT = Path(__file__).resolve().parents[1]

IN_PORTS = (TF.COMMAND, TF.TRIGGER)
OUT_PORTS = (TF.POSITION_MEASURED, TF.VELOCITY_MEASURED, TF.POSITION_LATCHED, TF.MOVING)
MAX_DIFF_DEG, RMS_DIFF_DEG = 3.0, 2.0
MAX_TRACKING_DEG = 0.6
# Serial reply timeout for the runs that must complete (the bridge's too; the LCM
# staleness twice it): a late reply on a busy test host is the host, not what these
# tests check.  The timeout tests below set their own, short ones.
IO_TIMEOUT_S = 2.0


def _ports(system):
    ins = [system.get_input_port(i).get_name() for i in range(system.num_input_ports())]
    outs = [system.get_output_port(i).get_name() for i in range(system.num_output_ports())]
    return ins, outs


@pytest.fixture(scope="module")
def swap():
    return swap_harness.run_swap(swap_harness.SCENARIO, io_timeout_s=IO_TIMEOUT_S)


@pytest.fixture(scope="module")
def prepared():
    return prepare_scan(load_scenario(data=swap_harness.SCENARIO))


# -- the swap -------------------------------------------------------------------------------------
@pytest.mark.parametrize("driver", ["serial", "lcm"])
def test_hardware_driver_completes_the_scan_and_agrees_with_the_sim(swap, driver):
    sim, run = swap["sim"].result, swap[driver].result
    assert sim.completed and run.completed, swap[driver].notes
    assert run.ik_failures == 0
    n = len(swap["sim"].cell.prepared.path)
    d = swap[driver].diff
    print(f"{driver}: {d.n} locations, executed angle vs sim: max {d.max_deg:.3f} deg, rms {d.rms_deg:.3f} deg")
    assert d.n >= n - 1, "every location was reached in both runs"
    assert d.max_deg < MAX_DIFF_DEG and d.rms_deg < RMS_DIFF_DEG
    err = run.tracking_errors(swap[driver].cell.prepared.path.dt)
    assert len(err) >= n - 3 and math.degrees(abs(err).max()) < MAX_TRACKING_DEG
    # The hardware runs turned the table as the plan needs (it is not standing still).
    angles = swap_harness.step_angles(run)
    assert abs(angles[max(angles)] - angles[0]) > math.radians(3)


def test_bridge_served_one_session_and_stopped_cleanly(swap):
    notes = swap["lcm"].notes
    assert "session" in notes and "stopped: 1 sessions" in notes, notes


def test_port_names_are_identical_across_the_three_drivers(swap):
    sim_in, sim_out = _ports(swap["sim"].cell.table)
    assert set(IN_PORTS) <= set(sim_in) and set(OUT_PORTS) <= set(sim_out)
    for driver in ("serial", "lcm"):
        ins, outs = _ports(swap[driver].cell.table)
        assert sorted(ins) == sorted(IN_PORTS), driver
        assert sorted(outs) == sorted(OUT_PORTS), driver


# -- errors before any motion ---------------------------------------------------------------------
def test_missing_serial_device_fails_at_build_time_naming_it(prepared):
    scenario = load_scenario(data=swap_harness.SCENARIO + "table: !SerialTable {url: /dev/scancell-no-such-table}\n")
    with pytest.raises(ValueError, match="/dev/scancell-no-such-table.*cannot open"):
        build_diagram(scenario, prepared)


def test_silent_serial_device_fails_at_build_time(prepared):
    master, slave = os.openpty()  # a port that exists but nothing answers on
    try:
        url = os.ttyname(slave)
        scenario = load_scenario(data=swap_harness.SCENARIO + f"table: !SerialTable {{url: {url}, timeout_s: 0.1}}\n")
        with pytest.raises(ValueError, match=f"{url}.*does not answer H"):
            build_diagram(scenario, prepared)
    finally:
        os.close(master)
        os.close(slave)


def test_lcm_table_without_a_bridge_fails_at_build_time(prepared, monkeypatch):
    from scancell.diagrams import lcm_table

    monkeypatch.setattr(lcm_table, "BRIDGE_WAIT_S", 0.3)
    lcm_url, prefix = swap_harness.lcm_test_url()
    scenario = load_scenario(data=swap_harness.SCENARIO + swap_harness.lcm_table_text(lcm_url, f"NOBODY_{prefix}"))
    with pytest.raises(ValueError, match="no status from table-bridge.*NOBODY_"):
        build_diagram(scenario, prepared)


def test_a_bridge_that_dies_mid_run_stops_the_scan_after_stale_after_s(prepared):
    """No new status for the scenario's stale_after_s: the run raises naming the
    bridge, about that long after the bridge's last status (the check runs every
    50 ms), not at the default."""
    emu = swap_harness.emulator_at(prepared.theta0)
    lcm_url, prefix = swap_harness.lcm_test_url()
    bridge = swap_harness.start_bridge(emu.url, lcm_url, prefix)
    try:
        scenario = load_scenario(data=swap_harness.SCENARIO
                                 + swap_harness.lcm_table_text(lcm_url, prefix, stale_after_s=0.4))
        assert scenario.table.stale_after_s == 0.4
        cell = build_diagram(scenario, prepared)
        threading.Timer(1.0, bridge.kill).start()
        with pytest.raises(TableDriverError, match=r"no status from table-bridge .* for 0\.[45]\d s .*bridge stop"):
            run_simulation(cell, duration=10.0, progress=False)
    finally:
        swap_harness.stop_process(bridge)
        emu.stop()


@pytest.mark.parametrize("value, message", [(float("nan"), "finite number"), (0.0, "finite number"),
                                            (0.01, "two status periods")])
def test_stale_after_s_is_checked_naming_the_field(value, message):
    with pytest.raises(ValueError, match=f"table.stale_after_s.*{message}"):
        load_scenario(data=swap_harness.lcm_table_text("memq://", "P", stale_after_s=value))


def test_bridge_with_a_missing_device_exits_naming_it():
    lcm_url, prefix = swap_harness.lcm_test_url()
    p = subprocess.run([sys.executable, "-m", "scancell.cli", "table-bridge", "--url", "/dev/scancell-nope",
                        "--lcm-url", lcm_url, "--channel-prefix", prefix], capture_output=True, text=True, timeout=60)
    assert p.returncode == 1
    assert "/dev/scancell-nope" in p.stderr and "cannot open" in p.stderr


# -- errors during the run ------------------------------------------------------------------------
def test_serial_table_vanishing_mid_run_stops_the_simulation(prepared):
    emu = swap_harness.emulator_at(prepared.theta0)
    try:
        scenario = load_scenario(data=swap_harness.SCENARIO + f"table: !SerialTable {{url: {emu.url}, timeout_s: 0.1}}\n")
        cell = build_diagram(scenario, prepared)
        threading.Timer(0.5, emu.stop).start()
        with pytest.raises(TableDriverError, match=f"{emu.url}.*failed at t ="):
            run_simulation(cell, duration=3.0, progress=False)
    finally:
        if emu is not None:
            emu.stop()


def test_bridge_exits_when_the_device_vanishes():
    emu = swap_harness.emulator_at(0.0)
    lcm_url, prefix = swap_harness.lcm_test_url()
    bridge = swap_harness.start_bridge(emu.url, lcm_url, prefix, extra=("--timeout", "0.1"))
    try:
        time.sleep(0.3)
        if emu is not None:
            emu.stop()
        out = bridge.communicate(timeout=20)[0]
    finally:
        swap_harness.stop_process(bridge)
    assert bridge.returncode == 1, out
    assert emu.url in out and "vanished" in out, out


def test_bridge_error_reaches_the_diagram_and_stops_the_run(prepared):
    """A command the table rejects (here: a speed above its 90 deg/s limit, sent by
    a planner whose limits are set too high) is reported by the bridge for this
    session; the diagram raises with the bridge's message."""
    # Away from the start angle, so the planner's first batch turns the table there
    # at its (too high) top speed.
    emu = swap_harness.emulator_at(prepared.theta0 + math.radians(40))
    lcm_url, prefix = swap_harness.lcm_test_url()
    bridge = swap_harness.start_bridge(emu.url, lcm_url, prefix)
    try:
        scenario = load_scenario(data=swap_harness.SCENARIO + swap_harness.lcm_table_text(lcm_url, prefix))
        # Past the scenario check (which refuses limits above the table's own): a
        # planner that asks for more than the table can do.
        scenario.limits.omega_max_deg_s = 120
        cell = build_diagram(scenario, prepare_scan(scenario))
        with pytest.raises(TableDriverError, match=r"reports: table rejected .*S120\.0.*E3 \(out_of_range\)"):
            run_simulation(cell, duration=2.0, progress=False)
    finally:
        out = swap_harness.stop_process(bridge)
        if emu is not None:
            emu.stop()
    assert "error: table rejected" in out, out


# -- translation and estimation (no transport) ----------------------------------------------------
def test_command_and_status_messages_round_trip():
    batch = TableCommandBatch(7, (pr.Command("S", 0.5), pr.Command("A", 1.0), pr.Command("P", -12.25),
                                  pr.Command("H")))
    msg = table_command_t.decode(batch_to_message(batch, session=42, trigger_count=9).encode())
    assert (msg.session, msg.seq, msg.trigger_count, msg.n) == (42, 7, 9, 4)
    assert message_to_batch(msg) == batch
    msg.ops = (ord("X"),) + tuple(msg.ops[1:])
    with pytest.raises(ValueError, match="unknown op"):
        message_to_batch(msg)
    st = table_status_t.decode(make_status(session=42, last_seq=7, trigger_count=9, position=1.5, velocity=-0.25,
                                           latched=1.25, moving=True, error="").encode())
    assert status_values(st) == (1.5, -0.25, 1.25, 1.0)
    assert channels("P") == ("P_COMMAND", "P_STATUS")


def test_velocity_estimate_is_the_slope_of_the_readings():
    readings = [(0.02 * i, 0.1 + 0.3 * 0.02 * i) for i in range(6)]
    v, moving = motion_from_readings(readings)
    assert v == pytest.approx(0.3) and moving
    assert motion_from_readings([(0.0, 1.0), (0.02, 1.0), (0.04, 1.0)]) == (0.0, False)
    assert motion_from_readings([(0.0, 1.0)]) == (0.0, False)


def test_translator_and_serial_system_declare_the_documented_ports():
    ins, outs = _ports(LcmTableTranslator())
    assert ins == [TF.COMMAND, TF.TRIGGER, "lcm.status"] and outs == ["lcm.command", *OUT_PORTS]
    emu = swap_harness.emulator_at(0.25)
    try:
        sys_ = SerialTableSystem(load_scenario(data=f"table: !SerialTable {{url: {emu.url}}}").table)
        ins, outs = _ports(sys_)
        assert ins == list(IN_PORTS) and outs == list(OUT_PORTS)
        ctx = sys_.CreateDefaultContext()
        assert sys_.GetOutputPort(TF.POSITION_MEASURED).Eval(ctx)[0] == pytest.approx(0.25, abs=1e-3)
        sys_.close()
    finally:
        if emu is not None:
            emu.stop()


# -- the example scenarios ------------------------------------------------------------------------
def test_example_hardware_scenarios_build_and_run_a_short_scan():
    """The named SerialTable and LcmTable scenarios, pointed at the emulator (and a
    bridge on a private LCM port) with --scenario-text, each run a 5-location scan to
    completion."""
    lcm_url, prefix = swap_harness.lcm_test_url()
    serial = None
    emu = None
    bridge = None
    try:
        probe = load_scenario(scenario_name="SerialTable", scenario_text="{max_locations: 5}")
        prep = prepare_scan(probe)
        emu = swap_harness.emulator_at(prep.theta0)
        serial = load_scenario(scenario_name="SerialTable",
                               scenario_text=f"{{max_locations: 5, table: !SerialTable {{url: {emu.url}, "
                                             f"timeout_s: {IO_TIMEOUT_S}}}}}")
        cell = build_diagram(serial, prep)
        assert run_simulation(cell, progress=False).completed
        cell.table.close()
        lcm = load_scenario(scenario_name="LcmTable", scenario_text=(
            f'{{max_locations: 5, lcm_buses: {{table: {{lcm_url: "{lcm_url}"}}}}, '
            f"table: !LcmTable {{channel_prefix: {prefix}, stale_after_s: {2 * IO_TIMEOUT_S}}}}}"))
        bridge = swap_harness.start_bridge(emu.url, lcm_url, prefix, lcm.table.status_hz,
                                           ("--timeout", str(IO_TIMEOUT_S)))
        assert run_simulation(build_diagram(lcm, prep), progress=False).completed
    finally:
        if bridge is not None:
            swap_harness.stop_process(bridge)
        if emu is not None:
            emu.stop()

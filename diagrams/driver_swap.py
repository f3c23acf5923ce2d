"""The table-driver swap harness: one short scenario run with !SimTable, with
!SerialTable against the table emulator over a real pty, and with !LcmTable through
a `scancell table-bridge` process (LCM udpm on loopback, ttl=0).

``run_swap`` returns the three runs; ``angle_difference`` compares the executed
table angle at each location (the angle measured when the planner reached it)
with the sim run's.  bench/table_drivers.py prints the figures and
tests/test_table_drivers.py asserts bounds on the same harness.

The emulator is powered up at the scan's start angle (``emulator_at``), as the sim
run starts there: the comparison is then of the scans, not of a start-up turn.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

from scancell import units

SCENARIO = "max_locations: 15\n"


def lcm_table_text(lcm_url: str, prefix: str, status_hz: float | None = None,
                   stale_after_s: float | None = None) -> str:
    """Scenario lines for a !LcmTable on its own bus at ``lcm_url``."""
    hz = f", status_hz: {status_hz}" if status_hz is not None else ""
    stale = f", stale_after_s: {stale_after_s}" if stale_after_s is not None else ""
    return (f'lcm_buses: {{table: {{lcm_url: "{lcm_url}"}}}}\n'
            f"table: !LcmTable {{lcm_bus: table, channel_prefix: {prefix}{hz}{stale}}}\n")


def emulator_at(theta: float, trigger_hz: float | None = 25.0):
    """A started TableEmulator (real pty) whose table powered up at ``theta`` (rad):
    its encoder then reads ``theta`` at rest."""
    from scancell.hardware.emulator import TableEmulator

    emu = TableEmulator(trigger_hz=trigger_hz)
    sim = emu.sim
    sim.plant.set_angle(theta)
    sim.state = sim.controller.initial_state(sim.plant.counts)
    return emu.start()


def lcm_test_url() -> tuple[str, str]:
    """(udpm URL on loopback with ttl=0, channel prefix), both private to this process."""
    pid = os.getpid()
    return f"udpm://239.255.76.67:{7700 + pid % 200}?ttl=0", f"SCANCELL_TABLE_{pid}"


def start_bridge(url: str, lcm_url: str, prefix: str, status_hz: float = 50.0, extra=()) -> subprocess.Popen:
    """`scancell table-bridge` as a subprocess, returned once it serves (its first
    line printed); raises with its output if it exits instead."""
    cmd = [sys.executable, "-m", "scancell.cli", "table-bridge", "--url", url, "--lcm-url", lcm_url,
           "--channel-prefix", prefix, "--status-hz", str(status_hz), *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()
    if "table at" not in line:
        out = line + proc.communicate(timeout=10)[0]
        raise RuntimeError(f"table-bridge did not start (rc {proc.returncode}): {out}")
    return proc


def stop_process(proc: subprocess.Popen) -> str:
    """SIGTERM, wait, return the rest of its output."""
    if proc.poll() is None:
        proc.terminate()
    try:
        return proc.communicate(timeout=10)[0]
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()[0]


def step_angles(result) -> dict:
    """Location k -> table angle measured when the planner reached it (rad)."""
    return {int(k): float(th) for k, th in zip(result.plan[:, 0], result.plan[:, 1])}


@dataclass
class Difference:
    n: int  # common locations
    max_deg: float
    rms_deg: float


def angle_difference(ref, run) -> Difference:
    a, b = step_angles(ref), step_angles(run)
    ks = sorted(set(a) & set(b))
    d = units.rad_to_deg([b[k] - a[k] for k in ks]) if ks else np.zeros(0)
    if not ks:
        return Difference(0, math.inf, math.inf)
    return Difference(len(ks), float(np.abs(d).max()), float(np.sqrt(np.mean(d ** 2))))


@dataclass
class SwapRun:
    driver: str
    cell: object
    result: object
    diff: Difference | None = None
    notes: str = ""


def run_swap(text: str = SCENARIO, status_hz: float = 50.0, poll_hz: float = 50.0,
             io_timeout_s: float | None = None) -> dict:
    """The three runs of one scenario: {'sim', 'serial', 'lcm'} -> SwapRun.

    ``io_timeout_s``: the serial reply timeout of the !SerialTable and of the bridge,
    and twice it the !LcmTable's ``stale_after_s`` (None: the defaults).  Tests on a
    busy host raise it: a late reply there is the host, not what they check."""
    from scancell.diagrams.builder import build_diagram, prepare_scan
    from scancell.diagrams.scenario import load_scenario
    from scancell.diagrams.simulate import run_simulation

    scenario = load_scenario(data=text)
    prepared = prepare_scan(scenario)
    runs = {}
    cell = build_diagram(scenario, prepared)
    runs["sim"] = SwapRun("sim", cell, run_simulation(cell, progress=False))

    emu = emulator_at(prepared.theta0)
    try:
        timeout = f", timeout_s: {io_timeout_s}" if io_timeout_s is not None else ""
        serial = load_scenario(data=text + f"table: !SerialTable {{url: {emu.url}, poll_hz: {poll_hz}{timeout}}}\n")
        cell = build_diagram(serial, prepared)
        runs["serial"] = SwapRun("serial", cell, run_simulation(cell, progress=False))
        cell.table.close()
    finally:
        emu.stop()

    emu = emulator_at(prepared.theta0)
    lcm_url, prefix = lcm_test_url()
    extra = ("--timeout", str(io_timeout_s)) if io_timeout_s is not None else ()
    bridge = start_bridge(emu.url, lcm_url, prefix, status_hz, extra)
    try:
        stale = 2.0 * io_timeout_s if io_timeout_s is not None else None
        lcm = load_scenario(data=text + lcm_table_text(lcm_url, prefix, status_hz, stale))
        cell = build_diagram(lcm, prepared)
        runs["lcm"] = SwapRun("lcm", cell, run_simulation(cell, progress=False))
    finally:
        runs.setdefault("lcm", SwapRun("lcm", None, None)).notes = stop_process(bridge)
        emu.stop()
    for name in ("serial", "lcm"):
        if runs[name].result is not None:
            runs[name].diff = angle_difference(runs["sim"].result, runs[name].result)
    return runs

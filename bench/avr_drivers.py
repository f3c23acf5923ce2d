"""The default scan on the AVR firmware, both ways: through !SerialTable against
``AvrTableEmulator`` (what `scancell table-emulator --firmware avr` serves, over a
real pty, in real time) and in lockstep inside the diagram
(``!SimTable {firmware: avr}``); the Python core on the simulated joint is the
reference.  Prints the rows of the docs/drivers.md table.

    .venv/bin/python bench/avr_drivers.py [--locations N]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]  # bench/serial.py vs pyserial

from scancell import units  # noqa: E402
from scancell.hardware import avr_table  # noqa: E402


def run(locations: int) -> dict:
    from scancell.diagrams.builder import build_diagram, prepare_scan
    from scancell.diagrams.scenario import load_scenario
    from scancell.diagrams.simulate import run_simulation

    from scancell.diagrams import driver_swap as td

    text = f"max_locations: {locations}\n"
    scenario = load_scenario(data=text)
    prepared = prepare_scan(scenario)
    runs = {}
    cell = build_diagram(scenario, prepared)
    runs["sim (Python core)"] = td.SwapRun("sim", cell, run_simulation(cell, progress=False))
    lock = load_scenario(data=text + "table: !SimTable {firmware: avr}\n")
    cell = build_diagram(lock, prepared)
    runs["sim, AVR lockstep"] = td.SwapRun("avr-lockstep", cell, run_simulation(cell, progress=False))
    emu = td.emulator_at(prepared.theta0)  # the Python emulator, for the same comparison
    try:
        serial = load_scenario(data=text + f"table: !SerialTable {{url: {emu.url}, poll_hz: 50}}\n")
        cell = build_diagram(serial, prepared)
        runs["serial, Python emulator"] = td.SwapRun("serial", cell, run_simulation(cell, progress=False))
        cell.table.close()
    finally:
        emu.stop()
    # The device as a user runs it: its own process (`scancell table-emulator
    # --firmware avr`), powered up at the scan's start angle like bench/table_drivers.py's.
    proc = subprocess.Popen([sys.executable, "-m", "scancell.cli", "table-emulator", "--firmware", "avr",
                             "--trigger-hz", "25", "--start-angle", repr(units.rad_to_deg(prepared.theta0))],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        if not url.startswith("/dev/"):
            raise RuntimeError(f"table-emulator --firmware avr did not start: {proc.stderr.read()}")
        serial = load_scenario(data=text + f"table: !SerialTable {{url: {url}, poll_hz: 50}}\n")
        cell = build_diagram(serial, prepared)
        runs["serial, AVR device"] = td.SwapRun("serial-avr", cell, run_simulation(cell, progress=False))
        cell.table.close()
    finally:
        runs.setdefault("serial, AVR device", td.SwapRun("serial-avr", None, None)).notes = td.stop_process(proc)
    ref = runs["sim (Python core)"].result
    for name, r in runs.items():
        if r.result is not None and r is not runs["sim (Python core)"]:
            r.diff = td.angle_difference(ref, r.result)
    return runs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--locations", type=int, default=15, help="scan length (default %(default)s)")
    args = ap.parse_args(argv)
    problem = avr_table.build_or_problem()
    if problem:
        print(problem, file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    runs = run(args.locations)
    print(f"scenario: default cylinder scan, first {args.locations} locations; serial poll 50 Hz")
    print("| locations | driver | completed | tracking max (deg) | vs sim max (deg) | vs sim RMS (deg) | pauses | wall s |")
    print("|---|---|---|---|---|---|---|---|")
    for name, run_ in runs.items():
        r = run_.result
        err = r.tracking_errors(run_.cell.prepared.path.dt)
        track = f"{units.rad_to_deg(np.abs(err).max()):.3f}" if len(err) else "-"
        d = run_.diff
        vs = f"{d.max_deg:.3f} | {d.rms_deg:.3f}" if d else "– | –"
        print(f"| {args.locations} | {name} | {'yes' if r.completed else 'NO'} | {track} | {vs} | {len(r.pauses)} "
              f"| {r.wall_time:.1f} |")
        if run_.notes:
            print(f"  ({name}: {run_.notes})")
    print(f"(tracking max: executed minus planned a step before; total {time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

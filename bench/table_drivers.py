"""The driver swap, measured: one short scenario with !SimTable, with !SerialTable
against the table emulator over a real pty, and with !LcmTable through a
`scancell table-bridge` process (LCM udpm on loopback, ttl=0).

Prints, per hardware driver: whether the scan completed, and the executed table
angle at each location (the angle measured when the planner reached it) against
the sim run's, max and RMS over the common locations; plus each run's tracking
error (measured angle minus the angle planned a step before).

    .venv/bin/python bench/table_drivers.py [--locations N] [--status-hz HZ]

The harness is ``scancell.diagrams.driver_swap.run_swap``; tests/test_table_drivers.py
asserts bounds on the same figures.

The emulator is powered up at the scan's start angle (``emulator_at``), as the sim
run starts there: the comparison is then of the scans, not of a start-up turn.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from scancell import units

# bench/ holds serial.py: keep the folder off the path so `import serial` is pyserial.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

from scancell.diagrams.driver_swap import run_swap  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--locations", type=int, default=15, help="scan length (default %(default)s)")
    ap.add_argument("--status-hz", type=float, default=50.0, help="bridge status rate (default %(default)s)")
    ap.add_argument("--poll-hz", type=float, default=50.0, help="serial poll rate (default %(default)s)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    runs = run_swap(f"max_locations: {args.locations}\n", status_hz=args.status_hz, poll_hz=args.poll_hz)
    print(f"scenario: default cylinder scan, first {args.locations} locations, dt 0.2 s; "
          f"serial poll {args.poll_hz:g} Hz, bridge status {args.status_hz:g} Hz")
    print(f"{'driver':<8} {'completed':>9} {'sim s':>6} {'wall s':>7} {'pauses':>6} {'track max':>10} "
          f"{'vs sim: n':>9} {'max deg':>8} {'rms deg':>8}")
    for name, run in runs.items():
        r = run.result
        err = r.tracking_errors(run.cell.prepared.path.dt)
        track = f"{units.rad_to_deg(np.abs(err).max()):.3f}" if len(err) else "-"
        d = run.diff
        vs = f"{d.n:>9d} {d.max_deg:8.3f} {d.rms_deg:8.3f}" if d else f"{'-':>9} {'-':>8} {'-':>8}"
        print(f"{name:<8} {str(r.completed):>9} {r.sim_time:6.1f} {r.wall_time:7.1f} {len(r.pauses):6d} "
              f"{track:>10} {vs}")
    print(f"(track max: executed minus planned a step before, deg; total {time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

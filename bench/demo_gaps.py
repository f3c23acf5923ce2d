"""`scancell demo` end to end: total wall time and the longest silent stretch.

Runs the demo as a subprocess, time-stamps every piece of output it writes (stdout
and stderr; a progress bar's carriage-return updates count as output) and prints the
total time and the longest gap between two outputs, with the line after it.  Aims:
total <= 60 s, no gap > 5 s; a verdict for each (PASS/FAIL), the CPU time of the
demo process (user + sys, its children included) beside the wall time, the load
average at the start and the end, and with ``--timeline FILE`` every output with its
time (to see where the time goes).

    .venv/bin/python bench/demo_gaps.py [--out out/demo_gaps] [--timeline FILE] [-- extra demo options]
"""

from __future__ import annotations

import argparse
import os
import selectors
import subprocess
import sys
import time


def run(cmd) -> tuple[float, list]:
    """(total seconds, [(time, text)]) of a command's output, pieces split at \\n / \\r."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    sel = selectors.DefaultSelector()
    for stream in (proc.stdout, proc.stderr):
        os.set_blocking(stream.fileno(), False)
        sel.register(stream, selectors.EVENT_READ)
    events, open_streams = [], 2
    while open_streams:
        for key, _ in sel.select():
            data = key.fileobj.read()
            if not data:
                sel.unregister(key.fileobj)
                open_streams -= 1
                continue
            now = time.perf_counter() - t0
            for piece in data.replace(b"\r", b"\n").split(b"\n"):
                if piece.strip():
                    events.append((now, piece.decode(errors="replace")))
    proc.wait()
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed (rc {proc.returncode}); last output: {events[-5:]}")
    return time.perf_counter() - t0, events


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/demo_gaps")
    ap.add_argument("--timeline", metavar="FILE", help="write every output line with its time to FILE")
    ap.add_argument("--max-total", type=float, default=60.0, help="aim for the total wall time (s, default 60)")
    ap.add_argument("--max-gap", type=float, default=5.0, help="aim for the longest silent stretch (s, default 5)")
    ap.add_argument("--strict", action="store_true", help="exit 1 when a verdict is FAIL")
    ap.add_argument("extra", nargs="*")
    args = ap.parse_args()
    cmd = [sys.executable, "-m", "scancell.cli", "demo", "--out", args.out, *args.extra]
    load0 = os.getloadavg()
    c0 = os.times()
    total, events = run(cmd)
    c1 = os.times()
    cpu = (c1.children_user - c0.children_user) + (c1.children_system - c0.children_system)
    load1 = os.getloadavg()
    times = [0.0] + [t for t, _ in events]
    gaps = [(times[i + 1] - times[i], i) for i in range(len(events))]
    worst, i = max(gaps)
    if args.timeline:
        with open(args.timeline, "w") as f:
            for (t, text), (gap, _) in zip(events, gaps):
                f.write(f"{t:7.2f} s (+{gap:5.2f})  {text}\n")
    print(f"demo: {total:.1f} s wall, CPU {cpu:.1f} s (user + sys), {len(events)} outputs; longest silent "
          f"stretch {worst:.1f} s at {times[i]:.1f}-{times[i + 1]:.1f} s, ended by: {events[i][1][:100]!r}")
    for gap, j in sorted(gaps, reverse=True)[1:4]:
        print(f"  next: {gap:.1f} s before {events[j][1][:80]!r}")
    # Where the time goes: from each "[k/n] ..." step line to the next (the last to the end).
    marks = [(t, text.split("]")[0] + "]") for t, text in events if text.startswith("[") and "/" in text.split("]")[0]]
    if marks:
        ends = [t for t, _ in marks[1:]] + [total]
        print("  steps: " + ", ".join(f"{name} {end - t:.1f} s" for (t, name), end in zip(marks, ends))
              + f" (before the first: {marks[0][0]:.1f} s)")
    print(f"  load average (1 min) {load0[0]:.2f} at the start, {load1[0]:.2f} at the end (2 cores here: "
          f"above ~1 the wall time is pessimistic)")
    ok_total, ok_gap = total <= args.max_total, worst <= args.max_gap
    print(f"verdict: total {total:.1f} s <= {args.max_total:g} s: {'PASS' if ok_total else 'FAIL'}; "
          f"longest silent stretch {worst:.1f} s <= {args.max_gap:g} s: {'PASS' if ok_gap else 'FAIL'}")
    return 1 if args.strict and not (ok_total and ok_gap) else 0


if __name__ == "__main__":
    sys.exit(main())

"""`scancell demo` end to end: total wall time and the longest silent stretch.

Runs the demo as a subprocess, time-stamps every piece of output it writes (stdout
and stderr; a progress bar's carriage-return updates count as output) and prints the
total time and the longest gap between two outputs, with the line after it.  Aims:
total <= 60 s, no gap > 5 s.

    .venv/bin/python bench/demo_gaps.py [--out out/demo_gaps] [-- extra demo options]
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
    ap.add_argument("extra", nargs="*")
    args = ap.parse_args()
    cmd = [sys.executable, "-m", "scancell.cli", "demo", "--out", args.out, *args.extra]
    total, events = run(cmd)
    times = [0.0] + [t for t, _ in events]
    gaps = [(times[i + 1] - times[i], i) for i in range(len(events))]
    worst, i = max(gaps)
    print(f"demo: {total:.1f} s wall (aim <= 60 s), {len(events)} outputs; longest silent stretch {worst:.1f} s "
          f"(aim <= 5 s) at {times[i]:.1f}-{times[i + 1]:.1f} s, ended by: {events[i][1][:100]!r}")
    for gap, j in sorted(gaps, reverse=True)[1:4]:
        print(f"  next: {gap:.1f} s before {events[j][1][:80]!r}")


if __name__ == "__main__":
    main()

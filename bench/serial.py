"""Rotary table benchmarks: firmware core speed, pty round trip, sustained command
rate, and the firmware's measured control figures.  Each line prints the measured
value, the aim and their ratio.

    .venv/bin/python bench/serial.py            # ~15 s
    .venv/bin/python bench/serial.py --quick    # ~5 s
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

# This file is bench/serial.py: keep its folder off the path so `import serial` is pyserial.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import numpy as np  # noqa: E402
import serial  # noqa: E402

from scancell.hardware import protocol as pr  # noqa: E402
from scancell.hardware.firmware import TableController, TableSim
from scancell.hardware.table_client import RotaryTableClient
from scancell.units import deg_to_rad, rad_to_deg


def line(name, value, unit, aim, better="higher"):
    ratio = value / aim if better == "higher" else aim / value
    ok = "ok" if ratio >= 1.0 else "MISSED"
    print(f"  {name:<44s} {value:12.3f} {unit:<8s} aim {'>=' if better == 'higher' else '<='} {aim:g}"
          f"   x{ratio:.2f} {ok}")


def bench_firmware(sim_seconds):
    print("firmware core (TableSim: controller + motor physics at 1 kHz, 2 substeps)")
    sim = TableSim()
    sim.command(pr.Command("S", deg_to_rad(60.0)))
    sim.command(pr.Command("A", deg_to_rad(120.0)))
    t0 = time.perf_counter()
    k = 0
    while sim.time < sim_seconds:
        sim.command(pr.Command("P", deg_to_rad(90.0 if k % 2 == 0 else -90.0)))  # keep it moving
        sim.run(1.0)
        k += 1
    wall = time.perf_counter() - t0
    line("simulated s per wall s (moving)", sim_seconds / wall, "x", 100.0)
    ctrl = TableController()
    s = ctrl.initial_state()
    ctrl.command(s, pr.Command("P", deg_to_rad(1e4)))
    n = 100_000
    counts = (np.arange(n) * 40).tolist()
    step = ctrl.step
    t0 = time.perf_counter()
    for c in counts:
        step(s, c)
    wall = time.perf_counter() - t0
    line("controller.step alone, per tick", wall / n * 1e6, "us", 10.0, better="lower")


def control_figures():
    """The firmware's control figures (docs/protocol.md "Motion"), as tests/test_hardware_firmware.py measures."""
    print("firmware control figures (P90 at S30 A60; 5 N m load step at t = 1.5 s)")
    sim = TableSim()
    sim.command(pr.Command("S", deg_to_rad(30.0)))
    sim.command(pr.Command("A", deg_to_rad(60.0)))
    sim.command(pr.Command("P", deg_to_rad(90.0)))
    rec = []
    for k in range(4500):
        sim.step()
        s = sim.state
        rec.append((sim.time, sim.plant.speed, s.v_ref, s.a_ref, sim.plant.angle, s.moving))
    t, v, vr, ar, x, moving = np.array(rec).T
    err = np.abs(rad_to_deg(v - vr))
    print(f"  cruise speed error max              {err[(t > 0.6) & (t < 2.9)].max():.3f} deg/s  (bound 0.15)")
    print(f"  ramp speed error max                {err[(ar != 0) & (t > 0.05)].max():.3f} deg/s  (bound 0.3)")
    print(f"  stop error |x - target|             {abs(rad_to_deg(x[-1]) - 90):.4f} deg    (bound 0.01)")
    print(f"  motion ended at                     {t[np.argmax(moving == 0)]:.3f} s     (profile end 3.5 s)")
    sim = TableSim()
    sim.command(pr.Command("P", deg_to_rad(90.0)))
    rec = []
    for k in range(2500):
        if k == 1500:
            sim.plant.load_torque = 5.0
        sim.step()
        rec.append((sim.time, sim.plant.speed, sim.state.v_ref))
    t, v, vr = np.array(rec).T
    err = np.abs(rad_to_deg(v - vr))
    after = t > 1.5
    bad = np.nonzero(after & (err > 0.2))[0]
    print(f"  load step: speed dip                {err[after].max():.3f} deg/s")
    print(f"  load step: back within 0.2 deg/s in {t[bad[-1]] - 1.5:.3f} s     (bound 0.1)")
    # Composite: P90 at S30 A60, at 1.2 s S15 + P-20 (reverse), at 2.5 s R40.
    sim = TableSim()
    accel = deg_to_rad(60.0)
    for c, val in (("S", 30.0), ("A", 60.0), ("P", 90.0)):
        sim.command(pr.Command(c, deg_to_rad(val)))
    rec = []
    for k in range(9000):
        if k == 1200:
            sim.command(pr.Command("S", deg_to_rad(15.0)))
            sim.command(pr.Command("P", deg_to_rad(-20.0)))
        if k == 2500:
            sim.command(pr.Command("R", deg_to_rad(40.0)))
        sim.step()
        rec.append((sim.plant.speed, sim.state.v_ref, sim.plant.angle))
    v, vr, x = np.array(rec).T
    vs = np.convolve(v, np.ones(10) / 10, mode="valid")[::10]
    print(f"  composite: max |dv_ref/dt| / A      {np.abs(np.diff(vr) / sim.dt).max() / accel:.6f}    (bound 1)")
    print(f"  composite: max |dv/dt| / A (10 ms)  {np.abs(np.diff(vs) / 0.01).max() / accel:.3f}       (bound 1.25)")
    print(f"  composite: final error              {abs(rad_to_deg(x[-1]) - 20.0):.4f} deg    (bound 0.01)")


def _start_emulator():
    proc = subprocess.Popen([sys.executable, "-m", "scancell.cli", "table-emulator"],
                            stdout=subprocess.PIPE, text=True)
    return proc, proc.stdout.readline().strip()


def bench_serial(n_rt, n_burst):
    print("serial over a pty (emulator in its own process, as on a real line)")
    proc, path = _start_emulator()
    try:
        with RotaryTableClient(path) as table:
            for _ in range(50):
                table.position()
            lat = np.empty(n_rt)
            for i in range(n_rt):
                t0 = time.perf_counter()
                table.position()
                lat[i] = time.perf_counter() - t0
            line("client H round trip, median", np.median(lat) * 1e3, "ms", 1.0, better="lower")
            line("client H round trip, p99", np.percentile(lat, 99) * 1e3, "ms", 5.0, better="lower")
            t0 = time.perf_counter()
            for i in range(n_rt):
                table.set_speed(deg_to_rad(10.0 + i % 50))
            line("client calls/s, one at a time (S)", n_rt / (time.perf_counter() - t0), "cmd/s", 1000.0)
        # Pipelined: windows of commands in flight, every reply checked.
        with serial.serial_for_url(path, timeout=2.0) as port:
            cmds = [b"H#%d\r" % (i % 256) if k == 0 else (b"S25.000\r", b"A90.000#7\r", b"L#8\r")[k - 1]
                    for i in range(n_burst // 4) for k in range(4)]
            want = [None, b"SK", b"AK#7", None] * (n_burst // 4)
            window = 64
            got = []
            buf = b""
            t0 = time.perf_counter()
            for i in range(0, len(cmds), window):
                chunk = cmds[i:i + window]
                port.write(b"".join(chunk))
                while buf.count(b"\r") < len(chunk):
                    data = port.read(max(1, port.in_waiting))
                    if not data:
                        break
                    buf += data
                lines = buf.split(b"\r")
                got += lines[:len(chunk)]
                buf = b"\r".join(lines[len(chunk):])
            wall = time.perf_counter() - t0
            lost = len(cmds) - len(got)
            wrong = sum(1 for w, g in zip(want, got)
                        if (g != w if w else not (pr.parse_reply(g) is not None
                                                  and isinstance(pr.parse_reply(g).reply, pr.PositionReply))))
            line(f"sustained cmd/s, pipelined ({len(cmds)} cmds)", len(cmds) / wall, "cmd/s", 1000.0)
            print(f"  lost replies {lost}, wrong replies {wrong}")
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer samples")
    a = ap.parse_args()
    q = a.quick
    bench_firmware(10.0 if q else 30.0)
    control_figures()
    bench_serial(500 if q else 3000, 4000 if q else 20000)


if __name__ == "__main__":
    main()

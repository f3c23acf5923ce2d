"""The AVR table firmware, measured in simavr: control-ISR cycles against the
16 000-cycle period, flash and RAM (avr-size, plus the stack's high-water mark),
simulation speed against the wall clock (and the Python core's, same physics), and
a long protocol fuzz (every reply checked against the documented model).

    python bench/avr.py                 # 10^5 fuzzed lines
    python bench/avr.py --lines 20000   # quicker

Figures on a shared, loaded machine are pessimistic for the speeds; the cycle
counts are simavr's (cycle-accurate for the AVR core), not wall time.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
# bench/ holds serial.py (a bench), which would shadow pyserial: drop the script's folder.
sys.path = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]
sys.path.insert(0, str(ROOT / "tests"))  # the AVR fuzz driver (tests/_avr_support.py)

from scancell.hardware import avr_table  # noqa: E402
from scancell.hardware.avr_table import ELF_PATH, F_CPU, AvrTableSim  # noqa: E402
from scancell.hardware.firmware import TableSim  # noqa: E402
from scancell.hardware import protocol as pr  # noqa: E402
from scancell.units import deg_to_rad  # noqa: E402

RAM_BYTES = 8192  # ATmega2560 SRAM
FLASH_BYTES = 262_144


def isr_cycles(scenarios) -> dict:
    """Per-tick control-ISR cycles (TCNT1 at the ISR's end: entry latency + body,
    nested UART interrupts included) over scenarios that run at top speed."""
    out = {}
    for name, lines, seconds, during in scenarios:
        sim = AvrTableSim()
        sim.send(b"".join(line + b"\r" for line in lines))
        cyc = []
        for i in range(round(seconds / sim.dt)):
            for t, line in during:
                if abs(i * sim.dt - t) < 0.5 * sim.dt:
                    sim.send(line + b"\r")
            sim.step()
            if sim.moving:
                cyc.append(sim.read("g_isr_cycles_last"))
        c = np.array(cyc)
        out[name] = dict(ticks=len(c), median=float(np.median(c)), p99=float(np.percentile(c, 99)),
                         worst=int(sim.read("g_isr_cycles_max")), mean=float(c.mean()),
                         overruns=sim.read("g_isr_overruns"))
        sim.close()
    return out


def memory() -> dict:
    """Flash/RAM from avr-size; the stack's high-water mark measured by painting the
    free RAM at the first tick and finding the lowest overwritten byte after a run."""
    text = subprocess.run(["avr-size", "-A", str(ELF_PATH)], capture_output=True, text=True, check=True).stdout
    sec = {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\.\w+)\s+(\d+)", text, re.M)}
    flash = sec.get(".text", 0) + sec.get(".data", 0)
    static_ram = sec.get(".data", 0) + sec.get(".bss", 0) + sec.get(".noinit", 0)
    nm = subprocess.run(["avr-nm", str(ELF_PATH)], capture_output=True, text=True, check=True).stdout
    end = int(re.search(r"^([0-9a-f]+) \w _end$", nm, re.M).group(1), 16) - 0x800000
    sim = AvrTableSim()
    fw = sim.fw
    sp = fw.stack_pointer
    fw.write_bytes(end, b"\xa5" * (sp - 32 - end))  # below the live stack, above the data
    # Exercise the deepest paths: motion planning while moving, replies, triggers, floods.
    sim.send(b"S90\rA720\rP720\r")
    sim.run(0.3)
    for k in range(50):
        sim.send(b"P%d.5#%d\rH#1\rL\rR-1.25\r" % (100 + k, k))
        sim.trigger()
        sim.run(0.02)
    sim.send(b"H\r" * 300 + b"X" * 300 + b"\r")
    sim.run(0.5)
    ram = fw.read_bytes(end, sp - 32 - end)
    untouched = len(ram) - len(ram.lstrip(b"\xa5"))
    stack_peak = fw.ramend + 1 - (end + untouched)
    sim.close()
    used = static_ram + stack_peak
    return dict(flash=flash, static_ram=static_ram, stack_peak=stack_peak, ram_used=used,
                ram_free_pct=100.0 * (RAM_BYTES - used) / RAM_BYTES)


def speed(seconds: float = 10.0) -> dict:
    """Simulated seconds per wall second: the AVR alone (no physics), the AVR with the
    plant (what the device and the comparisons run), the Python core with the same plant."""
    sim = AvrTableSim()
    sim.send(b"S90\rA720\rP720\r")
    t0 = time.perf_counter()
    sim.run(seconds)
    with_plant = seconds / (time.perf_counter() - t0)
    fw = sim.fw
    c = fw.cycle
    t0 = time.perf_counter()
    fw.run_until(c + int(seconds * F_CPU))
    alone = seconds / (time.perf_counter() - t0)
    sim.close()
    py = TableSim()
    py.command(pr.Command("S", deg_to_rad(90.0)))
    py.command(pr.Command("A", deg_to_rad(720.0)))
    py.command(pr.Command("P", deg_to_rad(720.0)))
    t0 = time.perf_counter()
    py.run(seconds)
    python = seconds / (time.perf_counter() - t0)
    return dict(avr_alone=alone, avr_with_plant=with_plant, python_core=python)


def fuzz(n: int, seed: int = 1) -> dict:
    from _avr_support import fuzz_lines, run_fuzz

    sim = AvrTableSim()
    items = fuzz_lines(n, seed)
    t0 = time.perf_counter()
    sim.send(b"P0#1\r")
    sim.run(0.01)
    sim.receive()
    with tqdm(total=n, desc="fuzzed lines", unit="line") as bar:
        run_fuzz(sim, items, progress=bar)
    wall = time.perf_counter() - t0
    res = dict(lines=n, bytes=sum(len(b) + len(t) for b, t in items), sim_s=sim.time, wall_s=wall,
               rx_dropped=sim.read("g_rx_dropped"), tx_dropped=sim.read("g_tx_dropped"),
               overruns=sim.read("g_isr_overruns"), isr_worst=sim.read("g_isr_cycles_max"))
    sim.close()
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lines", type=int, default=100_000, help="fuzzed protocol lines (default %(default)s)")
    ap.add_argument("--speed-seconds", type=float, default=10.0, help="simulated seconds for the speed runs")
    args = ap.parse_args(argv)
    problem = avr_table.build_or_problem()
    if problem:
        print(problem, file=sys.stderr)
        return 2
    period = avr_table.firmware_constants()["TICK_CYCLES"]

    scen = [
        ("cruise at 90 deg/s (S90 A720 P720)", [b"S90", b"A720", b"P720"], 8.5, []),
        ("re-planned every 50 ms at 90 deg/s", [b"S90", b"A720", b"P3600"], 3.0,
         [(0.2 + 0.05 * i, b"P%d" % (3600 - 7 * i)) for i in range(50)]),
        ("P90 S30 A60", [b"S30", b"A60", b"P90"], 3.6, []),
    ]
    print(f"control ISR, cycles per tick (period {period}; TCNT1 at the ISR's end), moving ticks only:")
    for name, r in isr_cycles(scen).items():
        print(f"  {name:40s} median {r['median']:6.0f} ({100 * r['median'] / period:4.1f} %)  "
              f"p99 {r['p99']:6.0f}  worst {r['worst']:6d} ({100 * r['worst'] / period:4.1f} %)  "
              f"mean CPU {100 * r['mean'] / period:4.1f} %  overruns {r['overruns']}  [{r['ticks']} ticks]")
    m = memory()
    print(f"flash {m['flash']} B of {FLASH_BYTES} ({100 * m['flash'] / FLASH_BYTES:.1f} %); RAM: static "
          f"{m['static_ram']} B + stack peak {m['stack_peak']} B = {m['ram_used']} B of {RAM_BYTES} "
          f"-> {m['ram_free_pct']:.1f} % free (need >= 30 %)")
    s = speed(args.speed_seconds)
    print(f"simulation speed (simulated s per wall s, P720 at 90 deg/s): AVR alone {s['avr_alone']:.1f}x, "
          f"AVR + plant {s['avr_with_plant']:.1f}x, Python core + plant {s['python_core']:.1f}x "
          f"(AVR+plant / Python = {s['avr_with_plant'] / s['python_core']:.2f}); need >= 2x real time")
    f = fuzz(args.lines)
    print(f"fuzz: {f['lines']} lines ({f['bytes']} bytes) all answered as documented in {f['sim_s']:.1f} s "
          f"simulated / {f['wall_s']:.1f} s wall; dropped rx {f['rx_dropped']} tx {f['tx_dropped']}, "
          f"ISR overruns {f['overruns']}, ISR worst {f['isr_worst']} cycles")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

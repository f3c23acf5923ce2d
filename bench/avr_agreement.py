"""The AVR C firmware (simavr) against the Python firmware core, side by side: the
same command sequences, load step and triggers on the same physics
(hardware/plant.py).  Prints the differences and writes
``docs/figures/avr_agreement.png`` (table speed of both, and the angle difference)
and ``docs/figures/avr_agreement.csv``.

    python bench/avr_agreement.py [--out docs/figures]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]  # bench/serial.py vs pyserial

from scancell.atomic import atomic_path  # noqa: E402
from scancell.hardware import avr_table  # noqa: E402
from scancell.hardware.avr_compare import side_by_side  # noqa: E402
from scancell.units import rad_to_deg  # noqa: E402

# (title, events, duration s, windows away from the ramps for the speed figure)
SCENARIOS = [
    ("P90 S30 A60", [(0.0, "send", b"S30"), (0.0, "send", b"A60"), (0.0, "send", b"P90")], 4.2, [(0.7, 2.9)]),
    ("P90, then P20 at 1.5 s", [(0.0, "send", b"P90"), (1.5, "send", b"P20")], 4.5, [(0.7, 1.5)]),
    ("P90, 5 N m load from 1.5 s", [(0.0, "send", b"P90"), (1.5, "load", 5.0)], 2.5, [(0.7, 1.5), (1.7, 2.5)]),
    ("P720 S90 A720", [(0.0, "send", b"S90"), (0.0, "send", b"A720"), (0.0, "send", b"P720")], 8.8, [(0.3, 7.9)]),
    ("P90 + 12 triggers", [(0.0, "send", b"P90")] + [(0.3 + 0.2371 * i, "trigger", None) for i in range(12)],
     3.3, [(0.7, 2.9)]),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures", help="folder for the PNG and CSV")
    args = ap.parse_args(argv)
    problem = avr_table.build_or_problem()
    if problem:
        print(problem, file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(SCENARIOS), figsize=(4.2 * len(SCENARIOS), 6.5), sharex="col")
    rows = []
    print(f"{'scenario':30s} {'max |dx| deg':>12s} {'max |dv| deg/s':>15s} {'|dv| off-ramp':>14s} {'latch dcounts':>13s}")
    for j, (title, events, duration, windows) in enumerate(SCENARIOS):
        a, p = side_by_side(events, duration)
        dx = rad_to_deg(a.angle - p.angle)
        dv = rad_to_deg(a.speed - p.speed)
        mask = np.zeros_like(a.t, dtype=bool)
        for lo, hi in windows:
            mask |= (a.t > lo) & (a.t < hi)
        lat = (np.abs(np.array(a.latched) - np.array(p.latched)).max()
               if a.latched and len(a.latched) == len(p.latched) else None)
        print(f"{title:30s} {np.abs(dx).max():12.5f} {np.abs(dv).max():15.3f} {np.abs(dv[mask]).max():14.3f} "
              f"{'' if lat is None else lat:>13}")
        rows.append((title, np.abs(dx).max(), np.abs(dv).max(), np.abs(dv[mask]).max(), -1 if lat is None else lat))
        ax = axes[0, j]
        ax.plot(p.t, rad_to_deg(p.speed), lw=2.0, color="0.6", label="Python core")
        ax.plot(a.t, rad_to_deg(a.speed), lw=0.8, color="C3", label="AVR firmware (simavr)")
        ax.set_title(title, fontsize=10)
        ax.set_ylabel("table speed (deg/s)") if j == 0 else None
        ax.legend(fontsize=7, loc="best")
        ax = axes[1, j]
        ax.plot(a.t, dx * 1000.0, lw=0.8, color="C0")
        ax.axhline(10.0, color="k", ls=":", lw=0.8)
        ax.axhline(-10.0, color="k", ls=":", lw=0.8)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("angle AVR - Python (mdeg)") if j == 0 else None
        for lo, hi in windows:
            axes[0, j].axvspan(lo, hi, color="C2", alpha=0.08)
    fig.suptitle("Table firmware: C on a simulated ATmega2560 vs the Python core, same plant "
                 "(dotted: the 0.01 deg bound; green: off-ramp windows of the 0.2 deg/s speed bound)", fontsize=10)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / "avr_agreement.png"
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=110)
    csv = args.out / "avr_agreement.csv"
    with atomic_path(csv) as tmp:
        with open(tmp, "w") as f:
            f.write("scenario,max_abs_dx_deg,max_abs_dv_deg_s,max_abs_dv_off_ramp_deg_s,max_latch_dcounts\n")
            for r in rows:
                f.write(f"{r[0]},{r[1]:.6f},{r[2]:.4f},{r[3]:.4f},{r[4]}\n")
    print(f"wrote {png} and {csv}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

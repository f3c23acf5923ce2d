"""Every planner on random cells of a third generator (``planning.random_cells``:
random maps, limits, weights and starts, never tuned on), with the invariants
checked: limits and Eq. 3-4 held, off black, the optimum found wherever another
planner plans and never above one, the cell-relaxation bound below it.  Prints each
cell, then the problems, and the median and worst ratio of each planner to the
optimum.  Exit status 1 when any invariant fails.

    .venv/bin/python bench/planner_sweep.py                 # 40 cells, seed 1
    .venv/bin/python bench/planner_sweep.py --cells 100 --seed 7
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from scancell.planning.random_cells import PLANNERS, check_cell, random_cell  # noqa: E402
from scancell.units import rad_to_deg  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", type=int, default=40, help="how many random cells (default 40)")
    ap.add_argument("--seed", type=int, default=1, help="first cell's seed (default 1)")
    args = ap.parse_args(argv)
    problems, ratios = [], {p: [] for p in PLANNERS if p != "optimum"}
    refusals = 0
    t_all = time.perf_counter()
    for k in range(args.cells):
        cell = random_cell(args.seed * 100_000 + k)
        t0 = time.perf_counter()
        r = check_cell(cell)
        lim, w = cell.limits, cell.weights
        txt = " ".join(f"{n} {v:.3f}" for n, v in r["costs"].items())
        print(f"{cell.name:28s} start {rad_to_deg(cell.omega0):6.1f} deg/s, {rad_to_deg(lim.omega_max):5.1f} deg/s {rad_to_deg(lim.accel_max):6.1f} deg/s^2 "
              f"k_a {w.k_a:5.2f} k_w {w.k_w:4.2f} c_pause {w.c_pause:6.1f} c_turn {w.c_turn:5.2f}: {txt} "
              f"({time.perf_counter() - t0:.1f} s)", flush=True)
        for n, e in r["errors"].items():
            print(f"    {n} refused: {e}")
            refusals += 1
        problems += [f"{cell.name}: {p}" for p in r["problems"]]
        if "optimum" in r["costs"]:
            for n in ratios:
                if n in r["costs"]:
                    ratios[n].append(r["costs"][n] / r["costs"]["optimum"])
    print(f"\n{args.cells} cells in {time.perf_counter() - t_all:.0f} s; {refusals} refusals (clear errors)")
    for n, v in ratios.items():
        if v:
            print(f"  {n:20s} / optimum: median {np.median(v):.4f}  worst {max(v):.4f}  ({len(v)} cells)")
    print(f"invariant problems: {len(problems)}")
    for p in problems:
        print("  " + p)
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Simulation speed of the whole default scan: simulated seconds per wall second.

One run: the default scenario (cylinder, helix, !SimTable with the 1 kHz firmware)
end to end, and beside it the plant alone (same model, same 1 ms step, no Python
systems) over the same simulated time, so the cost of the Python systems shows.

    .venv/bin/python bench/simulate.py [--max-locations N]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from scancell import units
from scancell.diagrams.builder import build_diagram
from scancell.diagrams.scenario import load_scenario
from scancell.diagrams.simulate import run_simulation

ROOT = Path(__file__).resolve().parents[1]


def plant_alone(seconds: float) -> float:
    from pydrake.all import AddMultibodyPlantSceneGraph, ConstantVectorSource, DiagramBuilder, Simulator

    from scancell.models.loader import add_scan_cell

    b = DiagramBuilder()
    plant, sg = AddMultibodyPlantSceneGraph(b, time_step=1e-3)
    inst = add_scan_cell(plant, "cylinder", collision=False)  # as in the scan diagram
    plant.Finalize()
    b.Connect(b.AddSystem(ConstantVectorSource(np.zeros(plant.num_actuators()))).get_output_port(),
              plant.get_actuation_input_port(inst.cell))
    sim = Simulator(b.Build())
    ctx = plant.GetMyContextFromRoot(sim.get_mutable_context())
    plant.SetPositions(ctx, np.r_[units.deg_to_rad([0, -90, 180, 0, 45, 0]), 0.0])
    t_run = min(seconds, 5.0)
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(t_run)
    return t_run / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-locations", type=int, default=0)
    args = ap.parse_args()
    scenario = load_scenario(scenario_name="Default", scenario_text=f"{{max_locations: {args.max_locations}}}")
    t0 = time.perf_counter()
    cell = build_diagram(scenario)
    t_build = time.perf_counter() - t0
    result = run_simulation(cell, progress=False)
    rate = result.sim_time / result.wall_time
    path = cell.prepared.path
    print(f"default scan: {len(path)} locations x {path.dt:g} s = {path.duration:g} s of scan "
          f"(diagram + map built in {t_build:.1f} s)")
    print(f"whole system (plant 1 ms + firmware 1 kHz + planner + arm + trigger): simulated {result.sim_time:.1f} s "
          f"in {result.wall_time:.1f} s wall = {rate:.2f}x real time (aim >= 5x); completed: {result.completed}")
    alone = plant_alone(result.sim_time)
    print(f"the plant alone, same step: {alone:.1f}x real time; whole system / plant alone = {rate / alone:.2f}")


if __name__ == "__main__":
    main()

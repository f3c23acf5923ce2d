"""Simulation speed of the whole default scan: simulated seconds per wall second.

One run: the default scenario (its scan plan, !SimTable with the 1 kHz firmware)
end to end without the laser probe and with it (the RgbdSensor render and the probe
model on every profile), and beside them the plant alone (the same plant config,
the same 1 ms step, no Python systems) over the same simulated time, so the cost of
the Python systems shows.  Wall and process CPU time are both printed (the machine
may be shared: its load average too).  ``bench/scan_simulate.py`` says where the time
goes.

    .venv/bin/python bench/simulate.py [--max-locations N]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from scancell import units
from scancell.diagrams.builder import build_diagram
from scancell.diagrams.scenario import load_scenario
from scancell.diagrams.simulate import run_simulation

AIM = 10.0  # with the probe, simulated seconds per wall second


def plant_alone(seconds: float, plant_config) -> float:
    from pydrake.multibody.plant import AddMultibodyPlant
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from scancell.models.loader import add_scan_cell

    b = DiagramBuilder()
    plant, _ = AddMultibodyPlant(plant_config, b)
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


def load() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-locations", type=int, default=0)
    args = ap.parse_args()
    scenario = load_scenario(scenario_name="Default", scenario_text=f"{{max_locations: {args.max_locations}}}")
    t0 = time.perf_counter()
    cell = build_diagram(scenario)
    t_build = time.perf_counter() - t0
    path = cell.prepared.path
    print(f"default scan: {len(path)} locations x {path.dt:g} s = {path.duration:g} s of scan "
          f"(diagram + map built in {t_build:.1f} s); {os.cpu_count()} CPUs, {load()}")
    rates = {}
    for probe in (False, True):
        if probe:
            cell = build_diagram(scenario, prepared=cell.prepared, probe=True)
        c0 = time.process_time()
        result = run_simulation(cell, progress=False)
        cpu = time.process_time() - c0
        rates[probe] = result.sim_time / result.wall_time
        extra = f", {len(cell.probe.profiles(result.context))} profiles" if probe else ""
        print(f"whole system {'with' if probe else 'without'} the probe (plant 1 ms + firmware 1 kHz + planner + arm "
              f"+ trigger{' + render + probe model' if probe else ''}): simulated {result.sim_time:.1f} s in "
              f"{result.wall_time:.1f} s wall = {rates[probe]:.2f}x real time ({result.sim_time / cpu:.2f}x per CPU "
              f"second){extra}; completed: {result.completed}  [{load()}]")
    verdict = "MET" if rates[True] >= AIM else "NOT met"
    print(f"aim: with the probe >= {AIM:g}x real time: {verdict} ({rates[True]:.2f}x)")
    alone = plant_alone(result.sim_time, scenario.plant_config)
    print(f"the plant alone, same config and step: {alone:.1f}x real time; whole system / plant alone = "
          f"{rates[False] / alone:.2f} without the probe, {rates[True] / alone:.2f} with it")


if __name__ == "__main__":
    main()

"""The default whole-part scan in the whole-cell simulation, with and without the
probe: simulated seconds per wall second (and per CPU second), the verdict against
the 10x aim, and where the time goes.

The default scan (the cylinder's passes joined by transfers, 6 mm steps) is planned
once; then the same plan is simulated in the scenario's diagram (plant 1 ms, table
firmware 1 kHz, online Ray Shooting, arm follower, trigger) without the probe and
with it (render + probe model per profile), ``--repeat`` times each (median and
worst printed).  Then, with the probe:

- a run with timers around the diagram's Python callbacks (no profiler), in ms per
  simulated second; the rest of the wall time is Drake's, split into the plant's
  own step (a plant-only run of the same config, ``bench/simulate.py``) and the
  rest (event dispatch, port evaluations, state copies, the calls into Python);
- a cProfile run (unless ``--no-profile``), its own time sorted into the same parts
  (cProfile inflates Python calls, so its shares lean toward Python).

The machine is shared: the load average is printed beside the figures, and the
process CPU time too (includes the renderer's threads).

    .venv/bin/python bench/scan_simulate.py [--locations N] [--repeat R] [--no-profile]
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import statistics
import time
from contextlib import contextmanager

AIM = 10.0  # simulated seconds per wall second, with the probe

# File (or function) name fragments -> the part of the diagram they belong to.
PARTS = (("table_firmware", "table firmware system"), ("hardware/firmware", "firmware core (PID, profile)"),
         ("hardware/plant", "firmware core (PID, profile)"),
         ("arm_follower", "arm follower (IK, gravity)"), ("diagrams/builder", "arm follower (IK, gravity)"),
         ("kinematics", "arm follower (IK, gravity)"), ("planner_system", "online planner"),
         ("ray_shooting", "online planner"), ("probe_model", "probe model"), ("point_cloud", "probe model"),
         ("diagrams/probe", "probe system"), ("alignment", "probe system"), ("probe_trigger", "trigger"),
         ("copy.py", "deep copies (context state)"))


def breakdown(stats: pstats.Stats):
    """(part, seconds) of own (tottime) time, the rest under AdvanceTo's C++; and the
    largest entries of what no part claims."""
    parts, other = {}, []
    for (file, line, func), (_, ncalls, tottime, _, _) in stats.stats.items():
        name = next((label for key, label in PARTS if key in file), None)
        if name is None and "AdvanceTo" in func:
            name = "C++ in AdvanceTo (plant, events)"
        elif name is None and func.startswith("<built-in method pydrake"):
            name = "pydrake calls from Python (port Evals: the render, ...)"
        elif name is None:
            name = "other Python / numpy"
            other.append((tottime, f"{file.split('/')[-1]}:{line} {func} ({ncalls} calls)"))
        parts[name] = parts.get(name, 0.0) + tottime
    return sorted(parts.items(), key=lambda kv: -kv[1]), sorted(other, reverse=True)[:5]


def timed_parts():
    """(class, method, label) of the diagram's Python callbacks, for PartTimers."""
    from scancell.diagrams import arm_follower, planner_system, probe, probe_trigger, table_firmware

    return ((probe.LaserProbe, "_depth_row", "probe render (RgbdSensor depth image, VTK)"),
            (probe.LaserProbe, "_complete", "probe model + profile (line of sight, incidence, noise)"),
            (table_firmware.TableFirmwareSystem, "_tick", "table firmware tick (1 kHz)"),
            (arm_follower.ArmFollower, "_update", "arm follower update (100 Hz: IK, gravity)"),
            (planner_system.RayShootingPlannerSystem, "_update", "online planner (5 Hz)"),
            (probe_trigger.ArmLatch, "_latch", "trigger arm latch"))


@contextmanager
def part_timers(acc: dict):
    """Wall time of each callback of ``timed_parts`` summed into acc[label] = [s, calls]
    (the class methods are wrapped while the diagram is built and run)."""
    saved = []
    for cls, name, label in timed_parts():
        f = getattr(cls, name)
        saved.append((cls, name, f))

        def wrapped(*a, _f=f, _label=label, **k):
            t0 = time.perf_counter()
            try:
                return _f(*a, **k)
            finally:
                slot = acc.setdefault(_label, [0.0, 0])
                slot[0] += time.perf_counter() - t0
                slot[1] += 1

        setattr(cls, name, wrapped)
    try:
        yield acc
    finally:
        for cls, name, f in saved:
            setattr(cls, name, f)


def load() -> str:
    return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--locations", type=int, default=0, help="only the first N locations of the joined path")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs of each kind (median and worst printed)")
    ap.add_argument("--no-profile", action="store_true", help="skip the cProfile run (its overhead inflates Python)")
    args = ap.parse_args()

    from scancell.diagrams import scanning as S
    from scancell.diagrams.builder import PreparedScan, build_diagram
    from scancell.diagrams.scenario import load_scenario
    from scancell.diagrams.simulate import run_simulation
    from scancell.planning import kinematics as K
    from scancell.planning.configuration_map import ConfigurationMap
    from scancell.planning.scan_paths import ScanPath
    from scancell.scanning.passes import propose_passes

    t0 = time.perf_counter()
    scenario = load_scenario(scenario_name="Default")
    planned = S.plan_scan(propose_passes("cylinder", step=0.006), n_angles=scenario.map_angles)
    path, cmap = planned.path, planned.cmap
    if args.locations:
        n = args.locations
        path = ScanPath(path.X_TP[:n], dt=path.dt, standoff=path.standoff, workpiece=path.workpiece)
        cmap = ConfigurationMap(values=cmap.values[:, :n], dt=cmap.dt, meta=dict(cmap.meta), path=path)
    q, _ = K.ik(K.flange_target(path.X_TP[0], planned.theta0))
    prepared = PreparedScan(path=path, cmap=cmap, theta0=planned.theta0, q0=q[K.ConfigFlags.parse(scenario.flags).branch])
    print(f"default whole-part scan: {len(path)} locations x {path.dt:g} s (planned in {time.perf_counter() - t0:.1f} s); "
          f"{os.cpu_count()} CPUs, {load()}")

    def run(probe: bool, profile=None):
        cell = build_diagram(scenario, prepared=prepared, probe=probe)
        c0 = time.process_time()
        if profile:
            profile.enable()
        result = run_simulation(cell, progress=False)
        if profile:
            profile.disable()
        cpu = time.process_time() - c0
        n_prof = len(cell.probe.profiles(result.context)) if probe else 0
        return result, cpu, n_prof

    rates = {}
    for probe in (False, True):
        walls, cpus = [], []
        for _ in range(max(1, args.repeat)):
            result, cpu, n_prof = run(probe)
            walls.append(result.wall_time)
            cpus.append(cpu)
        sim = result.sim_time
        w_med, w_max, c_med = statistics.median(walls), max(walls), statistics.median(cpus)
        rates[probe] = (sim / w_med, sim / w_max, sim / c_med)
        print(f"  {'with' if probe else 'without'} the probe: simulated {sim:.1f} s in {w_med:.2f} s wall "
              f"(worst {w_max:.2f} s of {len(walls)}), {c_med:.2f} s CPU = {sim / w_med:.2f}x real time "
              f"(worst {sim / w_max:.2f}x; per CPU second {sim / c_med:.2f}x)"
              + (f", {n_prof} profiles" if probe else "") + ("" if result.completed else " NOT completed")
              + f"  [{load()}]")
    wall_rate, worst_rate, cpu_rate = rates[True]
    verdict = "MET" if wall_rate >= AIM else ("met per CPU second only (machine shared)" if cpu_rate >= AIM else "NOT met")
    print(f"aim: with the probe >= {AIM:g}x real time: {verdict} (median {wall_rate:.2f}x wall, {cpu_rate:.2f}x CPU); "
          f"probe cost: without / with = {rates[False][0] / wall_rate:.2f}")

    # Where the time goes, without a profiler: timers around the Python callbacks.
    acc: dict = {}
    with part_timers(acc):
        result, cpu, _ = run(True)
    sim, wall = result.sim_time, result.wall_time
    print(f"  where the probed run's {wall:.2f} s wall went (timers, no profiler; ms per simulated second):")
    python = 0.0
    for label, (sec, calls) in sorted(acc.items(), key=lambda kv: -kv[1][0]):
        python += sec
        print(f"    {label:<58} {sec / sim * 1e3:6.1f} ms/s  {sec / wall:5.1%}  ({calls} calls, {sec / calls * 1e6:6.1f} us each)")
    rest = wall - python
    # The plant's own step, from a plant-only run of the same config and step
    # (bench/simulate.py), and what is left: Drake's event dispatch, port
    # evaluations, state copies and the pybind11 calls into the Python callbacks.
    from simulate import plant_alone

    plant = min(sim / plant_alone(sim, scenario.plant_config), rest)
    print(f"    {'Drake: the plant step alone (plant-only run, same config)':<58} {plant / sim * 1e3:6.1f} ms/s  "
          f"{plant / wall:5.1%}")
    print(f"    {'Drake: events, ports, state copies, calls into Python':<58} {(rest - plant) / sim * 1e3:6.1f} ms/s  "
          f"{(rest - plant) / wall:5.1%}")
    print(f"    {'total':<58} {wall / sim * 1e3:6.1f} ms/s  (aim: {1e3 / AIM:.0f} ms/s)  [{load()}]")

    if not args.no_profile:
        prof = cProfile.Profile()
        result, cpu, _ = run(True, prof)
        stats = pstats.Stats(prof)
        print(f"  cProfile of a probed run ({result.wall_time:.2f} s wall under the profiler), own time:")
        parts, other = breakdown(stats)
        for part, sec in parts:
            print(f"    {part:<58} {sec:6.2f} s  {sec / result.wall_time:5.1%}")
        print("    largest of 'other': " + "; ".join(f"{name} {sec:.2f} s" for sec, name in other))


if __name__ == "__main__":
    main()

"""The default whole-part scan in the whole-cell simulation, with and without the
probe: simulated seconds per wall second, and where the wall time goes.

The default scan (the cylinder's passes joined by transfers, 6 mm steps) is planned
once; then the same plan is simulated twice in the scenario's diagram (plant 1 ms,
table firmware 1 kHz, online Ray Shooting, arm follower, trigger): with the laser
probe (render + probe model per profile) and without it.  A profile of the probed
run sorts its wall time into the diagram's parts.

    .venv/bin/python bench/scan_simulate.py [--locations N] [--no-profile]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

# File (or function) name fragments -> the part of the diagram they belong to.
PARTS = (("table_firmware", "table firmware system"), ("hardware/firmware", "firmware core (PID, profile)"),
         ("arm_follower", "arm follower (IK, gravity)"), ("planner_system", "online planner"),
         ("ray_shooting", "online planner"), ("probe_model", "probe model"), ("point_cloud", "probe model"),
         ("diagrams/probe", "probe system"), ("alignment", "probe system"), ("probe_trigger", "trigger"),
         ("copy.py", "deep copies (context state)"))


def breakdown(stats: pstats.Stats, total: float) -> list:
    """(part, seconds) of own (tottime) wall time, the rest under AdvanceTo's C++."""
    parts = {}
    for (file, _, func), (_, _, tottime, _, _) in stats.stats.items():
        name = next((label for key, label in PARTS if key in file), None)
        if name is None:
            name = "C++ in AdvanceTo (plant, render, events)" if "AdvanceTo" in func else "other Python / numpy"
        parts[name] = parts.get(name, 0.0) + tottime
    return sorted(parts.items(), key=lambda kv: -kv[1])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--locations", type=int, default=0, help="only the first N locations of the joined path")
    ap.add_argument("--no-profile", action="store_true", help="no cProfile (its overhead is ~10-20 %%)")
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
    print(f"default whole-part scan: {len(path)} locations x {path.dt:g} s (planned in {time.perf_counter() - t0:.1f} s)")
    rates = {}
    for probe in (False, True):
        cell = build_diagram(scenario, prepared=prepared, probe=probe)
        prof = cProfile.Profile() if (probe and not args.no_profile) else None
        if prof:
            prof.enable()
        result = run_simulation(cell, progress=False)
        if prof:
            prof.disable()
        rates[probe] = result.sim_time / result.wall_time
        n_prof = len(cell.probe.profiles(result.context)) if probe else 0
        print(f"  {'with' if probe else 'without'} the probe: simulated {result.sim_time:.1f} s in {result.wall_time:.1f} s "
              f"= {rates[probe]:.2f}x real time (aim >= 10x with the probe)"
              + (f", {n_prof} profiles" if probe else "") + ("" if result.completed else " NOT completed"))
        if prof:
            stats = pstats.Stats(prof)
            print(f"  where the probed run's {result.wall_time:.1f} s went (cProfile, own time):")
            for part, sec in breakdown(stats, result.wall_time):
                print(f"    {part:<42} {sec:6.2f} s  {sec / result.wall_time:5.1%}")
    print(f"probe cost: without / with = {rates[False] / rates[True]:.2f}")


if __name__ == "__main__":
    main()

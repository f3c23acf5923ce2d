"""``scancell scan [--scenario-name NAME] --out DIR``: scan the workpiece with the simulated
laser probe and report what the cloud is worth.

By default the whole cell is simulated (the scenario's diagram with the probe: arm
servo, table firmware, planner, trigger and latches); ``--kinematic`` instead puts
the arm at the IK of each location at the Ray Shooting plan's table angle (no
dynamics, one acquisition per location, seconds).  Writes the cloud as PLY + NPZ, a
PNG, and a summary (printed and as JSON/TXT): distances to the rendered and the
ideal surface (RMS, p99, max), coverage, latched vs un-latched (table angle read
one acquisition period later) alignment.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def simulate_scan(scenario, progress: bool = True):
    """Runs the scenario's diagram with the probe; a ScanRun with the profiles and
    the true table angle at each acquisition (from the state log)."""
    from scancell.diagrams.builder import build_diagram
    from scancell.scanning.evaluation import ScanRun
    from scancell.diagrams.simulate import run_simulation

    cell = build_diagram(scenario, probe=True)
    result = run_simulation(cell, progress=progress)
    profiles = cell.probe.profiles(result.context)
    theta_true = np.interp([p.time for p in profiles], result.t, result.theta)
    run = ScanRun(profiles, scenario.workpiece, None, None,
                  {"sim_wall_s": result.wall_time, "sim_time_s": result.sim_time}, theta_true=theta_true)
    return run, cell


def kinematic_run(scenario, progress: bool = False):
    from scancell.diagrams.builder import prepare_scan
    from scancell.diagrams.probe import LaserProbeConfig
    from scancell.diagrams.scanning import kinematic_scan
    from scancell.planning.ray_shooting import plan_ray_shooting

    prepared = prepare_scan(scenario, progress=progress)
    traj = plan_ray_shooting(prepared.cmap, prepared.theta0, 0.0)
    config = LaserProbeConfig(acquisition_period=1.0 / scenario.trigger_hz)
    return kinematic_scan(scenario.workpiece, prepared.path, traj.theta, traj.omega, traj.accel, config,
                          flags=scenario.flags), config


def run(args) -> int:
    from scancell.diagrams.cli import scenario_from_args
    from scancell.scanning.evaluation import evaluate, summary_lines, write_outputs

    scenario = scenario_from_args(args)
    out = Path(args.out)
    t0 = time.perf_counter()
    if args.adaptive:
        return run_adaptive(scenario, out)
    if args.kinematic:
        scan, config = kinematic_run(scenario)
        mode = "kinematic scan (arm at the IK of each location, Ray Shooting table angles)"
    else:
        scan, cell = simulate_scan(scenario, progress=not args.quiet)
        config = cell.probe.config
        # Scanned side: the locations of the path (the whole path was visited).
        scan.path = cell.prepared.path
        mode = f"simulation ({scan.timing['sim_time_s']:.1f} s simulated in {scan.timing['sim_wall_s']:.1f} s)"
    if not scan.profiles:
        raise ValueError("the scan produced no profiles (nothing was in the probe's range)")
    res = evaluate(scan, config.line)
    lines = [f"scan: {mode}, {time.perf_counter() - t0:.1f} s"] + summary_lines(res)
    print("\n".join(lines))
    files = write_outputs(res, out, stem="cloud", extra_lines=lines[:1])
    print("wrote:")
    for f in files:
        print(f"  {f}")
    return 0


def run_adaptive(scenario, out: Path) -> int:
    """The scenario's path as the predefined pass, then one adaptive round (kinematic)."""
    from scancell.diagrams.builder import scan_path_of
    from scancell.diagrams.probe import LaserProbeConfig
    from scancell.diagrams.scanning import adaptive_scan
    from scancell.scanning.evaluation import plot_cloud

    t0 = time.perf_counter()
    res = adaptive_scan(scenario.workpiece, scan_path_of(scenario),
                        LaserProbeConfig(acquisition_period=1.0 / scenario.trigger_hz, periodic=False))
    print(f"adaptive scan of {scenario.workpiece} ({time.perf_counter() - t0:.1f} s): predefined pass "
          f"{len(scan_path_of(scenario))} locations -> coverage of the part (all but the bottom) {res['before']:.1%}; "
          f"{res['regions']} missed regions -> {res['new_locations']} new reachable locations, "
          f"{res.get('scanned_new', 0)} scanned -> coverage {res['after']:.1%} "
          f"(+{100 * (res['after'] - res['before']):.1f} points)")
    if "cloud" in res:
        out.mkdir(parents=True, exist_ok=True)
        files = [res["cloud"].write_ply(out / "cloud_adaptive.ply"), res["cloud"].save_npz(out / "cloud_adaptive.npz"),
                 plot_cloud(res["cloud_before"], out / "cloud_predefined.png", title="predefined pass"),
                 plot_cloud(res["cloud"], out / "cloud_adaptive.png", title="predefined + adaptive")]
        print("wrote:\n" + "\n".join(f"  {f}" for f in files))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scan", help="scan the workpiece with the simulated laser probe: point cloud, accuracy, coverage",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    from scancell.diagrams.cli import add_scenario_arguments

    add_scenario_arguments(p, overrides=("max_locations", "table_url"))
    p.add_argument("--out", default="out/scan", metavar="DIR", help="output folder (default out/scan)")
    p.add_argument("--kinematic", action="store_true", help="no dynamics: the arm at the IK of each location")
    p.add_argument("--adaptive", action="store_true",
                   help="the scenario's path as the predefined pass, then an adaptive round (kinematic): coverage before/after")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run)

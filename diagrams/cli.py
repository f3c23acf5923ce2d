"""``scancell simulate``: a scenario run end to end in the Drake diagram."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from scancell import units
from scancell.atomic import write_text


def simulate_command(args) -> int:
    from scancell.diagrams.builder import build_diagram
    from scancell.diagrams.scenario import load_scenario
    from scancell.diagrams.simulate import check_trajectory, run_simulation, write_outputs

    scenario = load_scenario(args.scenario)
    if args.max_locations is not None:
        scenario.max_locations = args.max_locations
    if args.table_url:
        from scancell.diagrams.scenario import SerialTable

        if not isinstance(scenario.table, SerialTable):
            raise ValueError(f"--table-url needs a !SerialTable scenario; {args.scenario} has "
                             f"!{type(scenario.table).__name__}")
        scenario.table.url = args.table_url
    out = Path(args.out)
    meshcat = None
    if args.meshcat or args.html or scenario.meshcat:
        from pydrake.geometry import Meshcat, MeshcatParams

        meshcat = Meshcat(MeshcatParams(host="localhost"))
        if args.meshcat or scenario.meshcat:
            print(f"meshcat: {meshcat.web_url()}")
    print(f"scenario {args.scenario}: {scenario.workpiece} workpiece, {type(scenario.table).__name__}")
    cell = build_diagram(scenario, meshcat=meshcat, progress=not args.quiet)
    path, cmap = cell.prepared.path, cell.prepared.cmap
    print(f"scan path: {len(path)} locations at dt {path.dt:g} s ({path.duration:g} s); "
          f"map {cmap.n_angles} x {cmap.n_locations}, free {cmap.free_fraction():.0%}; "
          f"start at {units.rad_to_deg(cell.prepared.theta0):.1f} deg")
    if args.html:
        cell.visualizer.StartRecording()
    result = run_simulation(cell, duration=args.duration, progress=not args.quiet)
    files = write_outputs(cell, result, out)
    if args.html:
        cell.visualizer.StopRecording()
        cell.visualizer.PublishRecording()
        html = Path(args.html)
        html.parent.mkdir(parents=True, exist_ok=True)
        write_text(html, meshcat.StaticHtml())
        files.append(html)
    err = result.tracking_errors(path.dt)
    print(f"simulated {result.sim_time:.1f} s in {result.wall_time:.1f} s ({result.sim_time / result.wall_time:.1f}x real time); "
          f"scan {'completed' if result.completed else 'NOT completed'}, pauses {len(result.pauses)}, "
          f"IK holds {result.ik_failures}")
    if len(err):
        print(f"table tracking (executed vs planned at each step): max {units.rad_to_deg(np.abs(err).max()):.3f} deg, "
              f"RMS {units.rad_to_deg(math.sqrt(np.mean(err ** 2))):.3f} deg over {len(err)} steps")
    if not args.no_check:
        chk = check_trajectory(cell, result)
        print(f"logged trajectory ({chk.n_samples} samples): min clearance {chk.min_clearance * 1e3:.1f} mm "
              f"(at t = {chk.worst_sample_time:.2f} s), smallest joint-limit margin "
              f"{units.rad_to_deg(chk.joint_margin.min()):.1f} deg: {'OK' if chk.ok else 'VIOLATED'}")
    for f in files:
        print(f"wrote {f}")
    if meshcat is not None and (args.meshcat or scenario.meshcat) and not args.no_wait:
        try:
            input(f"meshcat is serving the scene at {meshcat.web_url()}; press Enter to quit ")
        except EOFError:  # no terminal (a script, CI): nothing to wait for
            pass
    return 0 if result.completed else 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate", help="run a scenario in the whole-system Drake diagram (sim, serial or LCM table)",
        description=("Build the diagram of a scenario (YAML: workpiece, scan pattern, planner, table driver "
                     "!SimTable / !SerialTable / !LcmTable), simulate the whole scan, and write the executed "
                     "table and arm trajectories (CSV, NPZ), planned vs executed plots (PNG) and optionally "
                     "a self-contained Meshcat HTML recording."))
    p.add_argument("--scenario", required=True, metavar="FILE", help="scenario YAML (see scenarios/)")
    p.add_argument("--out", default="out/simulate", metavar="DIR", help="output folder (default out/simulate)")
    p.add_argument("--meshcat", action="store_true", help="serve the scene live in Meshcat on localhost")
    p.add_argument("--html", metavar="FILE", help="write a self-contained Meshcat recording (HTML)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="simulate at most S seconds")
    p.add_argument("--max-locations", type=int, default=None, metavar="N", help="scan only the first N locations")
    p.add_argument("--table-url", metavar="URL",
                   help="the serial table's URL for a !SerialTable scenario (e.g. the /dev/pts/N that "
                        "'scancell table-emulator' prints)")
    p.add_argument("--no-check", action="store_true", help="skip the clearance check of the logged trajectory")
    p.add_argument("--no-wait", action="store_true", help="with --meshcat: do not wait for Enter at the end")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=simulate_command)

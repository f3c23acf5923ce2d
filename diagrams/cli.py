"""``scancell simulate``: a scenario run end to end in the Drake diagram."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from scancell import units


# -- scenarios on the command line ---------------------------------------------------------


def add_scenario_arguments(p: argparse.ArgumentParser, overrides=("max_locations", "duration", "table_url")) -> None:
    """The scenario options every scenario-running command has (hardware_sim style)."""
    g = p.add_argument_group("scenario (default: the named scenario Default of the packaged scenarios/scancell.yaml)")
    g.add_argument("--scenario-file", metavar="FILE",
                   help="a YAML file of named scenarios (default: the packaged scenarios/scancell.yaml)")
    g.add_argument("--scenario-name", metavar="NAME", help="which scenario of the file (default Default)")
    g.add_argument("--scenario-text", metavar="YAML", action="append", default=None,
                   help="a YAML/JSON fragment merged on top, e.g. '{max_locations: 40}' (repeatable)")
    g.add_argument("--scenario", metavar="FILE", help="a one-scenario YAML file (its fields at the top level)")
    if "max_locations" in overrides:
        g.add_argument("--max-locations", type=int, metavar="N",
                       help="scan only the first N locations (sugar for --scenario-text '{max_locations: N}')")
    if "duration" in overrides:
        g.add_argument("--duration", type=float, metavar="S",
                       help="simulate at most S seconds (sugar for --scenario-text '{duration_s: S}')")
    if "table_url" in overrides:
        g.add_argument("--table-url", metavar="URL",
                       help="the serial table's URL for a !SerialTable scenario, e.g. the /dev/pts/N that "
                            "'scancell table-emulator' prints (sugar for --scenario-text "
                            "'{table: !SerialTable {url: URL}}')")


def _yaml_scalar(value) -> str:
    import json

    return json.dumps(value)  # JSON scalars are YAML scalars, quoted where needed


def scenario_from_args(args):
    """The checked scenario the options name; every override goes through the same
    YAML merge and validation as --scenario-text (a bad value names its field)."""
    from scancell.diagrams.scenario import SerialTable, load_scenario

    if args.scenario and (args.scenario_file or args.scenario_name):
        raise ValueError("--scenario FILE is a one-scenario file: use it without --scenario-file/--scenario-name")
    texts = list(args.scenario_text or [])
    if getattr(args, "max_locations", None) is not None:
        texts.append(f"{{max_locations: {_yaml_scalar(args.max_locations)}}}")
    if getattr(args, "duration", None) is not None:
        texts.append(f"{{duration_s: {_yaml_scalar(args.duration)}}}")
    table_url = getattr(args, "table_url", None)
    if args.scenario:
        scenario = load_scenario(args.scenario)
    else:
        scenario = load_scenario(args.scenario_file, scenario_name=args.scenario_name or "Default")
    if table_url:
        if not isinstance(scenario.table, SerialTable):
            raise ValueError(f"--table-url needs a !SerialTable scenario; this one has !{type(scenario.table).__name__}")
        texts.append(f"{{table: !SerialTable {{url: {_yaml_scalar(table_url)}}}}}")
    if texts:
        from scancell.diagrams.scenario import scenario_to_yaml

        base = scenario_to_yaml(scenario)
        for text in texts:
            scenario = load_scenario(data=base, scenario_text=text, source=scenario_label(args))
            base = scenario_to_yaml(scenario)
    return scenario


def scenario_label(args) -> str:
    if args.scenario:
        return args.scenario
    return f"{args.scenario_name or 'Default'}" + (f" of {args.scenario_file}" if args.scenario_file else "")


def firmware_error_lines(cell, result) -> list:
    """Each command the table refused (the simulated firmware's own record), named."""
    errors = getattr(result, "firmware_error_log", ()) or ()
    return [f"table refused {cmd} at t = {t:.3f} s: E{code} ({name})" for t, cmd, code, name in errors]


# -- simulate ----------------------------------------------------------------------------------


def simulate_command(args) -> int:
    from scancell.atomic import run_folder
    from scancell.diagrams.builder import build_diagram
    from scancell.diagrams.simulate import check_trajectory, run_simulation, write_outputs

    scenario = scenario_from_args(args)
    out = Path(args.out)
    meshcat = None
    if args.meshcat or args.html:
        from scancell.diagrams.scan_visualizer import make_meshcat

        meshcat = make_meshcat(serve=args.meshcat)  # quiet when it only records
        if args.meshcat:
            print(f"meshcat: {meshcat.web_url()}")
    print(f"scenario {scenario_label(args)}: {scenario.workpiece} workpiece, !{type(scenario.table).__name__}, "
          f"planner !{type(scenario.planner).__name__}")
    cell = build_diagram(scenario, meshcat=meshcat, progress=not args.quiet)
    path, cmap = cell.prepared.path, cell.prepared.cmap
    print(f"scan path: {len(path)} locations at dt {path.dt:g} s ({path.duration:g} s); "
          f"map {cmap.n_angles} x {cmap.n_locations}, free {cmap.free_fraction():.0%}; "
          f"start at {units.rad_to_deg(cell.prepared.theta0):.1f} deg")
    if args.html:
        from scancell.diagrams.scan_visualizer import start_recording, write_recording

        start_recording(cell, live=args.meshcat)
    result = run_simulation(cell, progress=not args.quiet)  # duration: scenario.duration_s
    with run_folder(out) as run:  # a fresh folder, swapped in whole at the end
        files = [out / f.name for f in write_outputs(cell, result, run.staging)]
    if args.html:
        html = Path(args.html)
        html.parent.mkdir(parents=True, exist_ok=True)
        write_recording(cell, html)
        files.append(html)
    err = result.tracking_errors(path.dt)
    print(f"simulated {result.sim_time:.1f} s in {result.wall_time:.1f} s ({result.sim_time / result.wall_time:.1f}x real time); "
          f"scan {'completed' if result.completed else 'NOT completed'}, pauses {len(result.pauses)}, "
          f"IK holds {result.ik_failures}")
    for line in firmware_error_lines(cell, result):
        print(line)
    if len(err):
        print(f"table tracking (executed vs planned at each step): max {units.rad_to_deg(np.abs(err).max()):.3f} deg, "
              f"RMS {units.rad_to_deg(math.sqrt(np.mean(err ** 2))):.3f} deg over {len(err)} steps")
    checks = []
    if not args.no_check:
        from scancell.diagrams.scan_cli import check_lines

        checks.append(("simulated run", check_trajectory(cell, result)))
        print("\n".join(check_lines(checks)))
    for f in files:
        print(f"wrote {f}")
    if meshcat is not None and args.meshcat and not args.no_wait:
        try:
            input(f"meshcat is serving the scene at {meshcat.web_url()}; press Enter to quit ")
        except EOFError:  # no terminal (a script, CI): nothing to wait for
            pass
    if not result.completed:
        return 1
    from scancell.diagrams.scan_cli import check_status

    return check_status(checks)


def register(sub: argparse._SubParsersAction) -> None:
    """The diagrams room's commands: simulate, scan, table-bridge."""
    from scancell.diagrams import scan_cli, table_bridge_cli

    p = sub.add_parser(
        "simulate", help="run a scenario in the whole-system Drake diagram (sim, serial or LCM table)",
        description=("Build the diagram of a scenario (named scenarios in YAML: workpiece, scan pattern, planner, "
                     "table driver !SimTable / !SerialTable / !LcmTable), simulate the whole scan, and write the "
                     "executed table and arm trajectories (CSV, NPZ), planned vs executed plots (PNG) and "
                     "optionally a self-contained Meshcat HTML recording."))
    add_scenario_arguments(p)
    p.add_argument("--out", default="out/simulate", metavar="DIR",
                   help="output folder, replaced whole by this run (default out/simulate)")
    p.add_argument("--meshcat", action="store_true", help="serve the scene live in Meshcat on localhost")
    p.add_argument("--html", metavar="FILE", help="write a self-contained Meshcat recording (HTML)")
    p.add_argument("--no-check", action="store_true", help="skip the check of the logged trajectory (joint limits and speeds, required clearances; "
                        "a failed check exits with status 3)")
    p.add_argument("--no-wait", action="store_true", help="with --meshcat: do not wait for Enter at the end")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=simulate_command)
    scan_cli.register(sub)
    table_bridge_cli.register(sub)

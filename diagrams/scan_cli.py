"""``scancell scan [--scenario-name NAME] --out DIR``: scan the workpiece with the simulated
laser probe and report what the cloud is worth.

The scan is the scenario's ``scan_plan``: the Default scenario's is the whole part
(``!WholePart``: the workpiece's passes joined by transfers, planned as one), a
``!SinglePath`` scenario scans its one path.  By default the whole cell is simulated
(the scenario's diagram with the probe: arm servo, table firmware, planner, trigger
and latches); ``--kinematic`` instead puts
the arm at the IK of each location at the Ray Shooting plan's table angle (no
dynamics, one acquisition per location, seconds).  Writes the cloud as PLY + NPZ, a
PNG, and a summary (printed and as JSON/TXT): distances to the rendered and the
ideal surface (RMS, p99, max), coverage, latched vs un-latched (table angle read
one acquisition period later) alignment.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import time
from pathlib import Path

import numpy as np


def simulate_scan(scenario, progress: bool = True, meshcat=None, html=None, live: bool = False):
    """Runs the scenario's diagram with the probe: (ScanRun with the profiles and the
    true table angle at each acquisition (from the state log), cell, SimulationResult).  With a ``meshcat``
    the scan is drawn (path, laser, growing cloud): ``live``, someone watches it
    served; ``html``: also recorded into that file."""
    from scancell.diagrams.builder import build_diagram
    from scancell.scanning.evaluation import ScanRun
    from scancell.diagrams.simulate import run_simulation

    cell = build_diagram(scenario, probe=True, meshcat=meshcat)
    if html:
        from scancell.diagrams.scan_visualizer import start_recording

        start_recording(cell, live=live)
    result = run_simulation(cell, progress=progress)
    if html:
        from scancell.diagrams.scan_visualizer import write_recording

        write_recording(cell, html)
    profiles = cell.probe.profiles(result.context)
    theta_true = np.interp([p.time for p in profiles], result.t, result.theta)
    prep = cell.prepared
    # The scanned side: the locations of the path (the whole path was visited).
    run = ScanRun(profiles, scenario.workpiece, prep.path, None,
                  {"sim_wall_s": result.wall_time, "sim_time_s": result.sim_time}, theta_true=theta_true,
                  labels=prep.labels, pass_names=prep.pass_names)
    return run, cell, result


def kinematic_run(scenario, progress: bool = False):
    from scancell.diagrams.builder import prepare_scan
    from scancell.diagrams.probe import LaserProbeConfig
    from scancell.diagrams.scanning import kinematic_scan
    from scancell.planning.ray_shooting import plan_ray_shooting

    if scenario.whole_part and scenario.scan_plan.step_mm > KINEMATIC_STEP_MM:
        # One profile per location: the passes need locations closer than the simulation's.
        scenario = dc.replace(scenario, scan_plan=dc.replace(scenario.scan_plan, step_mm=KINEMATIC_STEP_MM))
    prepared = prepare_scan(scenario, progress=progress)
    traj = plan_ray_shooting(prepared.cmap, prepared.theta0, 0.0)
    config = LaserProbeConfig(acquisition_period=1.0 / scenario.trigger_hz)
    run = kinematic_scan(scenario.workpiece, prepared.path, traj.theta, traj.omega, traj.accel, config,
                         layout=scenario.cell_layout, flags=scenario.flags)
    run.labels, run.pass_names = prepared.labels, prepared.pass_names
    return run, config


def run(args) -> int:
    from scancell.diagrams.cli import scenario_from_args
    from scancell.scanning.evaluation import evaluate, summary_lines, write_outputs

    scenario = scenario_from_args(args)
    out = Path(args.out)
    t0 = time.perf_counter()
    rounds = scenario.scan_plan.adaptive_rounds if scenario.whole_part else 0
    if (args.adaptive or rounds) and not args.kinematic:
        return run_adaptive(scenario, out, quiet=args.quiet, max_rounds=rounds or ADAPTIVE_ROUNDS)
    checks = []  # (label, TrajectoryCheck) of the simulated run
    if args.kinematic:
        scan, config = kinematic_run(scenario)
        mode = "kinematic scan (arm at the IK of each location, Ray Shooting table angles)"
    else:
        meshcat = None
        if args.meshcat or args.html:
            from scancell.diagrams.scan_visualizer import make_meshcat

            meshcat = make_meshcat(serve=args.meshcat)
            if args.meshcat:
                print(f"meshcat: {meshcat.web_url()}")
        scan, cell, result = simulate_scan(scenario, progress=not args.quiet, meshcat=meshcat, html=args.html,
                                        live=args.meshcat)
        config = cell.probe.config
        mode = f"simulation ({scan.timing['sim_time_s']:.1f} s simulated in {scan.timing['sim_wall_s']:.1f} s)"
        from scancell.diagrams.simulate import check_trajectory

        checks.append(("simulated scan", check_trajectory(cell, result, progress=not args.quiet)))
    if not scan.profiles:
        raise ValueError("the scan produced no profiles (nothing was in the probe's range)")
    if (args.meshcat or args.html) and args.kinematic:
        print("note: --meshcat/--html draw the simulated scan; --kinematic has no diagram to draw")
    res = evaluate(scan, config.line, model=config.model, progress=not args.quiet)
    lines = [f"scan: {mode}, {time.perf_counter() - t0:.1f} s"] + summary_lines(res) + check_lines(checks)
    print("\n".join(lines))
    from scancell.atomic import run_folder

    with run_folder(out) as run:  # a fresh folder, swapped in whole at the end
        files = [out / Path(f).relative_to(run.staging)
                 for f in write_outputs(res, run.staging, stem="cloud", extra_lines=lines[:1] + check_lines(checks),
                                        progress=not args.quiet)]
    if args.html and not args.kinematic:
        files.append(args.html)
    print("wrote:")
    for f in files:
        print(f"  {f}")
    if args.meshcat and not args.kinematic:
        try:
            input(f"meshcat is serving the scan at {meshcat.web_url()}; press Enter to quit ")
        except EOFError:  # no terminal (a script, CI): nothing to wait for
            pass
    return check_status(checks)


# Adaptive rounds at most, for --adaptive (a scan_plan: !WholePart says its own).
ADAPTIVE_ROUNDS = 3
# Location spacing (mm) of a kinematic whole-part scan at most: one profile per location.
KINEMATIC_STEP_MM = 3.0


def run_adaptive(scenario, out: Path, quiet: bool = False, max_rounds: int = ADAPTIVE_ROUNDS) -> int:
    """The scenario's scan (one path or the whole part's passes) as the predefined
    pass (simulated), then adaptive rounds in the simulation until coverage stops
    improving (at most ``max_rounds``)."""
    from scancell.atomic import run_folder
    from scancell.diagrams import scanning as S
    from scancell.scanning import evaluation as E
    from scancell.scanning.probe_model import ProbeModel

    t0 = time.perf_counter()
    from scancell.diagrams.simulate import check_trajectory

    first, cell, result = simulate_scan(scenario, progress=not quiet)
    first_check = check_trajectory(cell, result, progress=not quiet)
    ad = S.adaptive_rounds(scenario.workpiece, [first], scenario, max_rounds=max_rounds, model=ProbeModel(),
                           progress=not quiet)
    run = E.ScanRun(ad["profiles"], scenario.workpiece, None, None)
    res = E.evaluate(run, cell.probe.config.line, model=ProbeModel(), progress=not quiet)
    lines = [f"adaptive scan of {scenario.workpiece} ({time.perf_counter() - t0:.1f} s), the probe can see "
             f"{ad['visible_share']:.2%} of the exposed surface:"]
    for r in ad["rounds"]:
        lines.append(f"  round {r['round']}: coverage {r['coverage']:.2%} of the exposed surface, "
                     f"{r['coverage_of_visible']:.2%} of what the probe can see, {r['profiles']} profiles"
                     + (f", {r['passes']} passes / {r['locations']} locations" if r["round"] else " (predefined)"))
    checks = [("predefined scan", first_check)]
    checks += [(f"adaptive round {r['round']}", r["check"]) for r in ad["rounds"] if "check" in r]
    lines += check_lines(checks)
    lines += E.summary_lines(res)
    print("\n".join(lines))
    with run_folder(out, replace_note=None if quiet else print) as folder:
        files = E.write_outputs(res, folder.staging, stem="cloud_adaptive", extra_lines=lines, progress=not quiet)
    print("wrote:\n" + "\n".join(f"  {out / Path(f).name}" for f in files))
    return check_status(checks)


# Every command that simulates a scan (`simulate`, `scan`, `plan-scan`, `demo`) exits
# with this status (after writing everything) when a simulated trajectory fails its
# check: the passes would come closer to the part than the required clearance or
# leave a joint's range on the real cell.
EXIT_CHECK_FAILED = 3


def check_lines(checks) -> list:
    """THE printed trajectory check of every command that simulates a scan: per
    (label, TrajectoryCheck) a line with the clearances against the required ones, the
    closest pairs and the smallest joint margin (``simulate.check_line``); then, if any
    failed, a WARNING naming them."""
    from scancell.diagrams.simulate import check_line

    lines = [f"  trajectory check, {label} ({chk.n_samples} samples): {check_line(chk)}" for label, chk in checks]
    bad = [label for label, chk in checks if not chk.ok]
    if bad:
        lines.append(f"WARNING: the executed trajectory of {', '.join(bad)} fails the check (a joint past its limit "
                     "or a body closer than its required clearance): do not run those passes on the cell; exit status "
                     f"{EXIT_CHECK_FAILED}")
    return lines


def check_status(checks) -> int:
    """0, or EXIT_CHECK_FAILED if any check failed."""
    return EXIT_CHECK_FAILED if any(not chk.ok for _, chk in checks) else 0


def plan_scan_command(args) -> int:
    """``scancell plan-scan``: the whole-part scan of a workpiece (module docstring of
    scanning/passes.py): passes proposed, joined by transfers, mapped and planned;
    then (unless --plan-only) scanned in the whole-cell simulation (or --kinematic),
    aligned, merged and evaluated, optionally followed by adaptive rounds."""
    from scancell.diagrams.cli import scenario_from_args

    scenario = scenario_from_args(args)
    scenario.workpiece = args.workpiece or scenario.workpiece
    step_mm = args.step_mm or (scenario.scan_plan.step_mm if scenario.whole_part and not args.kinematic else None)
    return whole_part_scan(scenario, Path(args.out), step_mm=step_mm, kinematic=args.kinematic,
                           adaptive_rounds=args.adaptive_rounds, angles=args.angles, plan_only=args.plan_only,
                           quiet=args.quiet)


def whole_part_scan(scenario, out_dir: Path, step_mm: float | None = None, kinematic: bool = False,
                    adaptive_rounds: int = 0, angles: int | None = None, plan_only: bool = False,
                    quiet: bool = False) -> int:
    """The work of ``plan-scan`` (and of ``scan`` on a scenario with ``scan_plan``)."""
    from scancell import units
    from scancell.atomic import run_folder
    from scancell.diagrams import scanning as S
    from scancell.diagrams.probe import LaserProbeConfig
    from scancell.scanning import evaluation as E
    from scancell.scanning.passes import plan_lines, propose_passes
    from scancell.scanning.probe_model import ProbeModel

    t0 = time.perf_counter()
    workpiece = scenario.workpiece
    step = units.mm_to_m(step_mm) if step_mm else (S_KINEMATIC_STEP if kinematic else S_SIM_STEP)
    plan = propose_passes(workpiece, standoff=units.mm_to_m(scenario.standoff_mm), dt=scenario.dt_s, step=step)
    say = (lambda *a: None) if quiet else print
    planned = S.plan_scan(plan, n_angles=angles or scenario.map_angles, flags=scenario.flags,
                          progress=not quiet, layout=scenario.cell_layout, limits=scenario.table_limits)
    traj = planned.traj
    lines = [f"{workpiece}: whole-part scan, {len(plan.passes)} passes, locations {units.m_to_mm(step):g} mm apart"]
    lines += plan_lines(planned.plan, planned.labels)
    if planned.dropped:
        lines.append("  left out (no table angle reaches them): "
                     + ", ".join(f"{n} {name}" for name, n in planned.dropped.items()))
    lines.append(f"  map {planned.cmap.n_angles} x {planned.cmap.n_locations}, free {planned.cmap.free_fraction():.0%}; "
                 f"Ray Shooting: start {units.rad_to_deg(planned.theta0):.1f} deg, pauses {len(traj.pauses)}, "
                 f"peak |omega| {units.rad_to_deg(abs(traj.omega).max()):.1f} deg/s; planned in "
                 f"{time.perf_counter() - t0:.1f} s")
    print("\n".join(lines))
    with run_folder(out_dir, replace_note=None if quiet else print) as out:
        files = [planned.path.save_npz(out.path("scan_path.npz"))]
        np.savetxt(out.path("scan_path_labels.csv"), planned.labels, fmt="%d", header="pass (-1: transfer)",
                   comments="")
        files.append(out.path("scan_path_labels.csv"))
        if plan_only:
            say("wrote:\n" + "\n".join(f"  {out.final(Path(f).name)}" for f in files))
            return 0
        model = ProbeModel()
        checks = []
        if kinematic:
            config = LaserProbeConfig(acquisition_period=1.0 / scenario.trigger_hz)
            run = S.kinematic_plan_scan(planned, config, layout=scenario.cell_layout, flags=scenario.flags)
            mode = "kinematic scan (the arm at the IK of each location, the planned table angles)"
            line = config.line
        else:
            from scancell.diagrams.simulate import check_line, check_trajectory

            run, cell, result = S.simulated_plan_scan(planned, scenario, progress=not quiet)
            line = cell.probe.config.line
            # The executed trajectory against the joint limits and the cell's geometry
            # (the plant's signed distances), as the demo checks it.
            chk = check_trajectory(cell, result, progress=not quiet)
            checks.append(("predefined passes", chk))
            mode = (f"simulation ({result.sim_time:.1f} s simulated in {result.wall_time:.1f} s, "
                    f"{result.sim_time / max(result.wall_time, 1e-9):.1f}x real time, "
                    f"{'completed' if result.completed else 'NOT completed'}); logged trajectory: {check_line(chk)}")
        if not run.profiles:
            raise ValueError("the scan produced no profiles (nothing was in the probe's range)")
        rounds = []
        if adaptive_rounds and not kinematic:
            ad = S.adaptive_rounds(workpiece, [run], scenario, max_rounds=adaptive_rounds, model=model,
                                   progress=not quiet)
            rounds = ad["rounds"]
            checks += [(f"adaptive round {r['round']}", r["check"]) for r in rounds if "check" in r]
            run = E.ScanRun(ad["profiles"], workpiece, None, None)
        res = E.evaluate(run, line, model=model, progress=not quiet, ceiling=True)
        out_lines = [f"scan: {mode}, {time.perf_counter() - t0:.1f} s in all"] + E.summary_lines(res)
        tail = []
        for r in rounds:
            tail.append(f"  adaptive round {r['round']}: coverage {r['coverage']:.2%} of the exposed surface, "
                        f"{r['coverage_of_visible']:.2%} of what the probe can see"
                        + (f" ({r['passes']} passes, {r['locations']} locations, {r['profiles']} profiles"
                           + ("" if r["completed"] else ", NOT completed") + ")"
                           if r["round"] else " (the predefined passes)"))
        tail += check_lines(checks)
        out_lines += tail
        print("\n".join(out_lines))
        files += E.write_outputs(res, out.staging, stem="cloud", progress=not quiet,
                                 extra_lines=lines + out_lines[:1] + tail)
    say("wrote:\n" + "\n".join(f"  {out_dir / Path(f).name}" for f in files))
    return check_status(checks)


# Location spacing along a pass: a kinematic scan takes one profile per location
# (below twice the coverage radius); the simulation takes profiles at the trigger's
# rate in between (25 Hz at 0.2 s a location: 5 profiles per 6 mm).
S_KINEMATIC_STEP = 0.003
S_SIM_STEP = 0.006


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scan", help="scan the workpiece with the simulated laser probe: point cloud, accuracy, coverage",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    from scancell import limits
    from scancell.diagrams.cli import add_scenario_arguments

    add_scenario_arguments(p, overrides=("max_locations", "table_url"))
    p.add_argument("--out", default="out/scan", metavar="DIR", help="output folder (default out/scan)")
    p.add_argument("--kinematic", action="store_true", help="no dynamics: the arm at the IK of each location")
    p.add_argument("--adaptive", action="store_true",
                   help="the scenario's scan as the predefined pass, then adaptive rounds in the simulation until coverage "
                        f"stops improving (at most {ADAPTIVE_ROUNDS}, or the scenario's scan_plan.adaptive_rounds): "
                        "coverage per round")
    p.add_argument("--meshcat", action="store_true",
                   help="serve the scan live in Meshcat: the path on the table, the laser, the cloud as it grows")
    p.add_argument("--html", metavar="FILE",
                   help="write a self-contained Meshcat recording of the scan (HTML) to FILE")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run)

    q = sub.add_parser("plan-scan", help="scan the whole part: passes joined by transfers, planned, simulated, merged",
                       description=plan_scan_command.__doc__ + "\n\nPasses per workpiece: cylinder = low band + helix "
                       "+ top raster; sphere (on its stem) = spiral + four bands under the equator; block = top + two "
                       "wall bands; stepped = both tops + two wall bands; mold = those of the block + "
                       "the cavity.  Writes the joined path (NPZ + pass labels CSV), the merged cloud (PLY, NPZ), "
                       "pictures (cloud, coverage) and a summary (TXT, JSON): per pass and in total points, "
                       "RMS/p99/max distance to the rendered surface, coverage of the exposed surface and of "
                       "what the probe can see at all.  The executed trajectory of the predefined passes and of "
                       "every adaptive round goes through the same check (joint limits and speeds, SceneGraph clearance "
                       "of every logged sample against the required clearances: probe body "
                       f"{limits.PROBE_CLEARANCE * 1e3:g} mm, arm links {limits.ARM_CLEARANCE * 1e3:g} mm, "
                       "which the plans' maps keep too), printed per round; if any fails, everything is still written, a "
                       f"WARNING names the rounds and the exit status is {EXIT_CHECK_FAILED}.",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_scenario_arguments(q, overrides=())
    q.add_argument("--workpiece", metavar="W", help="cylinder, sphere, block, stepped or mold (default: the scenario's)")
    q.add_argument("--out", default="out/plan_scan", metavar="DIR",
                   help="output folder, replaced whole by this run (default out/plan_scan)")
    q.add_argument("--step-mm", type=float, metavar="MM",
                   help="location spacing along a pass (default 6 mm simulated, 3 mm --kinematic)")
    q.add_argument("--angles", type=int, metavar="N", help="table angles of the configuration map (default: scenario's)")
    q.add_argument("--plan-only", action="store_true", help="propose, join and plan; do not scan")
    q.add_argument("--kinematic", action="store_true", help="no dynamics: the arm at the IK of each location")
    q.add_argument("--adaptive-rounds", type=int, default=0, metavar="N",
                   help="after the passes, up to N adaptive rounds in the simulation, until coverage stops improving "
                        "(default 0: none); each round's trajectory is checked")
    q.add_argument("--quiet", action="store_true", help="no progress bars")
    q.set_defaults(func=plan_scan_command)

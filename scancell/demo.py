"""``scancell demo``: the main job, end to end on the default cell.

Loads the cell, solves the IK of the default scan at a few table angles, builds the
configuration map, plans the table motion offline (exact optimum and Ray Shooting),
then simulates the default scenario (``Default`` of scenarios/scancell.yaml) in the whole-system
Drake diagram -- online Ray Shooting, the table firmware at 1 kHz on the plant's
table joint, the arm following the scan, the simulated laser probe latched with the
arm and table on each sync trigger -- and writes pictures, trajectories, the aligned
point cloud (PLY + NPZ), a Meshcat recording and a summary to the output folder.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from scancell import units
from scancell.atomic import atomic_path


# Location spacing of the default scan's passes: the simulated probe takes profiles at
# the trigger's 25 Hz between locations (5 per 6 mm at 0.2 s a location).
SIM_PASS_STEP = 0.006


def _step(k, n, text):
    print(f"[{k}/{n}] {text}", flush=True)


def run_demo(out: Path, n_angles: int = 360, quiet: bool = False, scenario=None) -> list:
    """The demo of ``scenario`` (default: the named scenario Default): its workpiece
    scanned whole, its layout, table driver and planner in the simulation."""
    from scancell.models.loader import make_cell_plant
    from scancell.planning import kinematics as K
    from scancell.planning.configuration_map import build_configuration_map
    from scancell.planning.cost import path_cost
    from scancell.planning.map_views import plot_map_cylinder
    from scancell.planning.optimal import plan_optimal
    from scancell.planning.plots import plot_map, plot_motion
    from scancell.planning.ray_shooting import plan_ray_shooting
    from scancell.scanning.passes import join, plan_lines, propose_passes

    from scancell.diagrams.scenario import load_scenario

    scenario = scenario or load_scenario(scenario_name="Default")
    workpiece, layout = scenario.workpiece, scenario.cell_layout
    out.mkdir(parents=True, exist_ok=True)
    files = []
    n_steps = 5
    t_start = time.perf_counter()

    _step(1, n_steps, f"the cell in Drake: arm + probe + rotary table + {workpiece} workpiece")
    plant, _, _, _ = make_cell_plant(workpiece, layout)
    print(f"      {plant.num_bodies()} bodies, {plant.num_positions()} joint positions, "
          f"{plant.num_actuators()} actuators (table gear ratio "
          f"{plant.GetJointActuatorByName('table_motor').default_gear_ratio():g})")

    # The default scan: the whole part, its passes joined by transfers (scanning.passes).
    plan = propose_passes(workpiece, step=SIM_PASS_STEP)
    path, labels = join(plan)
    path = path.placed(layout)
    _step(2, n_steps, f"closed-form IK of the default scan ({len(path)} locations: the whole {workpiece} in "
                      f"{len(plan.passes)} passes)")
    for line in plan_lines(plan, labels):
        print(f"    {line}")
    flags = K.ConfigFlags.parse(K.DEFAULT_FLAGS)
    for deg in (0, 90, 180, 270):
        X_WF = K.flange_target(path.X_TP, units.deg_to_rad(deg), layout)
        q, valid = K.ik(X_WF)
        _, ok = K.pick_branch(q, valid, flags)
        print(f"      table at {deg:3d} deg: {ok.mean():6.1%} of locations reachable with {flags}, "
              f"{valid.any(axis=1).mean():6.1%} with some branch")

    _step(3, n_steps, f"configuration map f_R: {n_angles} table angles x {len(path)} locations")
    cmap = build_configuration_map(path, workpiece=workpiece, layout=layout, n_angles=n_angles, progress=not quiet)
    black = cmap.black
    print(f"      {cmap.meta['time_kinematic_s'] + cmap.meta['time_collision_s']:.1f} s, free {cmap.free_fraction():.1%}, "
          f"table angles free for the whole scan: {int((~black).all(axis=1).sum())} (the table must turn)")
    files.append(cmap.save(out / "configuration_map.npz"))
    files.append(plot_map_cylinder(cmap, file=out / "configuration_map_cylinder.png"))

    _step(4, n_steps, "plan the table motion: exact optimum (state-lattice DP) and Ray Shooting")
    theta0 = cmap.brightest_angle(0)
    plans = {}
    for name, planner in (("optimum", plan_optimal), ("ray shooting", plan_ray_shooting)):
        t0 = time.perf_counter()
        plans[name] = planner(cmap, theta0, 0.0)
        dt = time.perf_counter() - t0
        c = path_cost(plans[name], cmap)
        traj = plans[name]
        print(f"      {name:<13} C_path {c.c_path:8.2f} (C_acc {c.c_acc:6.2f}, C_gray {c.c_gray:7.2f}), "
              f"pauses {len(traj.pauses)}, min f_R {c.min_value:.2f}, "
              f"peak |a| {units.rad_to_deg(np.abs(traj.accel).max()):.1f} deg/s^2, planned in {dt * 1e3:.0f} ms")
    files.append(plot_map(cmap, plans, file=out / "plan_on_map.png",
                          title="default scan: planned table angle over the configuration map"))
    files.append(plot_motion(plans, file=out / "plan_motion.png"))
    files.append(_write_trajectory_csv(plans["ray shooting"], out / "table_trajectory_ray_shooting.csv"))
    files.append(_write_trajectory_csv(plans["optimum"], out / "table_trajectory_optimum.csv"))

    files += _simulate_default(out, scenario, path, cmap, n_steps, labels, plan.names)
    print(f"done in {time.perf_counter() - t_start:.1f} s")
    return files


def demo_command(args) -> int:
    """The demo into a fresh folder, swapped onto --out whole at the end (a folder
    never mixes two runs; an interrupted demo leaves the previous one as it was)."""
    from scancell.atomic import run_folder

    target = Path(args.out)
    from scancell.diagrams.cli import scenario_from_args

    scenario = scenario_from_args(args)
    with run_folder(target) as run:
        files = run_demo(run.staging, args.angles, args.quiet, scenario)
    print("wrote:")
    for f in files:
        print(f"  {target / Path(f).relative_to(run.staging)}")
    return 0


def _simulate_default(out: Path, scenario, path, cmap, n_steps: int, labels=None, pass_names=None) -> list:
    import math

    from scancell.diagrams.scan_visualizer import make_meshcat, start_recording, write_recording

    from scancell.diagrams.builder import PreparedScan, build_diagram
    from scancell.diagrams.simulate import check_trajectory, run_simulation, write_outputs
    from scancell.planning import kinematics as K

    _step(5, n_steps, "simulate the default scenario and scan: online Ray Shooting, table firmware at 1 kHz, "
                      "arm following, laser probe on the sync trigger")
    theta0 = cmap.brightest_angle(0)
    q, valid = K.ik(K.flange_target(path.X_TP[0], theta0, scenario.cell_layout))
    prepared = PreparedScan(path=path, cmap=cmap, theta0=theta0, q0=q[K.ConfigFlags.parse(scenario.flags).branch])
    meshcat = make_meshcat(serve=False)  # a recording only: no "listening" line
    cell = build_diagram(scenario, prepared=prepared, meshcat=meshcat, probe=True)
    start_recording(cell, live=False)  # the frames only stored, for the HTML file
    result = run_simulation(cell, progress=True)
    sim_dir = out / "simulation"
    files = write_outputs(cell, result, sim_dir)
    html = sim_dir / "recording.html"
    write_recording(cell, html)
    files.append(html)
    err = result.tracking_errors(path.dt)
    chk = check_trajectory(cell, result)
    print(f"      scan {'completed' if result.completed else 'NOT completed'} in {result.sim_time:.1f} s simulated "
          f"({result.sim_time / result.wall_time:.1f}x real time), pauses {len(result.pauses)}")
    print(f"      table executed vs planned: max {units.rad_to_deg(np.abs(err).max()):.3f} deg, "
          f"RMS {units.rad_to_deg(math.sqrt(np.mean(err ** 2))):.3f} deg over {len(err)} steps")
    print(f"      logged trajectory: {chk.clearance_text()}, smallest joint-limit margin "
          f"{units.rad_to_deg(chk.joint_margin.min()):.1f} deg: {'OK' if chk.ok else 'VIOLATED'}")
    files += _point_cloud(cell, result, out / "scan", labels, pass_names)
    return files


def _point_cloud(cell, result, out: Path, labels=None, pass_names=None) -> list:
    """The probe's profiles aligned with the latched arm pose and table angle."""
    from scancell.scanning.evaluation import ScanRun, evaluate, summary_lines, write_outputs
    from scancell.scanning.probe_model import ProbeModel

    profiles = cell.probe.profiles(result.context)
    if not profiles:
        raise ValueError("the scan produced no profiles (nothing was in the probe's range)")
    theta_true = np.interp([p.time for p in profiles], result.t, result.theta)
    run = ScanRun(profiles, cell.scenario.workpiece, cell.prepared.path, None,
                  {"sim_wall_s": result.wall_time, "sim_time_s": result.sim_time}, theta_true=theta_true,
                  labels=labels, pass_names=pass_names)
    res = evaluate(run, cell.probe.config.line, model=cell.probe.config.model or ProbeModel(), progress=True)
    for line in summary_lines(res):
        print(f"      {line}")
    return write_outputs(res, out, stem="cloud", progress=True)


def _write_trajectory_csv(traj, file: Path) -> Path:
    """t, theta, omega, accel per location (degrees at the file edge)."""
    accel = np.append(traj.accel, np.nan)
    rows = np.column_stack([traj.times, units.rad_to_deg(traj.theta), units.rad_to_deg(traj.omega),
                            units.rad_to_deg(accel)])
    with atomic_path(file) as tmp:
        np.savetxt(tmp, rows, delimiter=",", fmt="%.9g", header="t_s,theta_deg,omega_deg_s,accel_deg_s2", comments="")
    return file


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the main job end to end on the default cell (what `make demo` runs)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    from scancell.diagrams.cli import add_scenario_arguments

    add_scenario_arguments(p, overrides=("table_url",))
    p.add_argument("--out", default="out/demo", metavar="DIR",
                   help="output folder, replaced whole by this run (default out/demo)")
    p.add_argument("--angles", type=int, default=360, help="table angles in the map (default 360)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=demo_command)

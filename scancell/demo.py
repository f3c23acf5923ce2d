"""``scancell demo``: the main job, end to end on the default cell.

Loads the cell, solves the IK of the scenario's scan at a few table angles (the
Default scenario: the whole cylinder, three passes joined by transfers), builds the
configuration map, plans the table motion offline (exact optimum and Ray Shooting),
then simulates the scenario in the whole-system Drake diagram -- online Ray
Shooting, the table firmware at 1 kHz on the plant's table joint, the arm following
the scan, the simulated laser probe latched with the arm and table on each sync
trigger -- and writes pictures, trajectories, the aligned point cloud (PLY + NPZ), a
Meshcat recording (HTML) and a summary to the output folder.

Every step that takes more than a moment shows a progress bar; ``--quiet`` prints
only the scan's summary and the files written.  The pictures of the map and the
plans are drawn by a worker process while the simulation runs.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from scancell import units
from scancell.atomic import atomic_path


class _Pictures:
    """Pictures drawn by one forked worker process while the demo goes on (the
    simulation runs on one core).  ``submit(fn, *args)`` queues ``fn(*args)`` (a
    module-level function writing a file and returning its path) and returns a
    placeholder; ``resolve(files)`` waits for them all and puts each picture's path
    in its placeholder's place; an error in one is raised there.  Forked at the
    start, before Drake or Meshcat hold threads."""

    def __init__(self):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self._pool = ProcessPoolExecutor(1, mp_context=mp.get_context("fork"))
        self._jobs = []

    def submit(self, fn, *args, **kwargs):
        job = self._pool.submit(fn, *args, **kwargs)
        self._jobs.append(job)
        return job

    def resolve(self, files: list, progress: bool = False) -> list:
        from tqdm import tqdm

        try:
            done = {id(job): job.result() for job in tqdm(self._jobs, desc="pictures", unit="file",
                                                          disable=not progress, leave=False)}
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)
        return [done.get(id(f), f) for f in files]

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class _Elapsed:
    """A progress line for one step of unknown length: its name and the time it has
    taken so far, refreshed twice a second by a thread (the step runs in this one)."""

    def __init__(self, desc: str, enabled: bool = True):
        self.desc, self.enabled = desc, enabled

    def __enter__(self):
        if not self.enabled:
            return self
        import threading

        from tqdm import tqdm

        self._bar = tqdm(total=None, desc=self.desc, bar_format="{desc}: {elapsed}", leave=False)
        self._stop = threading.Event()

        def tick():
            while not self._stop.wait(0.5):
                self._bar.refresh()

        self._thread = threading.Thread(target=tick, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self._stop.set()
            self._thread.join()
            self._bar.close()
        return False


def run_demo(out: Path, n_angles: int = 360, quiet: bool = False, scenario=None, checks=None) -> list:
    """The demo of ``scenario`` (default: the named scenario Default): its scan (the
    whole part, or its one path), its layout, table driver and planner in the
    simulation.  ``quiet``: no progress bars and no step lines, the summary only.
    The simulated run's trajectory check is appended to ``checks`` (a list) if given."""
    pictures = _Pictures()
    try:
        return _run_demo(out, n_angles, quiet, scenario, pictures, checks)
    finally:
        pictures.close()


def _run_demo(out: Path, n_angles: int, quiet: bool, scenario, pictures: _Pictures, checks=None) -> list:
    from scancell.diagrams.builder import scan_path_of, scan_plan_of
    from scancell.diagrams.scanning import map_plan
    from scancell.diagrams.scenario import load_scenario
    from scancell.models.loader import make_cell_plant
    from scancell.planning import kinematics as K
    from scancell.planning.configuration_map import build_configuration_map
    from scancell.planning.cost import path_cost
    from scancell.planning.map_views import plot_map_cylinder
    from scancell.planning.optimal import plan_optimal
    from scancell.planning.plots import plot_map, plot_motion
    from scancell.planning.ray_shooting import plan_ray_shooting
    from scancell.planning.value import ValueParams
    from scancell.scanning.passes import join, plan_lines

    say = (lambda *a, **k: None) if quiet else print

    def step(k, text):
        say(f"[{k}/{n_steps}] {text}", flush=True)

    scenario = scenario or load_scenario(scenario_name="Default")
    workpiece, layout = scenario.workpiece, scenario.cell_layout
    out.mkdir(parents=True, exist_ok=True)
    files = []
    n_steps = 5
    t_start = time.perf_counter()

    step(1, f"the cell in Drake: arm + probe + rotary table + {workpiece} workpiece")
    plant, _, _, _ = make_cell_plant(workpiece, layout)
    say(f"      {plant.num_bodies()} bodies, {plant.num_positions()} joint positions, "
        f"{plant.num_actuators()} actuators (table gear ratio "
        f"{plant.GetJointActuatorByName('table_motor').default_gear_ratio():g})")

    # The scenario's scan: the whole part, its passes joined by transfers
    # (scanning.passes), or one path.
    plan = scan_plan_of(scenario)
    labels = None
    if plan is not None:
        path, labels = join(plan, layout)
        path = path.placed(layout)
        step(2, f"closed-form IK of the scan ({len(path)} locations: the whole {workpiece} in "
                f"{len(plan.passes)} passes)")
        for line in plan_lines(plan, labels):
            say(f"    {line}")
    else:
        path = scan_path_of(scenario)
        step(2, f"closed-form IK of the scan ({len(path)} locations: one path, {path.name})")
    flags = K.ConfigFlags.parse(scenario.flags)
    for deg in (0, 90, 180, 270):
        X_WF = K.flange_target(path.X_TP, units.deg_to_rad(deg), layout)
        q, valid = K.ik(X_WF)
        _, ok = K.pick_branch(q, valid, flags)
        say(f"      table at {deg:3d} deg: {ok.mean():6.1%} of locations reachable with {flags}, "
            f"{valid.any(axis=1).mean():6.1%} with some branch")

    step(3, f"configuration map f_R: {n_angles} table angles x {len(path)} locations")
    if plan is not None:  # pass locations no table angle reaches are left out, the passes re-joined
        mapped = map_plan(plan, n_angles=n_angles, flags=scenario.flags, progress=not quiet, layout=layout)
        cmap, path, labels, plan = mapped.cmap, mapped.path, mapped.labels, mapped.plan
        for name, count in mapped.dropped.items():
            say(f"      left out of {name}: {count} locations no table angle reaches")
    else:
        cmap = build_configuration_map(path, workpiece=workpiece, layout=layout, n_angles=n_angles,
                                       params=ValueParams.required(scenario.flags), progress=not quiet)
    n_free = int((~cmap.black).all(axis=1).sum())
    say(f"      {cmap.meta['time_kinematic_s'] + cmap.meta['time_collision_s']:.1f} s, free {cmap.free_fraction():.1%}, "
        f"table angles free for the whole scan: {n_free}" + (" (the table must turn)" if n_free == 0 else ""))
    files.append(cmap.save(out / "configuration_map.npz"))
    files.append(pictures.submit(plot_map_cylinder, cmap, file=out / "configuration_map_cylinder.png"))

    step(4, "plan the table motion: exact optimum (state-lattice DP) and Ray Shooting")
    theta0 = cmap.brightest_angle(0)
    plans = {}
    for name, planner in (("optimum", plan_optimal), ("ray shooting", plan_ray_shooting)):
        t0 = time.perf_counter()
        with _Elapsed(f"planning: {name}", enabled=not quiet):  # the first run compiles the DP's kernel
            plans[name] = planner(cmap, theta0, 0.0)
        dt = time.perf_counter() - t0
        c = path_cost(plans[name], cmap)
        traj = plans[name]
        say(f"      {name:<13} C_path {c.c_path:8.2f} (C_acc {c.c_acc:6.2f}, C_gray {c.c_gray:7.2f}), "
            f"pauses {len(traj.pauses)}, min f_R {c.min_value:.2f}, "
            f"peak |a| {units.rad_to_deg(np.abs(traj.accel).max()):.1f} deg/s^2, planned in {dt * 1e3:.0f} ms")
    files.append(pictures.submit(plot_map, cmap, plans, file=out / "plan_on_map.png",
                                 title="the scan: planned table angle over the configuration map"))
    files.append(pictures.submit(plot_motion, plans, file=out / "plan_motion.png"))
    files.append(_write_trajectory_csv(plans["ray shooting"], out / "table_trajectory_ray_shooting.csv"))
    files.append(_write_trajectory_csv(plans["optimum"], out / "table_trajectory_optimum.csv"))

    files += _simulate(out, scenario, path, cmap, step, say, quiet, pictures, labels,
                       plan.names if plan is not None else None, checks)
    files = pictures.resolve(files, progress=not quiet)
    say(f"done in {time.perf_counter() - t_start:.1f} s")
    return files


def demo_command(args) -> int:
    """The demo into a fresh folder, swapped onto --out whole at the end (a folder
    never mixes two runs; an interrupted demo leaves the previous one as it was)."""
    from scancell.atomic import run_folder

    target = Path(args.out)
    from scancell.diagrams.cli import scenario_from_args

    scenario = scenario_from_args(args)
    if args.quiet:  # Drake's own warnings too (its log goes through Python's logging)
        import logging

        logging.getLogger("drake").setLevel(logging.ERROR)
    from scancell.diagrams.scan_cli import check_status

    checks = []
    with run_folder(target, replace_note=None if args.quiet else print) as run:
        files = run_demo(run.staging, args.angles, args.quiet, scenario, checks)
    print("wrote:")
    for f in files:
        print(f"  {target / Path(f).relative_to(run.staging)}")
    return check_status(checks)  # as every command that simulates a scan


def _simulate(out: Path, scenario, path, cmap, step, say, quiet: bool, pictures, labels=None,
              pass_names=None, checks=None) -> list:
    """Step 5; the run's trajectory check is appended to ``checks`` (label, TrajectoryCheck)."""
    import math

    checks = [] if checks is None else checks
    from scancell.diagrams.builder import PreparedScan, build_diagram
    from scancell.diagrams.scan_visualizer import make_meshcat, start_recording, write_recording
    from scancell.diagrams.scan_cli import check_lines
    from scancell.diagrams.simulate import check_trajectory, run_simulation, write_outputs
    from scancell.planning import kinematics as K

    step(5, "simulate the scenario and scan: online Ray Shooting, table firmware at 1 kHz, "
            "arm following, laser probe on the sync trigger")
    theta0 = cmap.brightest_angle(0)
    q, valid = K.ik(K.flange_target(path.X_TP[0], theta0, scenario.cell_layout))
    prepared = PreparedScan(path=path, cmap=cmap, theta0=theta0, q0=q[K.ConfigFlags.parse(scenario.flags).branch],
                            labels=labels, pass_names=pass_names)
    meshcat = make_meshcat(serve=False)  # a recording only: no "listening" line
    with _Elapsed("building the diagram", enabled=not quiet):
        cell = build_diagram(scenario, prepared=prepared, meshcat=meshcat, probe=True)
    start_recording(cell, live=False)  # the frames only stored, for the HTML file
    result = run_simulation(cell, progress=not quiet)
    sim_dir = out / "simulation"
    files = write_outputs(cell, result, sim_dir)
    html = sim_dir / "recording.html"
    write_recording(cell, html)
    files.append(html)
    err = result.tracking_errors(path.dt)
    say(f"      scan {'completed' if result.completed else 'NOT completed'} in {result.sim_time:.1f} s simulated "
        f"({result.sim_time / result.wall_time:.1f}x real time), pauses {len(result.pauses)}")
    say(f"      table executed vs planned: max {units.rad_to_deg(np.abs(err).max()):.3f} deg, "
        f"RMS {units.rad_to_deg(math.sqrt(np.mean(err ** 2))):.3f} deg over {len(err)} steps")
    checks.append(("simulated scan", check_trajectory(cell, result, progress=not quiet)))
    for line in check_lines(checks):  # printed even --quiet: the scan's verdict
        print(f"    {line}")
    files += _point_cloud(cell, result, out / "scan", quiet, pictures, labels, pass_names)
    return files


def _point_cloud(cell, result, out: Path, quiet: bool, pictures, labels=None, pass_names=None) -> list:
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
    res = evaluate(run, cell.probe.config.line, model=cell.probe.config.model or ProbeModel(), progress=not quiet)
    for line in summary_lines(res):
        print(f"      {line}")
    return write_outputs(res, out, stem="cloud", progress=not quiet, submit=pictures.submit)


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
    p.add_argument("--quiet", action="store_true",
                   help="no progress bars and no step lines: the scan's summary and the files written only")
    p.set_defaults(func=demo_command)

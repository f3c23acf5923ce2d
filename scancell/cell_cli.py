"""Commands for the people who run a real cell: ``scancell export`` (a scan as files for
the robot and the table, scancell.export) and ``scancell inspect`` (the configuration
map explored in Meshcat, scancell.diagrams.inspect)."""

from __future__ import annotations

import argparse

from scancell.diagrams.cli import add_scenario_arguments


def scenario_program(scenario, simulate: bool = False, progress: bool = False):
    """The ScanProgram of a scenario: planned offline (Ray Shooting on its
    configuration map, the planner settings of the scenario), or simulated in the
    whole-system diagram."""
    from scancell import export
    from scancell.diagrams.builder import RESUME_TIME, RETRACT_TIME, build_diagram, prepare_scan
    from scancell.diagrams.scenario import RayShooting
    from scancell.planning.ray_shooting import plan_ray_shooting
    from scancell.scanning.passes import swept_envelope

    limits = scenario.table_limits
    # A pause takes the probe out of what the turning part sweeps, as the simulation does.
    envelope = swept_envelope(scenario.workpiece, scenario.cell_layout)
    if simulate:
        from scancell.diagrams.simulate import run_simulation

        cell = build_diagram(scenario, progress=progress)
        result = run_simulation(cell, progress=progress)
        if not result.completed:
            raise ValueError("the simulated scan did not complete: nothing to export")
        return export.program_from_simulation(result.t, result.q, result.theta, result.plan_t, result.plan,
                                              cell.prepared.path.dt, scenario.flags, limits, cell.prepared.theta0,
                                              layout=scenario.cell_layout, X_TP=cell.prepared.path.X_TP,
                                              envelope=envelope, retract_time=RETRACT_TIME, resume_time=RESUME_TIME)
    prepared = prepare_scan(scenario, progress=progress)
    # Offline, the paper's planner with the scenario's settings (its defaults when the
    # scenario's online planner is another one).
    planner = scenario.planner if isinstance(scenario.planner, RayShooting) else RayShooting()
    params = planner.params()
    traj = plan_ray_shooting(prepared.cmap, prepared.theta0, 0.0, limits=limits, params=params)
    return export.program_from_plan(prepared.path, traj, scenario.flags, limits, layout=scenario.cell_layout,
                                    resume_time=RESUME_TIME, q4_prev=float(prepared.q0[3]), envelope=envelope,
                                    retract_time=RETRACT_TIME)


def program_from_run(scenario, file):
    """The ScanProgram of a finished run: ``scancell simulate``'s trajectories.npz (a
    simulation, or a run with a real table); the flags, layout and limits are the
    scenario's.  The start turn goes to the angle measured at the first location."""
    import numpy as np

    from scancell import export

    from scancell.diagrams.builder import RESUME_TIME, RETRACT_TIME
    from scancell.scanning.passes import swept_envelope

    try:
        with np.load(file) as z:
            run = {k: z[k] for k in ("t", "q", "theta", "plan_t", "plan", "dt")}
            X_TP = z["X_TP"] if "X_TP" in z.files else None
    except (OSError, ValueError, KeyError) as err:
        raise ValueError(f"{file}: not a trajectories.npz of 'scancell simulate' ({err})") from None
    if len(run["plan_t"]) == 0:
        raise ValueError(f"{file}: the run has no planner steps: nothing was scanned")
    limits = scenario.table_limits
    program = export.program_from_simulation(run["t"], run["q"], run["theta"], run["plan_t"], run["plan"],
                                             float(run["dt"]), scenario.flags, limits, float(run["plan"][0, 1]),
                                             layout=scenario.cell_layout, X_TP=X_TP,
                                             envelope=swept_envelope(scenario.workpiece, scenario.cell_layout),
                                             retract_time=RETRACT_TIME, resume_time=RESUME_TIME)
    return export.ScanProgram(**{**program.__dict__, "source": f"executed ({file})"})


def _run(args) -> int:
    from scancell import export
    from scancell.diagrams.cli import scenario_from_args

    if args.max_locations is not None and args.max_locations < 2:
        raise ValueError(f"--max-locations must be >= 2, got {args.max_locations}")
    scenario = scenario_from_args(args)
    if args.trajectories:
        if args.simulate:
            raise ValueError("--trajectories exports a run that is done: use it without --simulate")
        program = program_from_run(scenario, args.trajectories)
    else:
        program = scenario_program(scenario, simulate=args.simulate, progress=not args.quiet)
    if not args.no_check:
        from scancell.diagrams.simulate import check_line, check_program

        # Before anything is written: a program that would leave the joint limits or
        # touch the part is refused (the operator runs it on the real cell).
        # A run's log is 10 ms apart already: its samples only; a plan's also between them.
        dense = 1 if (args.simulate or args.trajectories) else None
        chk = check_program(program, scenario.workpiece, scenario.cell_layout, progress=not args.quiet,
                            **({"substeps": dense} if dense else {}))
        print(f"check of the program ({chk.n_samples} samples): {check_line(chk)}")
        if not chk.ok:
            raise ValueError(f"the program fails the trajectory check (worst at t = {chk.worst_sample_time:.2f} s): "
                             f"nothing written to {args.out}; --no-check writes it anyway")
    print(export.write(program, args.format, args.out))
    return 0


def _inspect(args) -> int:
    from scancell import units
    from scancell.diagrams.builder import prepare_scan
    from scancell.diagrams.cli import scenario_from_args
    from scancell.diagrams.inspect import MapInspector
    from scancell.diagrams.scan_visualizer import make_meshcat
    from scancell.planning.ray_shooting import plan_ray_shooting

    scenario = scenario_from_args(args)
    prepared = prepare_scan(scenario, progress=not args.quiet)
    n = len(prepared.path)
    if not 0 <= args.location < n:
        raise ValueError(f"--location must be in 0..{n - 1} (the scan has {n} locations), got {args.location}")
    limits = scenario.table_limits
    plan = plan_ray_shooting(prepared.cmap, prepared.theta0, 0.0, limits=limits)
    theta = units.deg_to_rad(args.angle) if args.angle is not None else float(plan.theta[args.location])
    meshcat = make_meshcat(serve=not args.html)
    inspector = MapInspector(scenario, prepared, meshcat, plan=plan)
    rep = inspector.show(theta, args.location)
    print("\n".join(rep.lines()))
    if args.html:
        from scancell.atomic import write_text

        write_text(args.html, meshcat.StaticHtml())
        print(f"wrote {args.html}")
        return 0
    print(f"inspect: {meshcat.web_url()}  (sliders: table angle, location; the Quit button or Ctrl-C ends)")
    inspector.run(theta, args.location)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "inspect", help="explore a scan's configuration map in Meshcat: the arm at each cell, f_R and its factors",
        description=(
            "Build the scenario's configuration map and show it in Meshcat beside the cell: move the "
            "'table angle' and 'location' sliders and the table turns, the arm takes the IK of that location "
            "(the scan's flags), the map marks the cell, the readouts give f_R and its factors (IK, joint "
            "range, wrist, clearance, smallest distance) and every pair of bodies closer than the clearance "
            "margin is drawn between its closest points -- why a cell is dark.  With --html, write the view "
            "of one cell as a self-contained HTML file and exit."))
    p.add_argument("--location", type=int, default=0, metavar="K", help="the location to show first (default 0)")
    p.add_argument("--angle", type=float, default=None, metavar="DEG",
                   help="the table angle to show first (default: the Ray Shooting plan's angle at that location)")
    p.add_argument("--html", metavar="FILE", help="write the view of that cell as a static HTML file and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_scenario_arguments(p, overrides=("max_locations",))
    p.set_defaults(func=_inspect)

    p = sub.add_parser(
        "export", help="write a scan as a program for the real cell: joint CSV, ROS JointTrajectory, Adept V+",
        description=(
            "Plan (or, with --simulate, simulate) a scenario's scan and write it for the real cell: "
            "'csv' a 7-axis joint trajectory (time_s, joint1..joint6, table_joint in rad); 'ros' the same "
            "as a ROS 2 trajectory_msgs/JointTrajectory YAML; 'vplus' an Adept V+ program: TRANS locations "
            "of the probe with the scan's configuration flags, one straight-line motion per location at "
            "the scan's speed, the table driven through its serial protocol at each location "
            "(docs/export.md)."))
    p.add_argument("--format", required=True, choices=("csv", "ros", "vplus"), help="what to write")
    p.add_argument("--out", required=True, metavar="FILE", help="the file to write (replaced atomically)")
    p.add_argument("--simulate", action="store_true",
                   help="export the simulated scan (the whole diagram) instead of the offline plan")
    p.add_argument("--trajectories", metavar="NPZ",
                   help="export a finished run instead: the trajectories.npz that 'scancell simulate' wrote "
                        "(a simulation or a run with a real table); give its scenario too")
    p.add_argument("--no-check", action="store_true",
                   help="skip the check of the program (every joint sample and the joint-space segments between "
                        "them within the joint limits and clear of the cell by SceneGraph distance); by default a "
                        "program that fails it is not written")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_scenario_arguments(p, overrides=("max_locations",))
    p.set_defaults(func=_run)

"""``scancell export``: a scenario's scan as files for the real cell (scancell.export)."""

from __future__ import annotations

import argparse


def scenario_program(scenario, simulate: bool = False, progress: bool = False):
    """The ScanProgram of a scenario: planned offline (Ray Shooting on its
    configuration map, the planner settings of the scenario), or simulated in the
    whole-system diagram."""
    from scancell import export
    from scancell.diagrams.builder import RESUME_TIME, build_diagram, prepare_scan
    from scancell.planning.ray_shooting import RayShootingParams, plan_ray_shooting
    from scancell.planning.table_trajectory import TableLimits

    limits = TableLimits(omega_max=scenario.omega_max, accel_max=scenario.accel_max)
    if simulate:
        from scancell.diagrams.simulate import run_simulation

        cell = build_diagram(scenario, progress=progress)
        result = run_simulation(cell, progress=progress)
        if not result.completed:
            raise ValueError("the simulated scan did not complete: nothing to export")
        return export.program_from_simulation(result.t, result.q, result.theta, result.plan_t, result.plan,
                                              cell.prepared.path.dt, scenario.flags, limits, cell.prepared.theta0)
    prepared = prepare_scan(scenario, progress=progress)
    params = RayShootingParams(lookahead=scenario.planner.lookahead, n_rays=scenario.planner.n_rays)
    traj = plan_ray_shooting(prepared.cmap, prepared.theta0, 0.0, limits=limits, params=params)
    return export.program_from_plan(prepared.path, traj, scenario.flags, limits, resume_time=RESUME_TIME,
                                    q4_prev=float(prepared.q0[3]))


def _run(args) -> int:
    from scancell import export
    from scancell.diagrams.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    if args.max_locations is not None:
        if args.max_locations < 2:
            raise ValueError(f"--max-locations must be >= 2, got {args.max_locations}")
        scenario.max_locations = args.max_locations
    program = scenario_program(scenario, simulate=args.simulate, progress=not args.quiet)
    print(export.write(program, args.format, args.out))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export", help="write a scan as a program for the real cell: joint CSV, ROS JointTrajectory, Adept V+",
        description=(
            "Plan (or, with --simulate, simulate) a scenario's scan and write it for the real cell: "
            "'csv' a 7-axis joint trajectory (time_s, joint1..joint6, table_joint in rad); 'ros' the same "
            "as a ROS 2 trajectory_msgs/JointTrajectory YAML; 'vplus' an Adept V+ program: TRANS locations "
            "of the probe with the scan's configuration flags, one straight-line motion per location at "
            "the scan's speed, the table driven through its serial protocol at each location "
            "(docs/export.md)."))
    p.add_argument("--scenario", required=True, metavar="FILE", help="scenario YAML (see scenarios/)")
    p.add_argument("--format", required=True, choices=("csv", "ros", "vplus"), help="what to write")
    p.add_argument("--out", required=True, metavar="FILE", help="the file to write (replaced atomically)")
    p.add_argument("--simulate", action="store_true",
                   help="export the simulated scan (the whole diagram) instead of the offline plan")
    p.add_argument("--max-locations", type=int, default=None, metavar="N",
                   help="only the first N locations (default: the whole scan)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_run)

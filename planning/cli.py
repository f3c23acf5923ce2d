"""Planning subcommands: ``scancell ik``, ``map``, ``compare`` and ``layout``."""

from __future__ import annotations

import argparse

import numpy as np

from scancell import units
from scancell.limits import BOUND_SECONDS


_LOCATION_FIELDS = ("X", "Y", "Z", "YAW", "PITCH", "ROLL")


def _ik(args) -> int:
    from scancell.planning import kinematics as K

    loc = np.array([getattr(args, name.lower()) for name in _LOCATION_FIELDS], dtype=float)
    X_TP = K.location_to_transform(loc)
    theta = units.deg_to_rad(args.table_angle)
    X_WF = X_TP if args.flange else K.flange_target(X_TP, theta)
    q, valid = K.ik(X_WF)
    what = "flange pose in the arm base frame" if args.flange else (
        f"probe location in table_top, table at {args.table_angle:g} deg")
    print(f"location {' '.join(f'{v:g}' for v in loc)} ({what})")
    print(f"flange target X_WF: p = {np.round(units.m_to_mm(X_WF[:3, 3]), 3)} mm")
    n = int(valid.sum())
    if n == 0:
        print("no valid IK branch: the pose is out of reach or every branch breaks a joint limit")
        return 1
    print(f"{n} valid branch(es) of 8 (joint angles in degrees):")
    print(f"  {'b':>1}  {'flags':<20} " + " ".join(f"{'q' + str(i + 1):>9}" for i in range(6)))
    for b in np.flatnonzero(valid):
        flags = K.ConfigFlags.from_branch(b)
        print(f"  {b:>1}  {str(flags):<20} " + " ".join(f"{v:9.3f}" for v in units.rad_to_deg(q[b])))
    return 0


def load_or_make_path(args):
    """The scan path of a command: --path FILE (CSV or NPZ), else the predefined
    --pattern for --workpiece."""
    from scancell.planning.scan_paths import ScanPath, predefined_path

    standoff = units.mm_to_m(args.standoff)
    if getattr(args, "path", None):
        f = str(args.path)
        path = ScanPath.load_npz(f) if f.endswith(".npz") else ScanPath.load_csv(f, dt=args.dt)
        path.workpiece = path.workpiece or args.workpiece
        return path
    return predefined_path(args.workpiece, args.pattern, standoff=standoff, dt=args.dt or 0.2)


def _map(args) -> int:
    import time
    from pathlib import Path

    from scancell.planning.configuration_map import build_configuration_map
    from scancell.planning.map_views import plot_map_cylinder
    from scancell.planning.plots import plot_map
    from scancell.planning.value import ValueParams

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = load_or_make_path(args)
    params = ValueParams(flags=args.flags, collision=not args.no_collision,
                         clearance_margin=units.mm_to_m(args.margin), joint_exponent=args.exponent)
    t0 = time.perf_counter()
    cmap = build_configuration_map(path, workpiece=args.workpiece, params=params, n_angles=args.angles,
                                   workers=args.workers, progress=not args.quiet)
    t_build = time.perf_counter() - t0
    stem = f"map_{args.workpiece}_{path.name or 'path'}"
    files = [cmap.save(out / f"{stem}.npz"), path.save_csv(out / f"{stem}_path.csv"),
             plot_map(cmap, file=out / f"{stem}.png",
                      title=f"configuration map: {args.workpiece} workpiece, {path.name} pattern, {cmap.meta['flags']}"),
             plot_map_cylinder(cmap, file=out / f"{stem}_cylinder.png")]
    black = cmap.black
    print(f"map: {cmap.n_angles} table angles x {cmap.n_locations} locations "
          f"(dt {cmap.dt:g} s, scan {path.duration:g} s), flags {cmap.meta['flags']}")
    print(f"built in {t_build:.2f} s (kinematic {cmap.meta['time_kinematic_s']:.2f} s, collision "
          f"{cmap.meta['time_collision_s']:.2f} s for {cmap.meta['n_collision_queries']} SceneGraph queries)")
    print(f"free fraction {cmap.free_fraction():.1%}; locations with no free angle: {int(black.all(0).sum())}; "
          f"table angles free for the whole path: {int((~black).all(1).sum())}")
    for f in files:
        print(f"wrote {f}")
    return 0


def add_path_arguments(p: argparse.ArgumentParser) -> None:
    """Options that choose a scan path (shared by the commands that plan one)."""
    from scancell.models.cell import WORKPIECES
    from scancell.planning.scan_paths import PATTERNS

    p.add_argument("--workpiece", default="cylinder", choices=sorted(WORKPIECES), help="workpiece on the table (default cylinder)")
    p.add_argument("--pattern", choices=PATTERNS, default=None,
                   help="predefined scan pattern (default: the one for the workpiece class)")
    p.add_argument("--path", metavar="FILE", help="a scan path file (CSV x_mm,y_mm,z_mm,yaw_deg,pitch_deg,roll_deg or NPZ) instead of a pattern")
    p.add_argument("--dt", type=float, default=None, metavar="S", help="time step per location (default 0.2 s or the file's)")
    p.add_argument("--standoff", type=float, default=150.0, metavar="MM", help="probe stand-off 100-200 mm (default 150)")


def register(sub: argparse._SubParsersAction) -> None:
    from scancell.planning import kinematics as K

    p = sub.add_parser(
        "ik",
        help="closed-form IK of one location: the valid branches with their V+ flags",
        description=(
            "Solve the arm's closed-form IK for a probe location given in the table_top "
            "(workpiece) frame at a table angle, and print every valid branch of the 8 "
            "with its configuration flags (RIGHTY/LEFTY ABOVE/BELOW NOFLIP/FLIP)."
        ),
    )
    # Six named positionals, not nargs=6 with a tuple metavar: argparse cannot format a
    # tuple metavar of a positional on Python 3.10/3.11 (--help and usage errors crash).
    for name, unit in zip(_LOCATION_FIELDS, ("mm",) * 3 + ("deg (Z-Y-Z Euler, as in V+)",) * 3):
        p.add_argument(name.lower(), type=float, metavar=name, help=f"{name} in {unit}")
    p.add_argument("--table-angle", type=float, default=0.0, metavar="DEG", help="table angle (default 0)")
    p.add_argument("--flange", action="store_true",
                   help="the location is the flange pose in the arm base frame (no table, no probe)")
    p.set_defaults(func=_ik)

    p = sub.add_parser(
        "map",
        help="build the configuration map f_R(table angle, location) of a scan: NPZ + PNG",
        description=(
            "Evaluate f_R on a grid of table angles x the scan path's locations (IK with the "
            "scan's configuration flags, joint range, wrist singularity, SceneGraph clearance) "
            "and write the map (NPZ), the path (CSV) and two pictures (PNG)."
        ),
    )
    add_path_arguments(p)
    p.add_argument("--out", default="out/map", metavar="DIR", help="output folder (default out/map)")
    p.add_argument("--angles", type=int, default=360, help="number of table angles over 360 deg (default 360)")
    p.add_argument("--flags", default=K.DEFAULT_FLAGS,
                   help="arm configuration flags, or 'best' for the branch with the most free area "
                        "(default %(default)s)")
    p.add_argument("--margin", type=float, default=20.0, metavar="MM", help="clearance margin for f_R = 1 (default 20 mm)")
    p.add_argument("--exponent", type=float, default=0.2, help="joint-range shape exponent e of Eq. 1 (default 0.2)")
    p.add_argument("--no-collision", action="store_true", help="kinematic factors only (no SceneGraph)")
    p.add_argument("--workers", type=int, default=None, help="processes for the collision queries (default: cores)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_map)

    p = sub.add_parser(
        "compare",
        help="compare the table planners on a suite of maps (table + PNG plots)",
        description=("Run every table planner (optimum with pauses, its lattice form, the closed-loop policy, "
                     "Ray Shooting and its options, local maxima, Algorithm 1 alone) on a suite of maps, score "
                     "each plan with the one path cost against the optimum and a certified lower bound, and "
                     "write compare.txt, compare.json and PNG figures.  The 'unseen' suite (default) is a "
                     "generator the planners were not tuned on: 3 sizes, 10-40 % forbidden, maps that need "
                     "pauses, corridors that turn the table back."),
    )
    p.add_argument("--out", default="out/compare", metavar="DIR",
                   help="output folder: table, JSON, PNG (default out/compare)")
    p.add_argument("--suite", choices=("unseen", "random"), default="unseen",
                   help="unseen: 3 sizes x --per-size maps; random: pattern maps + --maps random maps (default %(default)s)")
    p.add_argument("--per-size", type=int, default=12, help="unseen suite: maps per size (default 12: 36 maps)")
    p.add_argument("--maps", type=int, default=20, help="random suite: number of seeded random maps (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed offset of the suite (default 0)")
    p.add_argument("--no-patterns", action="store_true", help="random suite: skip the pattern maps of the cell")
    p.add_argument("--angles", type=int, default=120, help="table angles of the pattern maps (default 120)")
    p.add_argument("--plots", type=int, default=3, help="maps to draw (default 3)")
    p.add_argument("--no-lower-bound", action="store_true", help="skip the certified lower bound per map")
    p.add_argument("--bound-seconds", type=float, default=BOUND_SECONDS, metavar="S",
                   help=f"the lower bound's time budget per map location (default {BOUND_SECONDS:g} s, plus 25 %% "
                        "for the envelope's tree: 96 min for the 36-map suite measured with --jobs 2 on 2 cores; more "
                        "time reaches finer corridor levels, a tighter bound)")
    p.add_argument("--no-robustness", action="store_true",
                   help="skip the closed-loop policy runs from a disturbed start with speed noise")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="plan the maps in N processes at once (default 1).  The bound's budget is wall-clock "
                        "time, so its figures depend on the load; docs/planners.md's were measured with 2 on 2 cores")
    p.add_argument("--figures", metavar="DIR", default=None,
                   help="also draw the paper's Fig. 4, 5, 7, 8 into DIR (e.g. docs/figures)")
    p.set_defaults(func=_compare)

    from scancell.planning import layout_cli

    layout_cli.register(sub)


def _compare(args) -> int:
    from scancell.planning.compare import run_compare

    run_compare(args.out, suite=args.suite, n_maps=args.maps, seed=args.seed, patterns=not args.no_patterns,
                n_angles=args.angles, n_plots=args.plots, per_size=args.per_size,
                lower_bound=not args.no_lower_bound, robustness=not args.no_robustness,
                bound_seconds=args.bound_seconds, jobs=args.jobs)
    if args.figures:
        from scancell.planning.plots import paper_figures

        for f in paper_figures(args.figures):
            print(f"wrote {f}")
    return 0

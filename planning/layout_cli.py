"""``scancell layout``: sweep table placements and part setups on Dask distributed."""

from __future__ import annotations

import argparse

from scancell.planning.kinematics import DEFAULT_FLAGS
import math

import numpy as np

from scancell import units


def parse_values(text: str, name: str, allow_range: bool = False) -> tuple:
    """'400' -> (400,), '350,450,550' -> the list, 'A:B:N' -> N values from A to B;
    with ``allow_range`` (Latin hypercube) 'A:B' and 'A:B:N' are the interval (A, B)."""
    parts = text.split(":")
    try:
        if len(parts) == 3 and allow_range:
            int(parts[2])
            return ("range", float(parts[0]), float(parts[1]))
        if len(parts) == 3:
            n = int(parts[2])
            if n < 1:
                raise ValueError
            return tuple(np.linspace(float(parts[0]), float(parts[1]), n))
        if len(parts) == 2:
            if not allow_range:
                raise ValueError
            return ("range", float(parts[0]), float(parts[1]))
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        form = "V, V1,V2,..., A:B:N" + (" or A:B" if allow_range else "")
        raise ValueError(f"{name} {text!r}: expected {form} (numbers; N a count >= 1)") from None
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name} {text!r}: values must be finite")
    return vals


_AXES = (("table_x", "--table-x", units.mm_to_m), ("table_y", "--table-y", units.mm_to_m),
         ("table_z", "--table-z", units.mm_to_m), ("part_yaw", "--part-yaw", units.deg_to_rad),
         ("part_offset", "--part-offset", units.mm_to_m))


def setups_from_args(args):
    from scancell.planning import layout_study as L

    specs = {k: parse_values(getattr(args, k), flag, allow_range=bool(args.samples)) for k, flag, _ in _AXES}
    conv = {k: c for k, _, c in _AXES}
    if args.samples:
        ranges = {}
        for k, flag, _ in _AXES:
            v = specs[k]
            if v[0] == "range":
                lo, hi = v[1], v[2]
            elif len(v) == 1:
                lo = hi = v[0]
            else:
                raise ValueError(f"{flag} {getattr(args, k)!r}: with --samples give a range A:B or one value")
            ranges[k] = (float(conv[k](lo)), float(conv[k](hi)))
        return L.lhs_setups(args.samples, ranges, seed=args.seed)
    return L.grid_setups(*[[float(conv[k](v)) for v in specs[k]] for k, _, _ in _AXES])


def _layout(args) -> int:
    from pathlib import Path

    from scancell.atomic import write_text
    from scancell.planning import layout_engine as E
    from scancell.planning import layout_study as L

    for name, lo in (("workers", 1), ("retries", 0), ("top", 0), ("samples", 0)):
        if getattr(args, name) < lo:
            raise ValueError(f"--{name} must be >= {lo}, got {getattr(args, name)}")
    out = Path(args.out)
    config = L.StudyConfig(n_angles=args.angles, dt=args.dt, standoff=units.mm_to_m(args.standoff),
                           max_locations=args.max_locations, flags=args.flags,
                           clearance_margin=units.mm_to_m(args.margin), optimal=not args.no_optimal)
    jobs, skipped = L.resolve_jobs(args.workpieces, args.patterns)
    for w, p, why in skipped:
        print(f"skipped {w} / {p}: {why}")
    setups = setups_from_args(args)
    tasks = L.make_tasks(setups, jobs)
    scheduler = "serial" if args.serial else args.scheduler
    print(f"layout study: {len(setups)} setups x {len(jobs)} scans ({', '.join(f'{w}/{p}' for w, p in jobs)}) "
          f"= {len(tasks)} tasks; maps {config.n_angles} angles; results {out / 'results.jsonl'}")
    out.mkdir(parents=True, exist_ok=True)
    run = E.run_study(tasks, config, out / "results.jsonl", scheduler=scheduler, n_workers=args.workers,
                      retries=args.retries, progress=not args.quiet)
    print(f"{run.engine or 'nothing to run'}: {run.n_computed} computed, {run.n_resumed} resumed from the file"
          + (f" ({run.n_torn} torn line cut)" if run.n_torn else "") + f", {run.n_failed} failed, "
          f"{run.wall_s:.1f} s")
    records = run.records
    if not records:
        print("no results")
        return 1
    L.write_csv([{k: v for k, v in r.items()} for r in records], out / "tasks.csv")
    ranked = L.rank_setups(L.score_setups(records, n_jobs=len(jobs)))
    L.write_csv([dict(rank=i + 1, **s.row()) for i, s in enumerate(ranked)], out / "layouts.csv")
    files = [out / "results.jsonl", out / "tasks.csv", out / "layouts.csv"]
    if ranked:
        files.append(L.plot_heatmap(ranked, out / "heatmap.png",
                                    title=f"layout study: {', '.join(f'{w}/{p}' for w, p in jobs)}, "
                                          f"{len(ranked)} setups, maps {config.n_angles} angles"))
        best = ranked[0]
        # The scenario carries the setup only if its schema has a part setup, or the
        # part sits centred and unturned; else the best such setup is written.
        can_place = L.scenario_places_parts()
        chosen = next((s for s in ranked if can_place or (s.setup.part_yaw == 0 and s.setup.part_offset == 0)), None)
        if chosen is not best:
            print(f"note: the scenario schema has no part setup (layout.part_xy_mm / part_yaw_deg); the scenario "
                  f"files hold the best setup with a centred, unturned part"
                  + (f" (#{ranked.index(chosen) + 1}, {chosen.setup.key})" if chosen else ": none in this study"))
        for w, p in jobs if chosen else []:
            f = out / f"best_{w}_{p}.yaml"
            text = L.scenario_yaml(chosen.setup, w, p, config,
                                   comment=f"Setup {chosen.setup.key}, #{ranked.index(chosen) + 1} of {len(ranked)} "
                                           f"in a layout study.\nscancell simulate --scenario {f}")
            write_text(f, text)
            files.append(f)
        print(f"best of {len(ranked)} setups (blocked locations, locations on black, total cost, min clearance):")
        print(f"  {'#':>2} {'x mm':>7} {'y mm':>7} {'z mm':>6} {'yaw':>6} {'off mm':>6} {'blocked':>7} {'black':>5} "
              f"{'RS cost':>8} {'pauses':>6} {'opt cost':>8} {'free':>5} {'clear mm':>8} {'margin':>7}")
        for i, s in enumerate(ranked[: args.top]):
            e = s.setup.to_edge()
            print(f"  {i + 1:>2} {e['table_x_mm']:7.1f} {e['table_y_mm']:7.1f} {e['table_z_mm']:6.1f} "
                  f"{e['part_yaw_deg']:6.1f} {e['part_offset_mm']:6.1f} {s.n_blocked:7d} {s.rs_black:5d} "
                  f"{s.rs_cost:8.2f} {s.rs_pauses:6d} {s.opt_cost:8.2f} {s.free_fraction:5.1%} "
                  f"{s.min_clearance_mm:8.1f} {s.joint_margin_deg:6.1f}d")
    if len(ranked) < len(setups):
        print(f"{len(setups) - len(ranked)} setups unfinished (failed tasks): run the same command again to retry them")
    for f in files:
        print(f"wrote {f}")
    return 0 if run.complete else 1


def register(sub: argparse._SubParsersAction) -> None:
    from scancell.models.cell import WORKPIECES
    from scancell.planning.scan_paths import PATTERNS

    p = sub.add_parser(
        "layout",
        help="cell design: sweep table placements and part setups over a part catalogue (Dask)",
        description=(
            "For every setup (table x, y, top height; part yaw and offset on the table) and every "
            "(workpiece, pattern): generate the cell, build the configuration map, plan the optimum and "
            "Ray Shooting, and score free fraction, pauses, path cost, clearance and joint-limit margin. "
            "Tasks run on a Dask LocalCluster (or --scheduler ADDRESS); results stream into OUT/results.jsonl, "
            "so an interrupted study resumes where it stopped (same command). Writes tasks.csv, layouts.csv "
            "(ranked), heatmap.png and the best setup as scenario files for 'scancell simulate'. "
            "Values: V, V1,V2,... or A:B:N (N values from A to B); with --samples, ranges A:B (A:B:N counts as A:B); "
            "a value starting with - needs the = form: --table-y=-150:150:5."
        ),
    )
    p.add_argument("--workpieces", nargs="+", default=["cylinder"], choices=sorted(WORKPIECES), metavar="NAME",
                   help=f"the part catalogue ({', '.join(sorted(WORKPIECES))}; default cylinder)")
    p.add_argument("--patterns", nargs="+", choices=PATTERNS, default=None, metavar="NAME",
                   help="scan patterns, each tried on every workpiece it fits (default: each workpiece's own)")
    p.add_argument("--table-x", default="350:550:5", metavar="MM", help="table axis x in the arm base frame (default 350:550:5)")
    p.add_argument("--table-y", default="-150:150:5", metavar="MM", help="table axis y (default -150:150:5)")
    p.add_argument("--table-z", default="100", metavar="MM", help="table top height (default 100)")
    p.add_argument("--part-yaw", default="0", metavar="DEG", help="part turned on the table about its axis (default 0)")
    p.add_argument("--part-offset", default="0", metavar="MM",
                   help="part centre off the table axis, along the table's x at angle 0 (default 0)")
    p.add_argument("--samples", type=int, default=0, metavar="N",
                   help="N Latin hypercube samples over the ranges A:B instead of the grid")
    p.add_argument("--seed", type=int, default=0, help="Latin hypercube seed (default 0)")
    p.add_argument("--angles", type=int, default=72, help="table angles of each map (default 72, 5 deg)")
    p.add_argument("--max-locations", type=int, default=0, metavar="N", help="first N locations of each path (default all)")
    p.add_argument("--dt", type=float, default=0.2, metavar="S", help="time step per location (default 0.2 s)")
    p.add_argument("--standoff", type=float, default=150.0, metavar="MM", help="probe stand-off (default 150)")
    p.add_argument("--flags", default=DEFAULT_FLAGS, help="arm configuration flags of the scans (default %(default)s)")
    p.add_argument("--margin", type=float, default=20.0, metavar="MM", help="clearance margin of f_R (default 20 mm)")
    p.add_argument("--no-optimal", action="store_true", help="plan Ray Shooting only (the optimum is the slow part)")
    p.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="an existing Dask scheduler (tcp://host:8786) instead of a LocalCluster")
    p.add_argument("--serial", action="store_true", help="run in this process (no engine; the reference)")
    p.add_argument("--retries", type=int, default=2, help="re-runs of a task that raises (default 2)")
    p.add_argument("--top", type=int, default=5, help="best setups to list (default 5)")
    p.add_argument("--out", default="out/layout", metavar="DIR", help="output folder (default out/layout)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_layout)

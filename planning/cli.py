"""Planning subcommands: ``scancell ik`` (and, as they land, ``map``)."""

from __future__ import annotations

import argparse

import numpy as np

from scancell import units


def _ik(args) -> int:
    from scancell.planning import kinematics as K

    loc = np.array(args.location, dtype=float)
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


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ik",
        help="closed-form IK of one location: the valid branches with their V+ flags",
        description=(
            "Solve the arm's closed-form IK for a probe location given in the table_top "
            "(workpiece) frame at a table angle, and print every valid branch of the 8 "
            "with its configuration flags (RIGHTY/LEFTY ABOVE/BELOW NOFLIP/FLIP)."
        ),
    )
    p.add_argument("location", nargs=6, type=float, metavar=("X", "Y", "Z", "YAW", "PITCH", "ROLL"),
                   help="mm and degrees (Z-Y-Z Euler, as in V+)")
    p.add_argument("--table-angle", type=float, default=0.0, metavar="DEG", help="table angle (default 0)")
    p.add_argument("--flange", action="store_true",
                   help="the location is the flange pose in the arm base frame (no table, no probe)")
    p.set_defaults(func=_ik)

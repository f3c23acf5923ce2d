"""``scancell table-emulator``: the rotary table device on a pty or a TCP port."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

from scancell import limits

from .table_params import TableParams


def _tcp_port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{port} is not a TCP port (0..65535; 0: any free port)")
    return port


def _number(lo: float, hi: float, lo_open: bool = True, unit: str = ""):
    """argparse type: a finite float in (lo, hi] (or [lo, hi] with lo_open=False)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        inside = (lo < v if lo_open else lo <= v) and v <= hi
        if not (math.isfinite(v) and inside):
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(f"{text} is outside {left}{lo:g}, {hi:g}]{' ' + unit if unit else ''}")
        return v
    return parse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "table-emulator",
        help="run the rotary table firmware in real time behind a pty or TCP port",
        description=(
            "Emulate the rotary table: its firmware and motor physics in real time, "
            "answering the ASCII protocol, version 2 (docs/protocol.md).  Prints the pty "
            "path (or socket:// URL) to connect to, then runs until Ctrl-C / SIGTERM.  "
            "TCP mode serves one controller at a time (a second connect is refused)."
        ),
    )
    d = TableParams()
    ctrl = d.controller
    where = p.add_mutually_exclusive_group()
    where.add_argument("--pty", action="store_true", help="serve on a new pseudo-terminal (default)")
    where.add_argument("--tcp", type=_tcp_port, metavar="PORT", help="serve on TCP PORT instead (0: any free port)")
    p.add_argument("--host", default="127.0.0.1", help="TCP address to listen on (default %(default)s)")
    p.add_argument("--trigger-hz", type=_number(0.0, 1e5, unit="Hz"), default=None, metavar="HZ",
                   help="latch the position HZ times a second, like a probe's sync pulse (0 < HZ <= 1e5)")
    p.add_argument("--speed", type=_number(0.0, ctrl.max_speed_deg_s, unit="deg/s"),
                   default=ctrl.default_speed_deg_s, metavar="DEG_S",
                   help=f"power-up top speed S, deg/s, in (0, {ctrl.max_speed_deg_s:g}] (default %(default)s)")
    p.add_argument("--accel", type=_number(0.0, ctrl.max_accel_deg_s2, unit="deg/s^2"),
                   default=ctrl.default_accel_deg_s2, metavar="DEG_S2",
                   help=f"power-up acceleration A, deg/s^2, in (0, {ctrl.max_accel_deg_s2:g}] (default %(default)s)")
    lo, hi = limits.WORKPIECE_INERTIA_RANGE
    p.add_argument("--workpiece-inertia", type=_number(lo, hi, lo_open=False, unit="kg m^2"),
                   default=d.mechanics.workpiece_inertia, metavar="KG_M2",
                   help=f"workpiece inertia about the table axis, in [{lo:g}, {hi:g}] (default %(default)s)")
    p.add_argument("--no-feedforward", action="store_true", help="run the velocity loop as a bare PID")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from .emulator import TableEmulator, run_emulator

    d = TableParams()
    ctrl = d.controller
    params = replace(
        d,
        controller=replace(ctrl, default_speed_deg_s=args.speed, default_accel_deg_s2=args.accel,
                           feedforward=not args.no_feedforward),
        mechanics=replace(d.mechanics, workpiece_inertia=args.workpiece_inertia),
    )
    try:
        emu = TableEmulator(params, tcp_port=args.tcp, host=args.host, trigger_hz=args.trigger_hz)
    except OSError as err:
        raise ValueError(f"--tcp {args.tcp} on {args.host}: cannot listen ({err.strerror})") from None
    return run_emulator(emu)

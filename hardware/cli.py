"""``scancell table-emulator``: the rotary table device on a pty or a TCP port."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

from scancell import limits
from scancell.units import deg_to_rad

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
    p.add_argument("--start-angle", type=float, default=0.0, metavar="DEG",
                   help="table angle at power-up, deg (the encoder reads it at rest; default %(default)s)")
    p.add_argument("--firmware", choices=("python", "avr"), default="python",
                   help="python: the firmware core (default); avr: the C firmware of hardware/avr/ on a "
                        "simulated ATmega2560 (simavr), paced to the wall clock, on a pty.  The AVR's numbers "
                        "are compiled in (hardware/avr/table_params.h): --speed, --accel and --no-feedforward "
                        "need a regenerated header there; --workpiece-inertia changes only the physics")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from .emulator import TableEmulator, run_emulator

    d = TableParams()
    if args.trigger_hz is not None and args.trigger_hz <= 0:
        raise ValueError("--trigger-hz must be > 0")
    if not abs(args.start_angle) <= d.controller.max_position_deg:
        raise ValueError(f"--start-angle must be within +-{d.controller.max_position_deg} deg, got {args.start_angle}")
    ctrl = d.controller
    params = replace(
        d,
        controller=replace(ctrl, default_speed_deg_s=args.speed, default_accel_deg_s2=args.accel,
                           feedforward=not args.no_feedforward),
        mechanics=replace(d.mechanics, workpiece_inertia=args.workpiece_inertia),
    )
    if args.firmware == "avr":
        return _run_avr(args, d, params)
    try:
        emu = TableEmulator(params, tcp_port=args.tcp, host=args.host, trigger_hz=args.trigger_hz)
    except OSError as err:
        raise ValueError(f"--tcp {args.tcp} on {args.host}: cannot listen ({err.strerror})") from None
    if args.start_angle:
        sim = emu.sim
        sim.plant.set_angle(deg_to_rad(args.start_angle))
        sim.state = sim.controller.initial_state(sim.plant.counts)
    return run_emulator(emu)


def _run_avr(args: argparse.Namespace, d: TableParams, params: TableParams) -> int:
    from .avr_table import AvrTableEmulator, run_avr_emulator

    if args.tcp is not None:
        raise ValueError("--tcp: the AVR firmware is served on a pty only (its UART); drop --tcp or use "
                         "--firmware python")
    compiled = [flag for flag, changed in (
        ("--speed", args.speed != d.controller.default_speed_deg_s),
        ("--accel", args.accel != d.controller.default_accel_deg_s2),
        ("--no-feedforward", args.no_feedforward)) if changed]
    if compiled:
        raise ValueError(f"{', '.join(compiled)}: compiled into the AVR firmware; change TableParams, run "
                         "`python -m scancell.hardware.avr_header` and `make -C hardware/avr`, or use "
                         "--firmware python")
    emu = AvrTableEmulator(params, trigger_hz=args.trigger_hz)
    if args.start_angle:
        emu.sim.power_up_at(deg_to_rad(args.start_angle))
    return run_avr_emulator(emu)

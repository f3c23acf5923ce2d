"""The ``scancell`` command line: one subcommand per job, each a thin layer.

Each room registers its own subcommands through the ``register(subparsers)`` of its
``cli`` module (``planning``: ik, map, compare; ``hardware``: table-emulator;
``diagrams``: simulate, scan, table-bridge; this package: demo).  ``register`` adds
parsers and sets ``func`` to a callable taking the parsed ``argparse.Namespace`` and
returning an exit code.  The list is static: a room that fails to import is an
error, never a silently missing command.
"""

from __future__ import annotations

import argparse
import sys

from scancell import cell_cli, demo
from scancell.diagrams import cli as diagrams_cli
from scancell.hardware import cli as hardware_cli
from scancell.planning import cli as planning_cli

# The rooms' command modules, in the order --help lists them.
_COMMAND_MODULES = (demo, planning_cli, hardware_cli, diagrams_cli, cell_cli)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="scancell",
        description=(
            "Plan, simulate and drive a robot + rotary-table 3D laser scanning cell. "
            "Locations are probe poses in the workpiece (table_top) frame: X, Y, Z in mm "
            "and yaw, pitch, roll in degrees (Z-Y-Z Euler angles, as in Adept V+)."
        ),
        epilog="Run 'scancell COMMAND --help' for the options of one command.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in _COMMAND_MODULES:
        module.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        # An unknown option belongs to the subcommand: its usage, not the top level's.
        (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        (sub.choices.get(args.command) or parser).error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, OSError) as err:
        # Bad input or an unreachable device: a clear message, not a traceback.
        print(f"scancell {args.command}: error: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

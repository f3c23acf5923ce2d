"""The ``scancell`` command line: one subcommand per job, each a thin layer.

Each room contributes its subcommands through a ``register(subparsers)`` function
in the module named in ``_COMMAND_MODULES``; ``register`` adds a parser and sets
``func`` to a callable taking the parsed ``argparse.Namespace`` and returning an
exit code.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that add subcommands, in the order --help lists them.
_COMMAND_MODULES = [
    "scancell.demo",
    "scancell.planning.cli",
    "scancell.planning.compare",
    "scancell.hardware.cli",
    "scancell.diagrams.cli",
    "scancell.diagrams.scan_cli",
    "scancell.diagrams.table_bridge_cli",
    "scancell.export_cli",
]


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
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            # A room without a CLI yet; anything else missing is a real error.
            if err.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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

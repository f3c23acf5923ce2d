"""``scancell table-bridge``: the table's serial port on LCM (see ``table_bridge``).
Heavy imports wait until the command runs, so ``scancell --help`` stays quick."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    from scancell.diagrams.scenario import DEFAULT_TABLE_LCM_URL, LcmTable
    from scancell.hardware.protocol import DEFAULT_BAUDRATE

    d = LcmTable()
    p = subparsers.add_parser(
        "table-bridge",
        help="own the rotary table's serial port and speak LCM (for a !LcmTable scenario)",
        description=(
            "Open the rotary table at --url (a device, a pty from 'scancell table-emulator', "
            "socket://host:port), execute the command batches a !LcmTable diagram publishes on "
            "PREFIX_COMMAND, and publish the table status on PREFIX_STATUS at --status-hz. "
            "Runs until Ctrl-C / SIGTERM; exits with an error if the device vanishes."
        ),
    )
    p.add_argument("--url", required=True, help="the table's pyserial URL (device path, pty path, socket://...)")
    p.add_argument("--lcm-url", default=DEFAULT_TABLE_LCM_URL,
                   help="LCM URL: the scenario's lcm_buses entry of the table's bus (default %(default)s)")
    p.add_argument("--channel-prefix", default=d.channel_prefix, help="channel prefix (default %(default)s)")
    p.add_argument("--status-hz", type=float, default=d.status_hz, metavar="HZ",
                   help="status messages (and H readings) per second (default %(default)s)")
    p.add_argument("--timeout", type=float, default=0.5, metavar="S",
                   help="serial reply timeout (default %(default)s)")
    p.add_argument("--baudrate", type=int, default=DEFAULT_BAUDRATE, metavar="BAUD",
                   help="serial line speed, 8N1 (default %(default)s; docs/protocol.md)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from scancell.diagrams.table_bridge import TableBridge, run_bridge

    if not args.timeout > 0:
        raise ValueError(f"--timeout must be > 0, got {args.timeout}")
    if not args.baudrate > 0:
        raise ValueError(f"--baudrate must be > 0, got {args.baudrate}")
    bridge = TableBridge(args.url, lcm_url=args.lcm_url, channel_prefix=args.channel_prefix,
                         status_hz=args.status_hz, timeout=args.timeout, baudrate=args.baudrate)
    return run_bridge(bridge)

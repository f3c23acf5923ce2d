"""The table drivers' contract: what every table block in a diagram exports.

Transport-free (no Drake, no serial, no LCM): the simulated firmware
(``table_firmware``), the serial driver (``serial_table``) and the LCM driver
(``lcm_table``) all import their port names and their run-time error from here, so
that swapping one driver for another in a scenario changes nothing else in the
diagram.

Inputs of every driver:

- ``table.command``: a ``TableCommandBatch`` (abstract) of protocol commands;
- ``table.trigger``: the probe's sync trigger (1 = a pulse this instant).

Outputs of every driver, in ``OUTPUT_PORTS`` order (each a 1-vector, SI):

- ``table.position_measured`` (rad, multi-turn), ``table.velocity_measured``
  (rad/s), ``table.position_latched`` (rad, at the last trigger), ``table.moving``
  (1 while a motion is in progress).
"""

from __future__ import annotations

COMMAND = "table.command"
TRIGGER = "table.trigger"
POSITION_MEASURED = "table.position_measured"
VELOCITY_MEASURED = "table.velocity_measured"
POSITION_LATCHED = "table.position_latched"
MOVING = "table.moving"

INPUT_PORTS = (COMMAND, TRIGGER)
OUTPUT_PORTS = (POSITION_MEASURED, VELOCITY_MEASURED, POSITION_LATCHED, MOVING)


class TableDriverError(OSError):
    """A hardware table driver failed during a run: the simulation stops with it."""

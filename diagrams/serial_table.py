"""The table over a serial line as a Drake system: ``RotaryTableClient`` behind the
same ``table.*`` ports as the simulated firmware (``table_firmware``).

A thin wrapper: the client formats, sends, parses and retries; this system decides
*when* to talk to the table, and turns the readings into the port values.

Timing (the simulator is paced to the wall clock, so simulated time is real time):

- every ``1/poll_hz`` seconds, **1 ms before** each poll instant, it reads ``H``;
  a system that samples at the poll instant (the planner, every Δt) then sees a
  reading at most 1 ms old;
- **1 ms after** each poll instant it sends the commands of a new batch (a new
  ``seq``), in order (S, A, P: the firmware takes them mid-motion), and, if the
  trigger count changed, reads ``L``.  Drake runs the updates of one instant from
  the state before that instant, so the planner's batch of step t is seen here at
  t + 1 ms: the commands reach the table 1 ms after they were planned, as in the
  simulated firmware (one 1 kHz tick).

With the default 50 Hz and the planner's Δt = 0.2 s, every tenth poll falls on a
planner step.  The sync trigger itself is not a protocol command: on the real table
it is a wire from the probe, on the emulator ``--trigger-hz`` or
``TableEmulator.trigger()``; the ``table.trigger`` input only tells this system when
a new latch is due, and it reads ``L`` at the first poll after the count changed.

Velocity: ``H`` answers the encoder rounded to 0.001°, so the speed is the
least-squares slope of the ``H`` readings of the last ``VELOCITY_WINDOW_S`` (wall-clock
stamped); it lags a changing speed by about half the window (≈ 0.05 s); its noise is
dominated by the wall-clock jitter of the readings, not the 0.001° quantisation.  ``table.moving`` is 1 when the readings of
that window are not all equal.

Errors: a device that cannot be opened or does not answer ``H`` fails in
``__init__`` (at build time, before any motion) with a ValueError naming the url.
During the run, an error reply, a timeout or a vanished device raises
``TableDriverError`` naming the url, the command and the simulated time; the
simulation stops with it (Drake passes the exception through ``AdvanceTo``).
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.common.value import AbstractValue

from scancell.diagrams.leaf_system import CellLeafSystem
from scancell.diagrams.scenario import SerialTable
from scancell.diagrams.table_contract import (OUTPUT_PORTS, TableDriverError, COMMAND, MOVING, POSITION_LATCHED, POSITION_MEASURED, TRIGGER,
                                              VELOCITY_MEASURED)
from scancell.diagrams.table_messages import TableCommandBatch
from scancell.hardware import protocol as pr
from scancell.hardware.readings import VELOCITY_WINDOW_S, motion_from_readings, trim_window  # noqa: F401
from scancell.hardware.table_client import TableError, open_table

# Read H this long before each poll instant, send commands this long after (s).
IO_LEAD_S = 1e-3

# Output vector layout (discrete state).
_POS, _VEL, _LATCHED, _MOVING = range(4)


@dc.dataclass(frozen=True)
class _SerialMemory:
    last_seq: int = 0
    last_trigger: float = 0.0
    readings: tuple = ()  # ((wall time, H rad), ...) within the velocity window
    polls: int = 0
    commands_sent: int = 0


class SerialTableSystem(CellLeafSystem):
    """The table over a serial line (real time; see the module docstring).

    .. pydrake_system::

        name: SerialTableSystem
        input_ports:
        - table.command
        - table.trigger
        output_ports:
        - table.position_measured
        - table.velocity_measured
        - table.position_latched
        - table.moving

    ``table.command`` is a ``TableCommandBatch``; ``table.trigger`` the probe's
    trigger count.  Outputs are 1-vectors (rad, rad/s, rad, 0/1) held in discrete
    state, so the system adds no algebraic loop.  ``client_factory(url, timeout)``
    makes the client (default ``RotaryTableClient``).
    """

    def __init__(self, config: SerialTable, client_factory=None):
        super().__init__()
        if not (config.poll_hz > 0 and config.timeout_s > 0):
            raise ValueError(f"table: !SerialTable poll_hz and timeout_s must be > 0, got "
                             f"{config.poll_hz!r}, {config.timeout_s!r}")
        self.config = config
        self.url = config.url
        # The line's baud rate (docs/protocol.md; default 115200).
        self.client = open_table(config.url, config.timeout_s, client_factory, what="table: !SerialTable url",
                                 baudrate=config.baudrate)
        try:
            theta, latched = self.client.position(), self.client.latched_position()
        except TableError as err:
            self.client.close()
            raise ValueError(f"table: !SerialTable url {config.url!r}: {err}") from None
        self.period = 1.0 / float(config.poll_hz)
        lead = min(IO_LEAD_S, self.period / 4)
        self._mem = self.DeclareAbstractState(AbstractValue.Make(_SerialMemory(readings=((time.monotonic(), theta),))))
        self._out = self.DeclareDiscreteState(np.array([theta, 0.0, latched, 0.0]))
        self._command_port = self.DeclareAbstractInputPort(COMMAND, AbstractValue.Make(TableCommandBatch()))
        self._trigger_port = self.DeclareVectorInputPort(TRIGGER, 1)
        for i, name in enumerate(OUTPUT_PORTS):
            self.DeclareVectorOutputPort(name, 1, lambda c, o, i=i: o.SetAtIndex(0, c.get_discrete_state(self._out).GetAtIndex(i)),
                                         prerequisites_of_calc={self.discrete_state_ticket(self._out)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, lead, self._send)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, self.period - lead, self._read)

    # -- events ----------------------------------------------------------------------------
    def _fail(self, context, what: str, err: Exception):
        raise TableDriverError(f"!SerialTable at {self.url}: {what} failed at t = {context.get_time():.3f} s: "
                               f"{err}; the scan stops") from err

    def _send(self, context, state):
        mem = context.get_abstract_state(self._mem).get_value()
        batch = self._command_port.Eval(context)
        trig = float(self._trigger_port.Eval(context)[0])
        changes = {}
        if batch.seq != mem.last_seq:
            for cmd in batch.commands:
                try:
                    self.client.send(cmd)
                except TableError as err:
                    self._fail(context, f"command {cmd.op} {cmd.value:.6g} (batch {batch.seq})", err)
            changes.update(last_seq=batch.seq, commands_sent=mem.commands_sent + len(batch.commands))
        if trig != mem.last_trigger:
            try:
                latched = self.client.latched_position()
            except TableError as err:
                self._fail(context, "L", err)
            state.get_mutable_discrete_state(self._out).get_mutable_value()[_LATCHED] = latched
            changes.update(last_trigger=trig)
        if changes:
            state.get_mutable_abstract_state(self._mem).set_value(dc.replace(mem, **changes))

    def _read(self, context, state):
        mem = context.get_abstract_state(self._mem).get_value()
        try:
            theta = self.client.position()
        except TableError as err:
            self._fail(context, "H", err)
        now = time.monotonic()
        readings = trim_window(mem.readings + ((now, theta),), now)
        velocity, moving = motion_from_readings(readings)
        out = state.get_mutable_discrete_state(self._out).get_mutable_value()
        out[_POS], out[_VEL], out[_MOVING] = theta, velocity, float(moving)
        state.get_mutable_abstract_state(self._mem).set_value(dc.replace(mem, readings=readings, polls=mem.polls + 1))

    # -- helpers ---------------------------------------------------------------------------
    def memory(self, context) -> _SerialMemory:
        return context.get_abstract_state(self._mem).get_value()

    def close(self) -> None:
        """Close the serial port (the system cannot run after this)."""
        self.client.close()

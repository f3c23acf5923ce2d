"""The table's C firmware in the Drake diagram: the ELF of ``hardware/avr/`` on a
simulated ATmega2560 (simavr), stepped in lockstep with the simulation.

Same ports and constructor as :class:`~scancell.diagrams.table_firmware.TableFirmwareSystem`
(the scenario's ``!SimTable {firmware: avr}`` picks this class instead): every
control period the plant's table joint becomes the LS7366R counter's input (angle
and speed, so a read inside the period sees the angle at that cycle), the period's
commands go in as protocol v2 lines on the UART at the firmware's baud rate, a
trigger edge becomes a pulse on INT4, the AVR runs one period (16 000 cycles), and
the H-bridge duty it left drives ``hardware.plant.motor_torque`` for the next period.

Frames: the firmware counts from its power-up (the counter is cleared at reset);
the system powers it up at ``theta0``, so it adds ``theta0`` to what the firmware
reports and subtracts it from absolute targets (``P``), as a homing offset would.

The simulated MCU's memory is not in the Drake Context (it is the simulator's
SRAM): the system supports one forward simulation per instance.  Advancing a
Context that is behind the AVR (a rewind, or a second Context) raises.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np
from pydrake.common.value import AbstractValue

from scancell.diagrams.leaf_system import CellLeafSystem
from scancell.diagrams.table_contract import (COMMAND, MOVING, POSITION_LATCHED, POSITION_MEASURED, TRIGGER,
                                              VELOCITY_MEASURED)
from scancell.diagrams.table_messages import TableCommandBatch
from scancell.hardware import protocol as pr
from scancell.hardware.plant import motor_torque
from scancell.hardware.table_params import TableParams


@dataclass
class _AvrMemory:
    last_seq: int = 0
    last_trigger: float = 0.0
    next_tag: int = 0
    sent: tuple = ()  # (tag, command text) not yet answered
    replies: int = 0
    errors: int = 0
    # Every refused command: (t, command text, code, name), as TableFirmwareSystem.
    error_log: tuple = ()
    rx: bytes = b""  # a reply line not yet complete

    def __deepcopy__(self, memo):
        return _AvrMemory(self.last_seq, self.last_trigger, self.next_tag, self.sent, self.replies, self.errors,
                          self.error_log, self.rx)


class AvrTableFirmwareSystem(CellLeafSystem):
    """The AVR firmware (in simavr) on the plant's table joint.

    .. pydrake_system::

        name: AvrTableFirmwareSystem
        input_ports:
        - table.command
        - table.trigger
        - table.joint_state
        output_ports:
        - table.actuation
        - table.position_measured
        - table.velocity_measured
        - table.position_latched
        - table.moving

    Ports as :class:`~scancell.diagrams.table_firmware.TableFirmwareSystem`:
    ``table.actuation`` is the joint torque (N m) from the H-bridge duty; the measured
    outputs are what the firmware holds (its last counter reading, its filtered speed,
    its latched count, its motion flag).  Outputs come from state (no algebraic loop).
    """

    def __init__(self, q_index: int, v_index: int, state_size: int, theta0: float = 0.0,
                 params: TableParams | None = None):
        super().__init__()
        from scancell.hardware.avr_table import F_CPU, AvrFirmware, check_firmware_params

        self.params = p = params or TableParams()
        self._qi, self._vi = int(q_index), int(v_index)
        self._n = float(p.gear_ratio)
        self.theta0 = float(theta0)
        self.fw = AvrFirmware()
        check_firmware_params(self.fw.constants, p)
        self._f = F_CPU
        self._tc = self.fw.tick_cycles
        self.dt = self._tc / F_CPU
        self._rpc = p.mechanics.rad_per_count
        self._cpr = p.mechanics.counts_per_motor_turn / math.tau * self._n  # counts per table rad
        self._vs = p.motor.supply_voltage
        self._pwm = p.controller.pwm_steps
        self.fw.set_encoder(0.0, 0.0, self.fw.cycle)  # power-up at theta0: the counter reads 0
        self._c_first = self.fw.boot()  # window k = [c_first + k tc, c_first + (k+1) tc)

        self._mem = self.DeclareAbstractState(AbstractValue.Make(_AvrMemory()))
        self._out = self.DeclareDiscreteState(np.array([0.0, self.theta0, 0.0, self.theta0, 0.0]))
        self._command_port = self.DeclareAbstractInputPort(COMMAND, AbstractValue.Make(TableCommandBatch()))
        self._trigger_port = self.DeclareVectorInputPort(TRIGGER, 1)
        self._joint_port = self.DeclareVectorInputPort("table.joint_state", state_size)
        for i, name in enumerate(("table.actuation", POSITION_MEASURED, VELOCITY_MEASURED, POSITION_LATCHED, MOVING)):
            self.DeclareVectorOutputPort(name, 1, lambda c, o, i=i: o.SetAtIndex(0, c.get_discrete_state(self._out).GetAtIndex(i)),
                                         prerequisites_of_calc={self.discrete_state_ticket(self._out)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.dt, 0.0, self._tick)

    # ------------------------------------------------------------ the tick

    def _command_bytes(self, mem: _AvrMemory, cmd: pr.Command, t: float) -> bytes:
        if cmd.op == pr.MOVE_TO and cmd.value is not None:
            cmd = pr.Command(cmd.op, cmd.value - self.theta0)  # the firmware's frame: 0 at power-up
        tag = mem.next_tag
        mem.next_tag = (tag + 1) % (pr.MAX_TAG + 1)
        line = pr.format_command(cmd, tag)
        mem.sent += ((tag, line.decode("ascii", "replace").strip()),)
        return line

    def _take_replies(self, mem: _AvrMemory, t: float) -> None:
        data = mem.rx + self.fw.uart_read()
        *lines, mem.rx = data.split(pr.CR)
        for line in lines:
            if not line:
                continue
            mem.replies += 1
            answer = pr.parse_reply(line)
            text = line.decode("ascii", "replace")
            for j, (tag, cmd_text) in enumerate(mem.sent):
                if answer is not None and answer.tag == tag:
                    text = cmd_text
                    mem.sent = mem.sent[:j] + mem.sent[j + 1:]
                    break
            if answer is None or isinstance(answer.reply, pr.ErrorReply):
                mem.errors += 1
                code = int(answer.reply.code) if answer is not None else 0
                name = answer.reply.code.name.lower() if answer is not None else "unparsable reply"
                mem.error_log += ((t, text, code, name),)

    def _next_window(self) -> int:
        """The AVR's next control period to run (from its cycle counter: the MCU's
        own state, not a Python member)."""
        return (self.fw.cycle - self._c_first + self._tc // 2) // self._tc

    def _tick(self, context, state):
        t = context.get_time()
        k = round(t / self.dt)
        if k < self._next_window():
            raise RuntimeError(
                f"AvrTableFirmwareSystem: context time {t:.4f} s is behind the simulated AVR "
                f"(at {self._next_window() * self.dt:.4f} s): the MCU's memory is outside the Context, "
                "so a system instance supports one forward simulation only")
        mem = state.get_mutable_abstract_state(self._mem).get_mutable_value()
        x = self._joint_port.Eval(context)
        theta, omega = float(x[self._qi]), float(x[self._vi])
        fw = self.fw
        if self._next_window() < k:  # the simulation started later than t = 0: idle until then
            fw.run_until(self._c_first + k * self._tc)
        start = self._c_first + k * self._tc
        fw.set_encoder((theta - self.theta0) * self._cpr, omega * self._cpr / self._f, start)
        batch = self._command_port.Eval(context)
        if batch.seq != mem.last_seq:
            mem.last_seq = batch.seq
            fw.uart_write(b"".join(self._command_bytes(mem, cmd, t) for cmd in batch.commands))
        trig = float(self._trigger_port.Eval(context)[0])
        if trig != mem.last_trigger:
            mem.last_trigger = trig
            fw.trigger_at(start)
        fw.run_until(start + self._tc)
        fw.take_duty_events()  # the duty history is for the device model; here: the duty now
        self._take_replies(mem, t)
        duty = fw.duty / self._pwm
        tau_joint = self._n * motor_torque(self.params, duty * self._vs, omega * self._n)
        counts = fw.read("g_counts")
        speed = fw.read("g_speed_q16") / 65536.0 * self._rpc / self.dt
        state.get_mutable_discrete_state(self._out).set_value(np.array([
            tau_joint, self.theta0 + counts * self._rpc, speed,
            self.theta0 + fw.read("g_latched") * self._rpc, float(fw.read("g_moving"))]))

    def memory(self, context) -> _AvrMemory:
        return context.get_abstract_state(self._mem).get_value()

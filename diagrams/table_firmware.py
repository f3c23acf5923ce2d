"""The table firmware as a Drake system: the firmware core of ``scancell.hardware``
stepped at its loop rate against the MultibodyPlant's table joint.

The controller (``TableController``: profile, PID, encoder decoding, latch, command
handling) is the same object the device emulator runs; only the physics differ: here
the plant's table joint is the motor + gears + disc (the actuator's gear ratio and
rotor inertia give the reflected inertia), and ``hardware.plant.motor_torque`` is the
motor's electrical law.  The Drake plant has no gear Coulomb friction (the emulator's
``TablePlant`` has); the firmware's friction feedforward then pushes slightly ahead,
which the PID absorbs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from scancell.diagrams.table_messages import TableCommandBatch
from scancell.hardware.firmware import ControllerState, TableController
from scancell.hardware.protocol import ErrorReply, format_command
from scancell.hardware.plant import motor_torque
from scancell.hardware.table_params import TableParams

from scancell.diagrams.table_contract import (COMMAND, MOVING, POSITION_LATCHED, POSITION_MEASURED, TRIGGER,
                                              VELOCITY_MEASURED)


@dataclass
class _FirmwareMemory:
    ctrl: ControllerState
    last_seq: int = 0
    last_trigger: float = 0.0
    replies: int = 0
    errors: int = 0
    # Every refused command: (t, command text, code, name); a tuple, so copies share it.
    error_log: tuple = ()

    def __deepcopy__(self, memo):
        # Drake clones abstract state on every update; ControllerState.copy() is a
        # full copy of plain fields, much cheaper than a generic deepcopy.
        return _FirmwareMemory(self.ctrl.copy(), self.last_seq, self.last_trigger, self.replies, self.errors,
                               self.error_log)


class TableFirmwareSystem(LeafSystem):
    """The table's controller on the plant's table joint.

    .. pydrake_system::

        name: TableFirmwareSystem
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

    ``table.joint_state`` is the plant's model-instance state; ``q_index`` and
    ``v_index`` pick the table joint in it.  ``table.actuation`` is the joint torque
    (N m), gear ratio times the motor torque.  Outputs come from state, so the system
    adds no algebraic loop.
    """

    def __init__(self, q_index: int, v_index: int, state_size: int, theta0: float = 0.0,
                 params: TableParams | None = None):
        super().__init__()
        self.params = params or TableParams()
        self.controller = TableController(self.params)
        self._qi, self._vi = int(q_index), int(v_index)
        self._n = float(self.params.gear_ratio)
        self.theta0 = float(theta0)
        ctrl0 = self.controller.initial_state(self.controller.counts_from_angle(self.theta0))
        self._mem = self.DeclareAbstractState(AbstractValue.Make(_FirmwareMemory(ctrl0)))
        # [torque, position, speed, latched, moving]
        self._out = self.DeclareDiscreteState(np.array([0.0, self.theta0, 0.0, self.theta0, 0.0]))
        self._command_port = self.DeclareAbstractInputPort(COMMAND, AbstractValue.Make(TableCommandBatch()))
        self._trigger_port = self.DeclareVectorInputPort(TRIGGER, 1)
        self._joint_port = self.DeclareVectorInputPort("table.joint_state", state_size)
        for i, name in enumerate(("table.actuation", POSITION_MEASURED, VELOCITY_MEASURED, POSITION_LATCHED, MOVING)):
            self.DeclareVectorOutputPort(name, 1, lambda c, o, i=i: o.SetAtIndex(0, c.get_discrete_state(self._out).GetAtIndex(i)),
                                         prerequisites_of_calc={self.discrete_state_ticket(self._out)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.params.controller.dt, 0.0, self._tick)

    def _tick(self, context, state):
        # ``state`` is already Drake's copy of the context's state: change it in place.
        mem = state.get_mutable_abstract_state(self._mem).get_mutable_value()
        x = self._joint_port.Eval(context)
        theta, omega = float(x[self._qi]), float(x[self._vi])
        ctrl, s = self.controller, mem.ctrl
        counts = ctrl.counts_from_angle(theta)
        batch = self._command_port.Eval(context)
        if batch.seq != mem.last_seq:
            mem.last_seq = batch.seq
            for cmd in batch.commands:
                reply = ctrl.command(s, cmd, counts)
                mem.replies += 1
                if isinstance(reply, ErrorReply):
                    mem.errors += 1
                    text = format_command(cmd).decode("ascii", "replace").strip()
                    mem.error_log += ((context.get_time(), text, int(reply.code), reply.code.name.lower()),)
        trig = float(self._trigger_port.Eval(context)[0])
        if trig != mem.last_trigger:
            mem.last_trigger = trig
            ctrl.latch(s, counts)
        duty = ctrl.step(s, counts)
        tau_joint = self._n * motor_torque(self.params, ctrl.voltage(duty), omega * self._n)
        state.get_mutable_discrete_state(self._out).set_value(
            np.array([tau_joint, ctrl.position(s), s.speed, ctrl.latched_position(s), float(s.moving)]))

    def memory(self, context) -> _FirmwareMemory:
        return context.get_abstract_state(self._mem).get_value()

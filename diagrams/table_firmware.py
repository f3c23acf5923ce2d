"""The table firmware as a Drake system: the firmware core of ``scancell.hardware``
stepped at its loop rate against the MultibodyPlant's table joint.

The controller (``TableController``: profile, PID, encoder decoding, latch, command
handling) is the same object the device emulator runs; only the physics differ: here
the plant's table joint is the motor + gears + disc (the actuator's gear ratio and
rotor inertia give the reflected inertia), and ``hardware.plant.motor_torque`` is the
motor's electrical law.  The Drake plant has no gear Coulomb friction (the emulator's
``TablePlant`` has); the firmware's friction feedforward then pushes slightly ahead,
which the PID absorbs.

All of the firmware's state is numeric discrete state: the controller's vector
(``ControllerState.x``), the command bookkeeping, a log of refused commands and the
outputs.  Drake's copies of it on each tick are vector copies (no Python object is
copied) and the outputs are state output ports (no Python call to read them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from pydrake.common.value import AbstractValue

from scancell.diagrams.leaf_system import CellLeafSystem
from scancell.diagrams.table_messages import TableCommandBatch
from scancell.hardware import protocol as pr
from scancell.hardware.firmware import (K_RAD_PER_COUNT, STATE_SIZE, ControllerState, TableController,
                                        counts_of_angle_kernel, field_index, latch_kernel, tick_kernel)
from scancell.hardware.plant import shaft_torque_kernel
from scancell.hardware.table_params import TableParams

from scancell.diagrams.table_contract import (COMMAND, MOVING, POSITION_LATCHED, POSITION_MEASURED, TRIGGER,
                                              VELOCITY_MEASURED)


# Refused commands kept in the log (their count, ``errors``, is always exact).
ERROR_LOG_ROWS = 64
_OPS = "".join(sorted(pr.OPS))  # an op's code in the log is its index here (-1: another op)
# The memory vector: the controller's state, then [seq of the last batch done,
# trigger count seen, replies, errors], then the error log (rows [t, op, value, code]).
_SEQ, _TRIG, _REPLIES, _ERRORS = range(STATE_SIZE, STATE_SIZE + 4)
_LOG = STATE_SIZE + 4
_SPEED, _MOVING, _LATCHED, _TICKS = (field_index(name) for name in ("speed", "moving", "latched_counts", "ticks"))
_MEMORY_SIZE = _LOG + 4 * ERROR_LOG_ROWS


@dataclass(frozen=True)
class FirmwareMemory:
    """What the firmware remembers, read from a context (``TableFirmwareSystem.memory``)."""

    ctrl: ControllerState
    last_seq: int
    last_trigger: float
    replies: int
    errors: int
    # The first ERROR_LOG_ROWS refused commands: (t, command text, code, name).
    error_log: tuple


# The joint kernel's constants (TableFirmwareSystem._jk): gear ratio, the motor's
# torque constant, back-EMF constant, resistance and supply voltage.
_J_N, _J_KT, _J_KE, _J_R, _J_VS = range(5)


@numba.njit(cache=True)
def _joint_tick(m, joint, qi, vi, trigger, k, jk):
    """One firmware tick on the memory vector ``m`` (in place) from the plant's
    joint state: the encoder counter of the joint angle, the latch if the trigger
    count changed, the controller's tick; returns the motor's torque at the joint
    (N m: gear ratio times the shaft torque at the duty's voltage and the motor
    speed) and the measured position (rad) -- what ``TableController`` and
    ``hardware.plant.motor_torque`` do, in one compiled call (the commands, rare,
    are handled before it in Python)."""
    n, vs = jk[_J_N], jk[_J_VS]
    rpc = k[K_RAD_PER_COUNT]
    counts = counts_of_angle_kernel(joint[qi], rpc)
    x = m[:STATE_SIZE]
    if trigger != m[_TRIG]:
        m[_TRIG] = trigger
        latch_kernel(x, counts)
    duty = tick_kernel(x, counts, k)
    return n * shaft_torque_kernel(jk[_J_KT], jk[_J_KE], jk[_J_R], vs, duty * vs, joint[vi] * n), counts * rpc


class TableFirmwareSystem(CellLeafSystem):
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

    State (discrete groups): the memory vector (the controller's state, the
    bookkeeping ``[last seq, last trigger, replies, errors]``, the error log of
    ``ERROR_LOG_ROWS`` x ``[t, op, value, code]``), the joint torque and the measured
    position (the two outputs read on every step: state output ports).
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
        motor = self.params.motor
        self._jk = np.array([self._n, motor.torque_constant, motor.back_emf_constant, motor.resistance,
                             motor.supply_voltage])
        self._jk.setflags(write=False)
        self._k = self.controller.constants
        self._mem = self.DeclareDiscreteState(np.concatenate([ctrl0.x, np.zeros(_MEMORY_SIZE - STATE_SIZE)]))
        self._tau = self.DeclareDiscreteState(np.zeros(1))
        self._pos = self.DeclareDiscreteState(np.array([self.theta0]))
        self._command_port = self.DeclareAbstractInputPort(COMMAND, AbstractValue.Make(TableCommandBatch()))
        self._trigger_port = self.DeclareVectorInputPort(TRIGGER, 1)
        self._joint_port = self.DeclareVectorInputPort("table.joint_state", state_size)
        self.DeclareStateOutputPort("table.actuation", self._tau)
        self.DeclareStateOutputPort(POSITION_MEASURED, self._pos)
        mem = {self.discrete_state_ticket(self._mem)}
        rpc = self.controller.rad_per_count
        self.DeclareVectorOutputPort(VELOCITY_MEASURED, 1, lambda c, o: o.SetAtIndex(0, self._x(c)[_SPEED]), mem)
        # Before the first tick the latch reads the start angle itself (as the position does).
        self.DeclareVectorOutputPort(
            POSITION_LATCHED, 1,
            lambda c, o: o.SetAtIndex(0, self._x(c)[_LATCHED] * rpc if self._x(c)[_TICKS] else self.theta0), mem)
        self.DeclareVectorOutputPort(MOVING, 1, lambda c, o: o.SetAtIndex(0, self._x(c)[_MOVING]), mem)
        # Unrestricted, so the tick comes before the plant's discrete step of the same
        # instant (Drake: unrestricted, then discrete updates): the torque computed
        # from the joint state at t drives the plant over [t, t + dt], as on the
        # device; and a command sent at t (the planner's own unrestricted update) is
        # seen at the next tick.  The state is numeric: Drake's copies are vector copies.
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.params.controller.dt, 0.0, self._tick)
        # Compile (or load from numba's cache) now, with the argument types of a tick.
        _joint_tick(self._x(self.CreateDefaultContext()).copy(), np.zeros(state_size), self._qi, self._vi,
                    np.float64(0.0), self._k, self._jk)

    def _x(self, context) -> np.ndarray:
        return context.get_discrete_state(self._mem).value()

    def _tick(self, context, state):
        # ``state`` starts as a copy of the context's: change it in place.  The order
        # of a tick: the commands that arrived (with the counter now), the latch, the
        # control step, the outputs (``_joint_tick`` from the latch on).
        # (Few pybind11 calls: one per group read or written; the tick runs at 1 kHz.)
        dv = state.get_mutable_discrete_state()
        m = dv.get_mutable_value(self._mem)
        joint = self._joint_port.Eval(context)
        batch = self._command_port.EvalAbstract(context).get_value()
        if batch.seq != m[_SEQ]:
            self._commands(context, m, batch, self.controller.counts_from_angle(float(joint[self._qi])))
        tau, pos = _joint_tick(m, joint, self._qi, self._vi, self._trigger_port.Eval(context)[0], self._k, self._jk)
        dv.get_mutable_value(self._tau)[0] = tau
        dv.get_mutable_value(self._pos)[0] = pos

    def _commands(self, context, m, batch, counts):
        """A new batch of commands, executed in order (replies counted, refused ones
        logged)."""
        ctrl = self.controller
        m[_SEQ] = batch.seq
        s = ControllerState(m[:STATE_SIZE])
        for cmd in batch.commands:
            reply = ctrl.command(s, cmd, counts)
            m[_REPLIES] += 1
            if isinstance(reply, pr.ErrorReply):
                row = int(m[_ERRORS])
                m[_ERRORS] += 1
                if row < ERROR_LOG_ROWS:
                    value = np.nan if cmd.value is None else float(cmd.value)
                    m[_LOG + 4 * row : _LOG + 4 * row + 4] = (context.get_time(), _OPS.find(cmd.op), value,
                                                              int(reply.code))

    def memory(self, context) -> FirmwareMemory:
        m = self._x(context)
        errors = int(m[_ERRORS])
        log = m[_LOG:].reshape(ERROR_LOG_ROWS, 4)[: min(errors, ERROR_LOG_ROWS)]
        entries = tuple((float(t), _command_text(int(op), value), int(code), pr.ErrorCode(int(code)).name.lower())
                        for t, op, value, code in log)
        return FirmwareMemory(ControllerState(m[:STATE_SIZE].copy()), int(m[_SEQ]), float(m[_TRIG]),
                              int(m[_REPLIES]), errors, entries)


def _command_text(op: int, value: float) -> str:
    """The wire text of a logged command (as the host would have sent it)."""
    name = _OPS[op] if 0 <= op < len(_OPS) else pr.NO_OP
    try:
        return pr.format_command(pr.Command(name, None if np.isnan(value) else value)).decode("ascii").strip()
    except ValueError:  # not sendable as such (unknown op, missing number)
        return f"{name}{'' if np.isnan(value) else value}"

"""The probe's sync trigger and the arm-pose latch.

The probe acquires at a fixed rate; each acquisition fires a trigger that latches
the table encoder (in the table firmware) and the arm pose (here) at the same
instant.  ``probe.trigger`` is the count of triggers so far, a function of time
(no state), so every system sampling it at a trigger instant sees the new count at
that very tick; the arm pose is sampled by a periodic update at the same instants.

The count is read by the table firmware on every 1 kHz tick, so it is a Drake
``SymbolicVectorSystem`` of time (evaluated in C++; a Python output was ~3 us a
tick, ~3 % of the scan simulation), built from the same formula as
``ProbeTrigger.count_at`` (``trigger_count``); the latch is a small Python system.
``ProbeTrigger`` is the diagram of the two, with the ports below.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.symbolic import Variable
from pydrake.symbolic import floor as symbolic_floor
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import SymbolicVectorSystem

from scancell.diagrams.leaf_system import CellLeafSystem


def trigger_count(t, period, floor=math.floor):
    """Triggers fired up to time ``t`` at ``period`` (the first at t = 0 counts), for
    a number t or (with ``floor=pydrake.symbolic.floor``) a symbolic one; the 1e-9
    keeps a trigger instant computed as k * (1 ms ticks) from rounding below k."""
    return floor(t / period + 1e-9)


class ArmLatch(CellLeafSystem):
    """The arm pose sampled at each trigger instant.

    .. pydrake_system::

        name: ArmLatch
        input_ports:
        - arm.state
        output_ports:
        - arm.position_latched

    ``arm.state`` is the plant's state; ``q_indices`` pick the arm joints.
    """

    def __init__(self, period: float, q_indices, state_size: int, q0):
        super().__init__()
        self._qi = np.asarray(q_indices, dtype=int)
        self._x = self.DeclareDiscreteState(np.asarray(q0, dtype=float))
        self.DeclareVectorInputPort("arm.state", state_size)
        self.DeclareStateOutputPort("arm.position_latched", self._x)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._latch)

    def _latch(self, context, discrete_state):
        x = self.get_input_port(0).Eval(context)
        discrete_state.get_mutable_vector(self._x).set_value(x[self._qi])


class ProbeTrigger(Diagram):
    """.. pydrake_system::

        name: ProbeTrigger
        input_ports:
        - arm.state
        output_ports:
        - probe.trigger
        - arm.position_latched

    ``arm.state`` is the plant's model-instance state; ``q_indices`` pick the arm joints.
    """

    def __init__(self, rate_hz: float, q_indices, state_size: int, q0):
        super().__init__()
        self.period = 1.0 / float(rate_hz)
        b = DiagramBuilder()
        t = Variable("t")
        count = b.AddNamedSystem("count", SymbolicVectorSystem(
            time=t, output=[trigger_count(t, self.period, floor=symbolic_floor)]))
        self.latch = b.AddNamedSystem("latch", ArmLatch(self.period, q_indices, state_size, q0))
        b.ExportInput(self.latch.GetInputPort("arm.state"), "arm.state")
        b.ExportOutput(count.get_output_port(), "probe.trigger")
        b.ExportOutput(self.latch.GetOutputPort("arm.position_latched"), "arm.position_latched")
        b.BuildInto(self)

    def count_at(self, t: float) -> int:
        return int(trigger_count(t, self.period))

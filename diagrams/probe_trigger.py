"""The probe's sync trigger and the arm-pose latch.

The probe acquires at a fixed rate; each acquisition fires a trigger that latches
the table encoder (in the table firmware) and the arm pose (here) at the same
instant.  ``probe.trigger`` is the count of triggers so far, a function of time
(no state), so every system sampling it at a trigger instant sees the new count at
that very tick; the arm pose is sampled by a periodic update at the same instants.
"""

from __future__ import annotations

import math

import numpy as np

from scancell.diagrams.leaf_system import CellLeafSystem


class ProbeTrigger(CellLeafSystem):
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
        self._qi = np.asarray(q_indices, dtype=int)
        self._x = self.DeclareDiscreteState(np.asarray(q0, dtype=float))
        self.DeclareVectorInputPort("arm.state", state_size)
        self.DeclareVectorOutputPort("probe.trigger", 1, self._calc_count, prerequisites_of_calc={self.time_ticket()})
        self.DeclareVectorOutputPort("arm.position_latched", 6,
                                     lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).get_value()),
                                     prerequisites_of_calc={self.discrete_state_ticket(self._x)})
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._latch)

    def count_at(self, t: float) -> int:
        return int(math.floor(t / self.period + 1e-9))

    def _calc_count(self, context, out):
        out.SetAtIndex(0, float(self.count_at(context.get_time())))

    def _latch(self, context, discrete_state):
        x = self.get_input_port(0).Eval(context)
        discrete_state.get_mutable_vector(self._x).set_value(x[self._qi])

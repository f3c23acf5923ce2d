"""The online Ray Shooting planner as a Drake system, one step per scan Δt.

At each step k it reads the measured table state, asks the online planner
(``scancell.planning.ray_shooting.RayShootingStepper``) for the step to location
k+1, and turns it into the table's own commands, sent while the table moves (the
firmware takes commands mid-motion and starts a new profile from where it is):

- ``S |ω_{k+1}|`` (the speed to hold at the next location), ``A |a_k|`` (the planned
  acceleration, so the profile ramps as planned), then ``P θ_{k+1} + stop(ω_{k+1})``:
  the target lies one braking distance past θ_{k+1}, so the trapezoid is still
  cruising at ω_{k+1} when the next step's command arrives;
- at a pause (Algorithm 1): the table brakes to rest while the arm takes the probe
  out of the part's swept envelope (``retract_time``; diagrams/arm_follower.py), then
  ``S``/``A`` at the table limits and ``P`` to the allowed angle; the scan waits until
  the table has arrived, then the arm brings the probe onto location k+1
  (``resume_time``) and the scan resumes at rest.

Phases: ``START`` (turning to the start angle), ``SCAN``, ``PAUSE``, ``RESUME``, ``DONE``.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from scancell import units
from pydrake.common.value import AbstractValue

from scancell.diagrams.leaf_system import CellLeafSystem
from scancell.diagrams.table_messages import TableCommandBatch
from scancell.hardware import protocol as pr
from scancell.hardware.motion_commands import TableStep, end_commands, step_commands, turn_commands

START, SCAN, PAUSE, RESUME, DONE = 0, 1, 2, 3, 4
PHASE_NAMES = {START: "start", SCAN: "scan", PAUSE: "pause", RESUME: "resume", DONE: "done"}


@dataclass(frozen=True)
class PlannerProgress:
    """Where the scan stands (the ``planner.progress`` port): the arm follows
    location ``step`` from ``time`` (interpolating toward step + 1 while scanning);
    after a pause it moves onto ``step`` from ``resume_from``.  In a pause (from
    ``time``) the table turns from ``turn_from`` (inf: not yet, the probe going out)."""

    phase: int = START
    step: int = 0
    time: float = 0.0
    resume_from: float = 0.0
    turn_from: float = math.inf

# Arrival: within this angle and speed of a pause / start target (rad, rad/s).
ARRIVE_ANGLE = units.deg_to_rad(0.3)
ARRIVE_SPEED = units.deg_to_rad(1.0)


@dataclass
class PlannerMemory:
    phase: int = START
    k: int = 0  # the location being scanned (SCAN) or resumed to
    t_k: float = 0.0  # time at which location k is (was) reached
    seq: int = 0
    commands: tuple = ()
    target: float = 0.0  # start / pause target angle
    resume_from: float = 0.0  # time the arm started moving onto location k
    turn_from: float = math.inf  # time a pause's turn was commanded (inf: not yet)
    pauses: tuple = ()
    # Planned (theta, omega, accel) of the step leaving location k.
    plan: tuple = (0.0, 0.0, 0.0)
    # Every decision: (t, k, theta_measured, omega_measured, accel, theta_next, omega_next,
    # paused).  Kept here, at its exact time (a periodic logger would sample the
    # state before the update of the same instant).
    steps: tuple = ()

    def __deepcopy__(self, memo):
        # Every field is immutable (tuples), so a shallow copy is a full copy; Drake
        # clones this state on every 1 ms step of the diagram.
        return copy.copy(self)


class RayShootingPlannerSystem(CellLeafSystem):
    """Online Ray Shooting at the scan's time step.

    .. pydrake_system::

        name: RayShootingPlannerSystem
        input_ports:
        - table.position_measured
        - table.velocity_measured
        output_ports:
        - table.command
        - planner.progress
        - planner.plan
        - planner.phase

    ``planner.progress`` (abstract): a ``PlannerProgress``.  ``planner.plan`` =
    [theta_planned(k), omega_planned(k), accel(k), k] and ``planner.phase`` = [phase]
    for logging planned vs executed.  Every decision and pause is kept in the state
    (``memory(context).steps``, ``.pauses``).
    """

    def __init__(self, stepper, theta0: float, resume_time: float = 1.0, retract_time: float = 0.0):
        super().__init__()
        self.stepper = stepper
        self.cmap = stepper.cmap
        self.dt = float(self.cmap.dt)
        self.n = int(self.cmap.n_locations)
        self.theta0 = float(theta0)
        self.resume_time = float(resume_time)
        self.retract_time = float(retract_time)
        self.limits = stepper.limits
        mem = PlannerMemory(target=self.theta0)
        self._mem = self.DeclareAbstractState(AbstractValue.Make(mem))
        self.DeclareVectorInputPort("table.position_measured", 1)
        self.DeclareVectorInputPort("table.velocity_measured", 1)
        self.DeclareAbstractOutputPort(
            "table.command", lambda: AbstractValue.Make(TableCommandBatch()), self._calc_command,
            prerequisites_of_calc={self.abstract_state_ticket(self._mem)})
        self.DeclareAbstractOutputPort(
            "planner.progress", lambda: AbstractValue.Make(PlannerProgress()), self._calc_progress,
            prerequisites_of_calc={self.abstract_state_ticket(self._mem)})
        self.DeclareVectorOutputPort("planner.plan", 4, self._calc_plan,
                                     prerequisites_of_calc={self.abstract_state_ticket(self._mem)})
        self.DeclareVectorOutputPort("planner.phase", 1, lambda c, o: o.SetAtIndex(0, self._m(c).phase),
                                     prerequisites_of_calc={self.abstract_state_ticket(self._mem)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.dt, 0.0, self._update)

    # -- outputs -------------------------------------------------------------------------
    def _m(self, context) -> PlannerMemory:
        return context.get_abstract_state(self._mem).get_value()

    def _calc_command(self, context, out):
        m = self._m(context)
        out.set_value(TableCommandBatch(m.seq, m.commands))

    def _calc_progress(self, context, out):
        m = self._m(context)
        out.set_value(PlannerProgress(m.phase, m.k, m.t_k, m.resume_from, m.turn_from))

    def _calc_plan(self, context, out):
        m = self._m(context)
        out.SetFromVector([m.plan[0], m.plan[1], m.plan[2], m.k])

    # -- the step --------------------------------------------------------------------------
    @staticmethod
    def _send(m: PlannerMemory, step: TableStep):
        m.seq += 1
        m.commands = step.commands

    def _update(self, context, state):
        m = copy.deepcopy(self._m(context))
        t = context.get_time()
        theta = float(self.get_input_port(0).Eval(context)[0])
        omega = float(self.get_input_port(1).Eval(context)[0])
        if m.phase == PAUSE and m.turn_from == math.inf:
            # Braking to rest while the probe goes out: the turn once both are done.
            if t - m.t_k >= self.retract_time - 1e-9 and abs(omega) <= ARRIVE_SPEED:
                m.turn_from = t
                self._send(m, turn_commands(m.target, self.limits))
        elif m.phase in (START, PAUSE):
            if m.seq == 0 or not m.commands:  # first time: turn to the target
                self._send(m, turn_commands(m.target, self.limits))
            if abs(theta - m.target) <= ARRIVE_ANGLE and abs(omega) <= ARRIVE_SPEED:
                m.phase, m.resume_from = RESUME, t
                m.commands = ()
        if m.phase == RESUME:
            if t - m.resume_from >= self.resume_time - 1e-9:  # the arm is on location k
                m.phase, m.t_k = SCAN, t
                if m.k >= self.n - 1:  # the pause ended on the last location: done
                    self._finish(m, theta, omega)
                else:
                    self._plan_step(m, t, theta, omega)
        elif m.phase == SCAN:
            m.k += 1  # location k + 1 is reached now
            m.t_k = t
            if m.k >= self.n - 1:
                self._finish(m, theta, omega)
            else:
                self._plan_step(m, t, theta, omega)
        state.get_mutable_abstract_state(self._mem).set_value(m)

    def _finish(self, m: PlannerMemory, theta: float, omega: float):
        """The last location is reached: brake to rest at the table's limits."""
        m.phase, m.k = DONE, self.n - 1
        self._send(m, end_commands(theta, omega, self.limits))

    def _decide(self, m: PlannerMemory, theta: float, omega: float):
        """The stepper's decision at location m.k from the measured state (a subclass
        may estimate the state first)."""
        return self.stepper.step(m.k, theta, omega)

    def _plan_step(self, m: PlannerMemory, t: float, theta: float, omega: float):
        step = self._decide(m, theta, omega)
        m.plan = (theta, omega, step.accel)
        m.steps += ((t, m.k, theta, omega, step.accel, step.theta_next, step.omega_next, float(step.paused)),)
        if step.paused:
            m.pauses += (m.k,)
            m.phase, m.target, m.turn_from = PAUSE, step.theta_next, math.inf
            m.k += 1  # the pause ends on location k + 1
            if self.retract_time > 0:
                self._send(m, end_commands(theta, omega, self.limits))  # to rest first
            else:  # the arm stays where it is: turn at once
                m.turn_from = t
                self._send(m, turn_commands(m.target, self.limits))
            return
        self._send(m, step_commands(step.theta_next, step.omega_next, step.accel, self.limits))

    def begin_scanning(self, context):
        """Start the scan at once (the table already stands at theta0 and the arm on
        location 0, as in a sim that starts there): the first update plans step 0."""
        m = copy.deepcopy(self._m(context))
        m.phase, m.k, m.t_k, m.commands = SCAN, -1, context.get_time(), ()
        context.SetAbstractState(self._mem, m)

    def memory(self, context) -> PlannerMemory:
        return self._m(context)

"""The arm: follows the IK of the scan's locations at the executed table angle.

Position-controlled: this system outputs the desired state of the cell's joints for
the builder's explicit joint PD (Drake MatrixGain + Adder primitives on a TAMSI
plant) and the gravity feedforward.  While scanning, the probe
moves from location k to k+1 over Δt (position lerp, quaternion nlerp); the IK of
that pose at the *measured* table angle, with the scan's configuration flags, gives
q.  During a pause the arm holds still; on resume it moves in joint space onto the
next location.  IK failures (the table off the plan, at a black cell) hold the last
q and are counted.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from scipy.spatial.transform import Rotation

from scancell.diagrams.planner_system import DONE, RESUME, SCAN, PlannerProgress
from scancell.models import cell as C
from scancell.planning import kinematics as K
from scancell.planning.value import smoothstep


def _wrap(a):
    return (a + np.pi) % math.tau - np.pi


class ArmFollower(LeafSystem):
    """Desired arm state for the plant's joint servo (an explicit PD from Drake
    primitives in the builder, plus the gravity feedforward this system outputs).

    .. pydrake_system::

        name: ArmFollower
        input_ports:
        - table.position_measured
        - planner.progress
        output_ports:
        - arm.desired_state
        - arm.feedforward
        - arm.ik_failures

    ``arm.desired_state`` is laid out as the plant's state (``indices``: a
    ``CellIndices``); its table entries carry the measured table angle (they matter
    only to a PD-held table, the hardware drivers' case).  ``arm.feedforward`` is the
    gravity torque at the desired q, one entry per actuator.  ``planner.progress``
    is the planner's ``PlannerProgress``.

    State (discrete groups, updated at ``rate_hz``): ``q`` and ``v`` (the held
    output: q at ``t_update``, moving at v), ``q_hold`` (the pose a pause holds),
    ``t_update``, ``theta`` (the measured table angle), ``ik_failures``, ``gravity``.
    """

    def __init__(self, path, flags, q0, dt: float, indices, rate_hz: float = 100.0,
                 cell_layout=C.DEFAULT_LAYOUT, resume_time: float = 1.0, gravity=None):
        super().__init__()
        self.gravity = gravity
        self.idx = indices
        self.X_TP = path.X_TP
        self.n = len(path)
        self.dt = float(dt)
        self.h = 1.0 / rate_hz
        self.flags = K.ConfigFlags.parse(flags)
        self.layout = cell_layout
        self._X_PF = K.invert_transform(K.X_FP(cell_layout))
        self.resume_time = float(resume_time)
        self._p = self.X_TP[:, :3, 3]
        quat = Rotation.from_matrix(self.X_TP[:, :3, :3]).as_quat()
        # Consecutive quaternions on the same hemisphere, so nlerp takes the short way.
        for i in range(1, len(quat)):
            if np.dot(quat[i], quat[i - 1]) < 0:
                quat[i] = -quat[i]
        self._quat = quat
        self.q0 = np.asarray(q0, dtype=float)
        g0 = self.gravity(self.q0) if self.gravity else np.zeros(6)
        self._q = self.DeclareDiscreteState(self.q0)
        self._v = self.DeclareDiscreteState(6)
        self._q_hold = self.DeclareDiscreteState(self.q0)
        self._t_update = self.DeclareDiscreteState(1)
        self._theta = self.DeclareDiscreteState(1)
        self._ik_failures = self.DeclareDiscreteState(1)
        self._gravity = self.DeclareDiscreteState(g0)
        self._table_port = self.DeclareVectorInputPort("table.position_measured", 1)
        self._progress_port = self.DeclareAbstractInputPort("planner.progress", AbstractValue.Make(PlannerProgress()))
        # Held between updates (with the desired speed as feedforward to the servo),
        # so the plant's 1 kHz step does not re-evaluate it.
        held = {self.discrete_state_ticket(g) for g in (self._q, self._v, self._theta)}
        self.DeclareVectorOutputPort("arm.desired_state", indices.n_state, self._calc_desired,
                                     prerequisites_of_calc=held)
        self.DeclareVectorOutputPort("arm.feedforward", indices.n_actuators, self._calc_feedforward,
                                     prerequisites_of_calc={self.discrete_state_ticket(self._gravity)})
        self.DeclareVectorOutputPort("arm.ik_failures", 1,
                                     lambda c, o: o.SetFromVector(c.get_discrete_state(self._ik_failures).value()),
                                     prerequisites_of_calc={self.discrete_state_ticket(self._ik_failures)})
        self.DeclarePeriodicDiscreteUpdateEvent(self.h, 0.0, self._update)

    def pose_at(self, s: float) -> np.ndarray:
        """X_TP at fractional location index s (clamped to the path)."""
        s = min(max(s, 0.0), self.n - 1.0)
        j = min(int(np.floor(s)), self.n - 2) if self.n > 1 else 0
        w = s - j if self.n > 1 else 0.0
        jn = min(j + 1, self.n - 1)
        p = (1 - w) * self._p[j] + w * self._p[jn]
        x, y, z, qw = (1 - w) * self._quat[j] + w * self._quat[jn]
        n = 1.0 / np.sqrt(x * x + y * y + z * z + qw * qw)
        x, y, z, qw = x * n, y * n, z * n, qw * n
        X = np.eye(4)
        X[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * qw), 2 * (x * z + y * qw)],
                     [2 * (x * y + z * qw), 1 - 2 * (x * x + z * z), 2 * (y * z - x * qw)],
                     [2 * (x * z - y * qw), 2 * (y * z + x * qw), 1 - 2 * (x * x + y * y)]]
        X[:3, 3] = p
        return X

    def solve(self, X_TP, theta, q_prev):
        """IK with the scan's flags nearest to q_prev; (q, ok)."""
        X_WF = K.X_WT(theta, self.layout) @ X_TP @ self._X_PF
        q, valid = K.ik(X_WF, q4_prev=q_prev[3], check=False)
        q, ok = q[self.flags.branch], bool(valid[self.flags.branch])
        if ok:
            # The 2 pi shift nearest the previous q, where the limits allow.
            near = q_prev + _wrap(q - q_prev)
            inside = (near >= C.JOINT_LOWER) & (near <= C.JOINT_UPPER)
            q = np.where(inside, near, q)
        return q, ok

    def _update(self, context, discrete_state):
        ds = context.get_discrete_state
        q_held, v_held = ds(self._q).value(), ds(self._v).value()
        q_hold = ds(self._q_hold).value().copy()
        t_last = ds(self._t_update).GetAtIndex(0)
        fails = ds(self._ik_failures).GetAtIndex(0)
        t = context.get_time()
        theta = float(self._table_port.Eval(context)[0])
        prog = self._progress_port.Eval(context)
        phase, k = int(prog.phase), int(prog.step)
        q_prev = q_held + v_held * (t - t_last)  # where the held output is now
        if phase == SCAN:
            s = k + min(max((t - prog.time) / self.dt, 0.0), 1.0)
            q, ok = self.solve(self.pose_at(s), theta, q_prev)
            if not ok:
                fails += 1
                q = q_prev
        elif phase == RESUME:
            q_goal, ok = self.solve(self.pose_at(k), theta, q_prev)
            if not ok:
                fails += 1
                q_goal = q_hold
            w = min(max((t - prog.resume_from) / self.resume_time, 0.0), 1.0)
            w = float(smoothstep(w))  # smooth start and stop
            q = (1 - w) * q_hold + w * q_goal
        else:  # START, PAUSE, DONE: hold
            q = q_prev if phase == DONE else q_hold
        if phase in (SCAN, DONE):
            q_hold = q  # the pose a pause would hold
        out = discrete_state.get_mutable_vector
        out(self._q).set_value(q_prev)
        out(self._v).set_value((q - q_prev) / self.h)
        out(self._q_hold).set_value(q_hold)
        out(self._t_update).SetAtIndex(0, t)
        out(self._theta).SetAtIndex(0, theta)
        out(self._ik_failures).SetAtIndex(0, fails)
        if self.gravity:
            out(self._gravity).set_value(self.gravity(q))

    def _calc_desired(self, context, out):
        ds = context.get_discrete_state
        q, v = ds(self._q).value(), ds(self._v).value()
        xd = np.zeros(self.idx.n_state)
        xd[self.idx.arm_q] = q + v * (0.5 * self.h)  # mid-interval of the hold
        xd[self.idx.arm_v] = v
        xd[self.idx.table_q] = ds(self._theta).GetAtIndex(0)
        out.SetFromVector(xd)

    def _calc_feedforward(self, context, out):
        u = np.zeros(self.idx.n_actuators)
        u[self.idx.arm_actuators] = context.get_discrete_state(self._gravity).value()
        out.SetFromVector(u)

"""The arm: follows the IK of the scan's locations at the executed table angle.

Position-controlled in the plant (Drake's PD-controlled actuators): this system
outputs the desired state of the cell's actuated joints.  While scanning, the probe
moves from location k to k+1 over Δt (position lerp, quaternion nlerp); the IK of
that pose at the *measured* table angle, with the scan's configuration flags, gives
q.  During a pause the arm holds still; on resume it moves in joint space onto the
next location.  IK failures (the table off the plan, at a black cell) hold the last
q and are counted.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem
from scipy.spatial.transform import Rotation

from scancell.diagrams.planner_system import DONE, RESUME, SCAN
from scancell.models import cell as C
from scancell.planning import kinematics as K


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


class ArmFollower(LeafSystem):
    """Desired arm state for the plant's PD actuators.

    .. pydrake_system::

        name: ArmFollower
        input_ports:
        - table.position_measured
        - planner.progress
        output_ports:
        - arm.desired_state
        - arm.feedforward
        - arm.ik_failures

    ``arm.desired_state`` is laid out as the plant's state (``layout`` = arm position
    indices, arm velocity indices, table position index, table velocity index, state
    size); its table entries carry the measured table angle (they matter only to a
    PD-held table, the hardware drivers' case).  ``arm.feedforward`` is the gravity
    torque at the desired q, one entry per actuator (``actuator_of_joint``).
    """

    def __init__(self, path, flags, q0, dt: float, rate_hz: float = 200.0, cell_layout=C.DEFAULT_LAYOUT,
                 resume_time: float = 1.0, gravity=None, layout=None, actuator_of_joint=None, n_actuators: int = 7):
        super().__init__()
        self.gravity = gravity
        self._qi, self._vi, self._tq, self._tv, self._nx = layout
        self._act = np.asarray(actuator_of_joint)
        self._nu = int(n_actuators)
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
        # [q (6), v (6), q_hold (6), t_update, theta, ik_failures, gravity torque (6)]
        g0 = self.gravity(self.q0) if self.gravity else np.zeros(6)
        x0 = np.concatenate([self.q0, np.zeros(6), self.q0, [0.0, 0.0, 0.0], g0])
        self._x = self.DeclareDiscreteState(x0)
        self.DeclareVectorInputPort("table.position_measured", 1)
        self.DeclareVectorInputPort("planner.progress", 4)
        # Held between updates (with the desired speed as feedforward to the servo),
        # so the plant's 1 kHz step does not re-evaluate it.
        self.DeclareVectorOutputPort("arm.desired_state", self._nx, self._calc_desired,
                                     prerequisites_of_calc={self.discrete_state_ticket(self._x)})
        self.DeclareVectorOutputPort("arm.feedforward", self._nu, self._calc_feedforward,
                                     prerequisites_of_calc={self.discrete_state_ticket(self._x)})
        self.DeclareVectorOutputPort("arm.ik_failures", 1,
                                     lambda c, o: o.SetAtIndex(0, c.get_discrete_state(self._x).GetAtIndex(20)),
                                     prerequisites_of_calc={self.discrete_state_ticket(self._x)})
        self._table_port = self.get_input_port(0)
        self._progress_port = self.get_input_port(1)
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
        x = context.get_discrete_state(self._x).get_value().copy()
        t = context.get_time()
        theta = float(self._table_port.Eval(context)[0])
        phase, k, t_k, resume_from = self._progress_port.Eval(context)
        q_prev = x[:6] + x[6:12] * (t - x[18])  # where the held output is now
        phase, k = int(phase), int(k)
        if phase == SCAN:
            s = k + min(max((t - t_k) / self.dt, 0.0), 1.0)
            q, ok = self.solve(self.pose_at(s), theta, q_prev)
            if not ok:
                x[20] += 1
                q = q_prev
        elif phase == RESUME:
            q_goal, ok = self.solve(self.pose_at(k), theta, q_prev)
            if not ok:
                x[20] += 1
                q_goal = x[12:18]
            w = min(max((t - resume_from) / self.resume_time, 0.0), 1.0)
            w = w * w * (3 - 2 * w)  # smooth start and stop
            q = (1 - w) * x[12:18] + w * q_goal
        else:  # START, PAUSE, DONE: hold
            q = q_prev if phase == DONE else x[12:18]
        if phase in (SCAN, DONE):
            x[12:18] = q  # the pose a pause would hold
        v = (q - q_prev) / self.h
        x[:6], x[6:12], x[18], x[19] = q_prev, v, t, theta
        if self.gravity:
            x[21:27] = self.gravity(q)
        discrete_state.get_mutable_vector(self._x).set_value(x)

    def _calc_desired(self, context, out):
        x = context.get_discrete_state(self._x).get_value()
        xd = np.zeros(self._nx)
        xd[self._qi] = x[:6] + x[6:12] * (0.5 * self.h)  # mid-interval of the hold
        xd[self._vi] = x[6:12]
        xd[self._tq] = x[19]
        out.SetFromVector(xd)

    def _calc_feedforward(self, context, out):
        u = np.zeros(self._nu)
        u[self._act] = context.get_discrete_state(self._x).get_value()[21:27]
        out.SetFromVector(u)

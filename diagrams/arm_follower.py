"""The arm: follows the IK of the scan's locations at the executed table angle.

Position-controlled: this system outputs the desired state of the cell's joints for
the builder's explicit joint PD (Drake MatrixGain + Adder primitives on a TAMSI
plant) and the gravity feedforward.  While scanning, the probe
moves from location k to k+1 over Δt (position lerp, quaternion nlerp); the IK of
that pose at the *measured* table angle, with the scan's configuration flags, gives
q.  A pause turns the table under a still arm, so first (with ``envelope``, the
part's swept envelope) the probe goes out of the turning part's reach as a real cell
does it: backed off along its view and, if need be, straight up above the part
(scanning/passes.py: ``retract_pose``), following the part while the table brakes to
rest; the arm then holds while the table turns, and on resume moves in joint space onto
the next location's way out (outside the envelope) and in along it.  A location whose
probe is already outside the envelope needs none of it: the arm holds there and
moves in joint space onto the next location, as without ``envelope``.  IK failures
(the table off the plan, at a black cell) hold the last q and are counted.
"""

from __future__ import annotations

import numba
import numpy as np
from pydrake.common.value import AbstractValue
from scipy.spatial.transform import Rotation

from scancell.diagrams.leaf_system import CellLeafSystem
from scancell.diagrams.planner_system import DONE, PAUSE, RESUME, SCAN, PlannerProgress
from scancell.models import cell as C
from scancell.planning import kinematics as K
from scancell.planning.value import smoothstep
from scancell.scanning import passes as SP


@numba.njit(cache=True)
def _pose_at(p, quat, s, X):
    """X (4, 4) <- the pose at fractional location index s of the path's positions p
    (n, 3) and quaternions quat (n, 4) [x, y, z, w]: position lerp, quaternion nlerp
    (s clamped to the path)."""
    n = p.shape[0]
    s = min(max(s, 0.0), n - 1.0)
    j = min(int(np.floor(s)), n - 2) if n > 1 else 0
    w = s - j if n > 1 else 0.0
    jn = min(j + 1, n - 1)
    x = (1 - w) * quat[j, 0] + w * quat[jn, 0]
    y = (1 - w) * quat[j, 1] + w * quat[jn, 1]
    z = (1 - w) * quat[j, 2] + w * quat[jn, 2]
    qw = (1 - w) * quat[j, 3] + w * quat[jn, 3]
    m = 1.0 / np.sqrt(x * x + y * y + z * z + qw * qw)
    x, y, z, qw = x * m, y * m, z * m, qw * m
    X[0, 0], X[0, 1], X[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * qw), 2 * (x * z + y * qw)
    X[1, 0], X[1, 1], X[1, 2] = 2 * (x * y + z * qw), 1 - 2 * (x * x + z * z), 2 * (y * z - x * qw)
    X[2, 0], X[2, 1], X[2, 2] = 2 * (x * z - y * qw), 2 * (y * z + x * qw), 1 - 2 * (x * x + y * y)
    for i in range(3):
        X[i, 3] = (1 - w) * p[j, i] + w * p[jn, i]
    X[3, 0], X[3, 1], X[3, 2], X[3, 3] = 0.0, 0.0, 0.0, 1.0


# Offsets in the state vector (ArmFollower's slices).
_Q0, _V0, _QH0, _T, _THETA, _FAILS, _G0 = 0, 6, 12, 18, 19, 20, 21


@numba.njit(cache=True)
def _scan_q(x, t, p, quat, s, c, sn, table_xy, table_top_z, X_PF, branch, q_out):
    """The scanning phase's target q into ``q_out``: the IK (scan flags ``branch``)
    of the pose at fractional location s, at the table angle of cosine c and sine
    sn, nearest where the held output ``x`` is at t; the held output itself where
    there is no IK (returns False then).  ``ArmFollower.solve(pose_at(s), theta,
    q_prev)`` in one compiled call."""
    q_prev = x[_Q0:_Q0 + 6] + x[_V0:_V0 + 6] * (t - x[_T])
    X_TP = np.empty((4, 4))
    _pose_at(p, quat, s, X_TP)
    X_WF = np.empty((4, 4))
    K.flange_target_kernel(X_TP, c, sn, table_xy, table_top_z, X_PF, X_WF)
    ok = K.ik_near_kernel(X_WF, q_prev, branch, q_out)
    if not ok:
        q_out[:] = q_prev
    return ok


@numba.njit(cache=True)
def _held(x, t, theta, q, q_hold, fails, h, arm_q, arm_v, table_q, new, desired):
    """The next state vector ``new`` from the current ``x`` (module layout: q, v,
    q_hold, t, theta, fails, gravity) for the target q reached in h, and the desired
    plant state ``desired`` of it (the held q at mid-interval, v, theta); the gravity
    entries are left to the caller."""
    for i in range(6):
        q_prev = x[_Q0 + i] + x[_V0 + i] * (t - x[_T])
        v = (q[i] - q_prev) / h
        new[_Q0 + i], new[_V0 + i], new[_QH0 + i] = q_prev, v, q_hold[i]
    new[_T], new[_THETA], new[_FAILS] = t, theta, fails
    _desired(new, h, arm_q, arm_v, table_q, desired)


@numba.njit(cache=True)
def _desired(x, h, arm_q, arm_v, table_q, desired):
    """``arm.desired_state`` of a state vector: the held q at mid-interval, v, theta."""
    desired[:] = 0.0
    half = 0.5 * h
    for i in range(6):
        desired[arm_q[i]] = x[_Q0 + i] + x[_V0 + i] * half
        desired[arm_v[i]] = x[_V0 + i]
    desired[table_q] = x[_THETA]


class ArmFollower(CellLeafSystem):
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

    State (discrete, updated at ``rate_hz``): one vector of ``q`` and ``v`` (the held
    output: q at ``t_update``, moving at v), ``q_hold`` (the pose a pause holds),
    ``t_update``, ``theta`` (the measured table angle), ``ik_failures``, ``gravity``;
    and the two outputs computed from it (``arm.desired_state``, ``arm.feedforward``:
    state output ports).
    """

    # Slices of the state vector (the module's offsets, which the kernels use).
    _Q, _V, _Q_HOLD, _T, _THETA, _FAILS, _GRAVITY = (slice(_Q0, _Q0 + 6), slice(_V0, _V0 + 6), slice(_QH0, _QH0 + 6),
                                                     _T, _THETA, _FAILS, slice(_G0, _G0 + 6))
    _SIZE = _G0 + 6

    def __init__(self, path, flags, q0, dt: float, indices, rate_hz: float = 100.0,
                 cell_layout=C.DEFAULT_LAYOUT, resume_time: float = 1.0, gravity=None, envelope=None,
                 retract_time: float = 0.0):
        super().__init__()
        # (radius, top) of the part's swept envelope in T (passes.swept_envelope), and
        # the time the planner gives the probe to go out before a pause turns the
        # table (its retract_time); None / 0: the arm holds still through a pause.
        self.envelope = None if envelope is None or retract_time <= 0 else tuple(map(float, envelope))
        self.retract_time = float(retract_time)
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
        self._p = np.ascontiguousarray(self.X_TP[:, :3, 3])
        quat = Rotation.from_matrix(self.X_TP[:, :3, :3]).as_quat()
        # Consecutive quaternions on the same hemisphere, so nlerp takes the short way.
        for i in range(1, len(quat)):
            if np.dot(quat[i], quat[i - 1]) < 0:
                quat[i] = -quat[i]
        self._quat = np.ascontiguousarray(quat)
        self._table_xy = np.array(cell_layout.table_xy, dtype=float)
        self._arm_q, self._arm_v = np.asarray(indices.arm_q, dtype=np.int64), np.asarray(indices.arm_v, dtype=np.int64)
        self.q0 = np.asarray(q0, dtype=float)
        g0 = self.gravity(self.q0) if self.gravity else np.zeros(6)
        x0 = np.zeros(self._SIZE)
        x0[self._Q], x0[self._Q_HOLD], x0[self._GRAVITY] = self.q0, self.q0, g0
        self._x = self.DeclareDiscreteState(x0)
        # The two outputs the plant's step reads, kept as state (state output ports:
        # read without a Python call), written by each update from the vector above.
        self._desired = self.DeclareDiscreteState(self._desired_of(x0))
        self._feedforward = self.DeclareDiscreteState(self._feedforward_of(x0))
        self._table_port = self.DeclareVectorInputPort("table.position_measured", 1)
        self._progress_port = self.DeclareAbstractInputPort("planner.progress", AbstractValue.Make(PlannerProgress()))
        # Held between updates (with the desired speed as feedforward to the servo),
        # so the plant's 1 kHz step does not re-evaluate it.
        self.DeclareStateOutputPort("arm.desired_state", self._desired)
        self.DeclareStateOutputPort("arm.feedforward", self._feedforward)
        held = {self.discrete_state_ticket(self._x)}
        self.DeclareVectorOutputPort("arm.ik_failures", 1,
                                     lambda c, o: o.SetAtIndex(0, c.get_discrete_state(self._x).GetAtIndex(self._FAILS)),
                                     prerequisites_of_calc=held)
        self.DeclarePeriodicDiscreteUpdateEvent(self.h, 0.0, self._update)
        # Compile (or load from numba's cache) now, not inside the first update.
        self.solve(self.pose_at(0.0), 0.0, self.q0)
        _scan_q(x0, 0.0, self._p, self._quat, 0.0, 1.0, 0.0, self._table_xy, float(cell_layout.table_top_z),
                self._X_PF, self.flags.branch, np.empty(6))

    def pose_at(self, s: float) -> np.ndarray:
        """X_TP at fractional location index s (clamped to the path)."""
        X = np.empty((4, 4))
        _pose_at(self._p, self._quat, float(s), X)
        return X

    def solve(self, X_TP, theta, q_prev):
        """IK with the scan's flags nearest to q_prev; (q, ok)."""
        X_WF = np.empty((4, 4))
        K.flange_target_kernel(np.ascontiguousarray(X_TP, dtype=float), np.cos(theta), np.sin(theta), self._table_xy,
                               float(self.layout.table_top_z), self._X_PF, X_WF)
        return K.ik_near(X_WF, q_prev, self.flags.branch)

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._x).value()
        q_held, v_held, q_hold = x[self._Q], x[self._V], x[self._Q_HOLD]
        t_last, fails = x[self._T], x[self._FAILS]
        t = context.get_time()
        theta = self._table_port.EvalBasicVector(context).GetAtIndex(0)
        prog = self._progress_port.EvalAbstract(context).get_value()
        phase, k = int(prog.phase), int(prog.step)
        if phase == SCAN:  # the hot path (every update of a scan): one compiled call
            s = k + min(max((t - prog.time) / self.dt, 0.0), 1.0)
            q = np.empty(6)
            if not _scan_q(x, t, self._p, self._quat, s, np.cos(theta), np.sin(theta), self._table_xy,
                           float(self.layout.table_top_z), self._X_PF, self.flags.branch, q):
                fails += 1
            self._write(discrete_state, x, t, theta, q, q, fails)
            return
        q_prev = q_held + v_held * (t - t_last)  # where the held output is now
        if phase == PAUSE and self.envelope is not None:
            if t < prog.turn_from:  # the probe going out, following the part as it brakes
                w = SP.way_out_fraction(t - prog.time, self.retract_time)
                q, ok = self.solve(SP.retract_pose(self.X_TP[max(k - 1, 0)], self.envelope, w, self.layout), theta,
                                   q_prev)
                if not ok:
                    fails += 1
                    q = q_prev
                q_hold = q
            else:  # out: held while the table turns
                q = q_hold
        elif phase == RESUME and self._comes_in(prog):
            # First half: in joint space (out of the envelope, above the part) onto the
            # next location's way out; second half: in along it.
            u = min(max((t - prog.resume_from) / self.resume_time, 0.0), 1.0)
            half, w = SP.way_back(u)
            if half == "across":
                q_out, ok = self.solve(SP.retract_pose(self.X_TP[k], self.envelope, 1.0, self.layout), theta, q_hold)
                q = (1 - w) * q_hold + w * q_out
            else:
                q, ok = self.solve(SP.retract_pose(self.X_TP[k], self.envelope, w, self.layout), theta, q_prev)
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
        if phase == DONE:
            q_hold = q  # the pose a pause would hold
        self._write(discrete_state, x, t, theta, q, q_hold, fails)

    def _write(self, discrete_state, x, t, theta, q, q_hold, fails):
        """The new state (the held output moving from where it is now onto q over
        the next update interval; q_hold, fails, the gravity torques at q) and the two
        outputs of it, written to ``discrete_state``."""
        new = np.empty(self._SIZE)
        desired = np.empty(self.idx.n_state)
        _held(x, t, theta, np.asarray(q, dtype=float), np.asarray(q_hold, dtype=float), float(fails), self.h,
              self._arm_q, self._arm_v, self.idx.table_q, new, desired)
        new[self._GRAVITY] = self.gravity(q) if self.gravity else x[self._GRAVITY]
        discrete_state.set_value(self._x, new)
        discrete_state.set_value(self._desired, desired)
        discrete_state.set_value(self._feedforward, self._feedforward_of(new))

    def _comes_in(self, prog) -> bool:
        """Whether this resume ends a pause whose way out or in leaves the envelope
        (then the probe comes in along its way out; otherwise in joint space)."""
        if self.envelope is None or not prog.turn_from <= prog.resume_from or prog.step < 1:
            return False
        return SP.leaves_envelope(self.X_TP[prog.step - 1], self.X_TP[prog.step], self.envelope, self.layout)

    def _desired_of(self, x) -> np.ndarray:
        """``arm.desired_state`` of a state vector: the held q at mid-interval, v, theta."""
        xd = np.empty(self.idx.n_state)
        _desired(np.asarray(x, dtype=float), self.h, self._arm_q, self._arm_v, self.idx.table_q, xd)
        return xd

    def _feedforward_of(self, x) -> np.ndarray:
        """``arm.feedforward`` of a state vector: the gravity torques on the arm's actuators."""
        u = np.zeros(self.idx.n_actuators)
        u[self.idx.arm_actuators] = x[self._GRAVITY]
        return u

"""The table firmware: trapezoid profile, velocity PID, encoder decoding, latch,
command handling; and :class:`TableSim`, the firmware stepped against the physics.

The controller is a pure function of (params, state, input): :class:`TableController`
holds only constants, all that changes lives in a :class:`ControllerState`: named
fields over one float64 vector (``state.x``, layout ``STATE_FIELDS`` then the
profile's segments), so a Drake system keeps it as numeric discrete state (no
Python object copied per tick) and the tick itself is one compiled kernel
(``tick_kernel``, numba) on that vector.  One tick::

    duty = controller.step(state, encoder_counts)   # every 1/loop_hz s

``duty`` in [-1, 1] (quantized to the 8-bit PWM) times the supply voltage is the motor
voltage.  Commands go through ``controller.command(state, cmd, counts)``, the probe's
sync trigger through ``controller.latch(state, counts)``.  The emulator (plant.py
physics) and the Drake firmware system (a MultibodyPlant joint) both drive this.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from . import protocol as pr
from .plant import TablePlant
from .table_params import TableParams

# A profile is a tuple of segments (t_start, x, v, a): from t_start the reference is
# x + v*tau + a*tau^2/2.  The last segment is (t_end, target, 0, 0).
Segment = tuple[float, float, float, float]


def stopping_distance(v: float, amax: float) -> float:
    """Signed distance to brake from speed ``v`` to rest at deceleration ``amax``."""
    return v * abs(v) / (2.0 * amax)


def plan_trapezoid(x0: float, v0: float, target: float, vmax: float, amax: float) -> tuple[Segment, ...]:
    """Time-optimal trapezoid from (x0, v0) to rest at ``target``, |v| <= vmax
    (or slowing to it at amax when |v0| > vmax), |a| = amax or 0; speed continuous."""
    segs: list[Segment] = []
    t, x, v = 0.0, x0, v0
    d = target - x
    stop = stopping_distance(v, amax)
    if v != 0.0 and (v * d < 0.0 or abs(stop) >= abs(d)):
        # Moving away from the target, or too fast to stop before it: brake to rest
        # first; the profile then comes back (composite profile, docs/protocol.md "Motion").
        segs.append((t, x, v, -amax if v > 0.0 else amax))
        t += abs(v) / amax
        x += stop
        v = 0.0
        d = target - x
    if d != 0.0:
        s = 1.0 if d > 0.0 else -1.0
        dist, u = abs(d), s * v  # u >= 0: speed toward the target
        if u > vmax:
            # Slower top speed than the current one: decelerate to it.
            segs.append((t, x, v, -s * amax))
            t += (u - vmax) / amax
            x += s * (u * u - vmax * vmax) / (2.0 * amax)
            dist -= (u * u - vmax * vmax) / (2.0 * amax)
            u = vmax
        vp = min(math.sqrt(max(amax * dist + 0.5 * u * u, 0.0)), vmax)
        vp = max(vp, u)
        if vp > u:
            segs.append((t, x, s * u, s * amax))
            t += (vp - u) / amax
            x += s * (vp * vp - u * u) / (2.0 * amax)
        cruise = dist - (vp * vp - u * u) / (2.0 * amax) - vp * vp / (2.0 * amax)
        if cruise > 0.0 and vp > 0.0:
            segs.append((t, x, s * vp, 0.0))
            t += cruise / vp
            x += s * cruise
        if vp > 0.0:
            segs.append((t, x, s * vp, -s * amax))
            t += vp / amax
        if not segs:
            # A distance too small for any motion (amax * dist underflows): the profile
            # still starts where the table is, and ends on the target at once.
            segs.append((t, x, v, 0.0))
    segs.append((t, target, 0.0, 0.0))
    return tuple(segs)


def eval_profile(segs: tuple[Segment, ...], tau: float) -> tuple[float, float, float]:
    """(x, v, a) of a profile at time ``tau`` (for plots and tests)."""
    i = 0
    while i + 1 < len(segs) and tau >= segs[i + 1][0]:
        i += 1
    t0, x, v, a = segs[i]
    dtau = tau - t0
    return x + v * dtau + 0.5 * a * dtau * dtau, v + a * dtau, a


# The controller state's vector: these fields (ints and bools stored exactly as
# float64), then MAX_SEGMENTS profile segments of 4.
STATE_FIELDS = (
    ("counts", int),  # last encoder reading
    ("speed", float),  # filtered encoder speed, rad/s
    ("moving", bool),
    ("target", float),  # rad, last P/R target
    ("target_mdeg", int),  # the same in whole millidegrees, as commanded (R adds to it)
    ("n_segments", int),  # segments of the profile in use
    ("segment", int),  # current profile segment
    ("profile_tick", int),  # ticks since the profile started
    ("x_ref", float),
    ("v_ref", float),
    ("a_ref", float),
    ("speed_limit", float),  # S for the next motion, rad/s
    ("accel_limit", float),  # A for the next motion, rad/s^2
    ("motion_speed", float),  # S and A of the motion in progress
    ("motion_accel", float),
    ("i_term", float),  # integral contribution, duty units (bumpless gain switch)
    ("d_filt", float),
    ("e_prev", float),
    ("settle_ticks", int),
    ("duty", float),  # last output
    ("latched_counts", int),
    ("ticks", int),  # ticks since power-up
    ("triggers", int),  # latch events since power-up
)
_I = {name: i for i, (name, _) in enumerate(STATE_FIELDS)}


def field_index(name: str) -> int:
    """Where a named field sits in the state vector ``ControllerState.x``."""
    return _I[name]
# A trapezoid has at most: brake, accelerate (or slow to the new top speed), cruise,
# decelerate, rest (plan_trapezoid).
MAX_SEGMENTS = 5
PROFILE_START = len(STATE_FIELDS)
STATE_SIZE = PROFILE_START + 4 * MAX_SEGMENTS


def _field(i: int, kind):
    if kind is float:
        return property(lambda self: float(self.x[i]), lambda self, v: self.x.__setitem__(i, v))
    return property(lambda self: kind(self.x[i]), lambda self, v: self.x.__setitem__(i, float(v)))


class ControllerState:
    """Everything the firmware remembers between ticks; SI, table side.

    Named fields (``STATE_FIELDS``) read and write the vector ``x`` (a view when
    built on one: a Drake system's discrete state, updated in place); ``profile``
    is the tuple of segments in use.  ``copy()`` is a full copy."""

    __slots__ = ("x",)

    def __init__(self, x: np.ndarray | None = None, **fields):
        if x is None:
            x = np.zeros(STATE_SIZE)
            x[_I["n_segments"]] = 1
        elif x.shape != (STATE_SIZE,) or x.dtype != np.float64:
            raise ValueError(f"a controller state is a float64 vector of {STATE_SIZE}, got {x.dtype} {x.shape}")
        self.x = x
        for name, value in fields.items():
            if not hasattr(type(self), name):
                raise TypeError(f"ControllerState has no field {name!r}")
            setattr(self, name, value)

    @property
    def profile(self) -> tuple:
        n = int(self.x[_I["n_segments"]])
        seg = self.x[PROFILE_START : PROFILE_START + 4 * n].reshape(n, 4)
        return tuple(tuple(float(v) for v in row) for row in seg)

    @profile.setter
    def profile(self, segs) -> None:
        if not 1 <= len(segs) <= MAX_SEGMENTS:
            raise ValueError(f"a profile has 1..{MAX_SEGMENTS} segments, got {len(segs)}")
        self.x[PROFILE_START : PROFILE_START + 4 * len(segs)] = np.asarray(segs, dtype=float).reshape(-1)
        self.x[PROFILE_START + 4 * len(segs) :] = 0.0
        self.x[_I["n_segments"]] = len(segs)

    def copy(self) -> "ControllerState":
        return ControllerState(self.x.copy())

    __copy__ = copy

    def __deepcopy__(self, memo):
        return self.copy()

    def __eq__(self, other) -> bool:
        return isinstance(other, ControllerState) and bool(np.array_equal(self.x, other.x))

    def __repr__(self) -> str:
        return "ControllerState(" + ", ".join(f"{n}={getattr(self, n)!r}" for n, _ in STATE_FIELDS) + ")"


for _name, _kind in STATE_FIELDS:
    setattr(ControllerState, _name, _field(_I[_name], _kind))

# The kernel's constants (TableController._k): indices.
(_K_RPC, _K_HZ, _K_DT, _K_ALPHA_V, _K_ALPHA_D, _K_RAMP_KP, _K_RAMP_KI, _K_RAMP_KD, _K_CRUISE_KP, _K_CRUISE_KI,
 _K_CRUISE_KD, _K_KPOS, _K_ILIM, _K_PWM, _K_WIN, _K_VSTOP, _K_SETTLE_MAX, _K_FF_V, _K_FF_C, _K_FF_A) = range(20)
# Where rad_per_count sits in TableController.constants (for kernels built on tick_kernel).
K_RAD_PER_COUNT = _K_RPC
(_COUNTS, _SPEED, _MOVING, _TARGET, _TARGET_MDEG, _NSEG, _SEGMENT, _PTICK, _XREF, _VREF, _AREF, _SLIM, _ALIM,
 _MSPEED, _MACCEL, _ITERM, _DFILT, _EPREV, _SETTLE, _DUTY, _LATCHED, _TICKS, _TRIGGERS) = range(len(STATE_FIELDS))


@numba.njit(cache=True)
def tick_kernel(x, counts, k):
    """One control tick on the state vector ``x`` (in place); returns the duty.
    The control law of :meth:`TableController.step` (its docstring)."""
    rpc = k[_K_RPC]
    x[_SPEED] += k[_K_ALPHA_V] * ((counts - x[_COUNTS]) * rpc * k[_K_HZ] - x[_SPEED])
    x[_COUNTS] = counts
    x[_TICKS] += 1.0
    if x[_MOVING] == 0.0:
        x[_DUTY] = 0.0
        return 0.0
    # Reference from the profile.
    x[_PTICK] += 1.0
    tau = x[_PTICK] * k[_K_DT]
    i = int(x[_SEGMENT])
    last = int(x[_NSEG]) - 1
    while i < last and tau >= x[PROFILE_START + 4 * (i + 1)]:
        i += 1
    x[_SEGMENT] = i
    b = PROFILE_START + 4 * i
    t0, xr, vr, ar = x[b], x[b + 1], x[b + 2], x[b + 3]
    dtau = tau - t0
    xr += vr * dtau + 0.5 * ar * dtau * dtau
    vr += ar * dtau
    x[_XREF], x[_VREF], x[_AREF] = xr, vr, ar
    pos = counts * rpc
    if i == last:
        # Profile done: stop once on target and still (or after the timeout).
        if (abs(pos - x[_TARGET]) <= k[_K_WIN] and abs(x[_SPEED]) <= k[_K_VSTOP]) or x[_SETTLE] >= k[_K_SETTLE_MAX]:
            _stop_kernel(x, rpc)
            return 0.0
        x[_SETTLE] += 1.0
    if ar != 0.0:
        kp, ki, kd = k[_K_RAMP_KP], k[_K_RAMP_KI], k[_K_RAMP_KD]
    else:
        kp, ki, kd = k[_K_CRUISE_KP], k[_K_CRUISE_KI], k[_K_CRUISE_KD]
    e = vr + k[_K_KPOS] * (xr - pos) - x[_SPEED]
    x[_DFILT] += k[_K_ALPHA_D] * ((e - x[_EPREV]) * k[_K_HZ] - x[_DFILT])
    x[_EPREV] = e
    u = kp * e + kd * x[_DFILT]
    if vr != 0.0:
        u += k[_K_FF_V] * vr + (k[_K_FF_C] if vr > 0.0 else -k[_K_FF_C]) + k[_K_FF_A] * ar
    ilim = k[_K_ILIM]
    i_new = x[_ITERM] + ki * e * k[_K_DT]
    if i_new > ilim:
        i_new = ilim
    elif i_new < -ilim:
        i_new = -ilim
    # Anti-windup: integrate only while unsaturated or when it unwinds.
    un = u + i_new
    if -1.0 <= un <= 1.0 or (un > 1.0 and e < 0.0) or (un < -1.0 and e > 0.0):
        x[_ITERM] = i_new
    u += x[_ITERM]
    if u > 1.0:
        u = 1.0
    elif u < -1.0:
        u = -1.0
    pwm = k[_K_PWM]
    u = np.rint(u * pwm) / pwm  # half to even, as Python's round()
    x[_DUTY] = u
    return u


@numba.njit(cache=True)
def _stop_kernel(x, rpc):
    x[_MOVING] = 0.0
    x[_DUTY] = 0.0
    x[_ITERM] = 0.0
    x[_DFILT] = 0.0
    x[_EPREV] = 0.0
    x[_VREF] = 0.0
    x[_AREF] = 0.0
    x[_XREF] = x[_COUNTS] * rpc


@numba.njit(cache=True)
def latch_kernel(x, counts):
    """:meth:`TableController.latch` on a state vector (in place)."""
    x[_LATCHED] = counts
    x[_TRIGGERS] += 1.0


def counts_of_angle(table_angle: float, rad_per_count: float) -> int:
    """The encoder counter of a table angle (rad) at ``rad_per_count``
    (:meth:`TableController.counts_from_angle`; ``counts_of_angle_kernel`` is this
    same function compiled, for kernels)."""
    return math.floor(table_angle / rad_per_count + 1e-9)


counts_of_angle_kernel = numba.njit(cache=True)(counts_of_angle)


class TableController:
    """The firmware's control law and command handling; stateless (see module doc)."""

    def __init__(self, params: TableParams | None = None):
        self.params = p = params or TableParams()
        c, m = p.controller, p.motor
        self.dt = c.dt
        self._hz = c.loop_hz
        self.rad_per_count = p.mechanics.rad_per_count
        self._alpha_v = 1.0 - math.exp(-2.0 * math.pi * c.speed_filter_hz * self.dt)
        self._alpha_d = 1.0 - math.exp(-2.0 * math.pi * c.derivative_filter_hz * self.dt)
        self._ramp = c.ramp_gains
        self._cruise = c.cruise_gains
        self._kpos = c.position_gain
        self._ilim = c.integrator_limit
        self._pwm = c.pwm_steps
        self._win = c.stop_window
        self._vstop = c.stop_speed
        self._settle_max = round(c.settle_timeout_s * c.loop_hz)
        # Command limits in the wire's unit (whole millidegrees): compared exactly.
        self._max_speed_mdeg = round(c.max_speed_deg_s * pr.MDEG_PER_DEG)
        self._max_accel_mdeg = round(c.max_accel_deg_s2 * pr.MDEG_PER_DEG)
        self._max_position_mdeg = round(c.max_position_deg * pr.MDEG_PER_DEG)
        n, vs = p.gear_ratio, m.supply_voltage
        if c.feedforward:
            # Duty per table rad/s (back-EMF), per unit sign (friction), per rad/s^2.
            self._ff_v = m.back_emf_constant * n / vs
            self._ff_c = p.motor_coulomb_friction * m.resistance / (m.torque_constant * vs)
            self._ff_a = p.total_motor_inertia * n * m.resistance / (m.torque_constant * vs)
        else:
            self._ff_v = self._ff_c = self._ff_a = 0.0
        k = np.zeros(20)
        k[[_K_RPC, _K_HZ, _K_DT, _K_ALPHA_V, _K_ALPHA_D]] = self.rad_per_count, self._hz, self.dt, self._alpha_v, self._alpha_d
        k[[_K_RAMP_KP, _K_RAMP_KI, _K_RAMP_KD]] = self._ramp.kp, self._ramp.ki, self._ramp.kd
        k[[_K_CRUISE_KP, _K_CRUISE_KI, _K_CRUISE_KD]] = self._cruise.kp, self._cruise.ki, self._cruise.kd
        k[[_K_KPOS, _K_ILIM, _K_PWM, _K_WIN, _K_VSTOP, _K_SETTLE_MAX]] = (self._kpos, self._ilim, self._pwm, self._win,
                                                                         self._vstop, self._settle_max)
        k[[_K_FF_V, _K_FF_C, _K_FF_A]] = self._ff_v, self._ff_c, self._ff_a
        k.setflags(write=False)
        self._k = k
        # Compile (or load from numba's cache) now, not inside the first tick.
        tick_kernel(self.initial_state().x, 0, k)
        latch_kernel(self.initial_state().x, 0)

    @property
    def constants(self) -> np.ndarray:
        """The control law's constants as :func:`tick_kernel` takes them (read-only;
        ``rad_per_count`` at ``K_RAD_PER_COUNT``)."""
        return self._k

    def initial_state(self, counts: int = 0) -> ControllerState:
        c = self.params.controller
        x = counts * self.rad_per_count
        return ControllerState(
            counts=counts, target=x, target_mdeg=pr.to_mdeg(x), x_ref=x, profile=((0.0, x, 0.0, 0.0),),
            speed_limit=c.default_speed, accel_limit=c.default_accel,
            latched_counts=counts)

    # ------------------------------------------------------------ the loop

    def step(self, s: ControllerState, counts: int) -> float:
        """One control tick: read the encoder, return the PWM duty in [-1, 1].

        Speed from the counter difference (first-order filter); while moving, the
        reference (x, v, a) from the profile at the tick; velocity PID on
        ``v_ref + position_gain (x_ref - x) - speed`` (ramp or cruise gains, the
        derivative filtered, the integral clamped with anti-windup) plus the
        feedforward (back-EMF, friction, inertia); duty clamped to [-1, 1] and
        quantized to the PWM steps.  At the profile's end the motion stops once on
        target and still, or after the settle timeout (``tick_kernel`` runs it)."""
        return tick_kernel(s.x, counts, self._k)

    def step_vector(self, x: np.ndarray, counts: int) -> float:
        """:meth:`step` on a state vector (``ControllerState.x``) in place."""
        return tick_kernel(x, counts, self._k)

    def _stop(self, s: ControllerState) -> None:
        _stop_kernel(s.x, self.rad_per_count)

    # ----------------------------------------------------- inputs besides PWM

    def latch(self, s: ControllerState, counts: int) -> None:
        """The probe's sync trigger: capture the encoder counter (hardware capture)."""
        latch_kernel(s.x, counts)

    def counts_from_angle(self, table_angle: float) -> int:
        """Encoder counter for a table angle (rad): what a simulator with a table
        joint (no plant.py) feeds to :meth:`step` and :meth:`latch`."""
        return counts_of_angle(table_angle, self.rad_per_count)

    def voltage(self, duty: float) -> float:
        """Motor terminal voltage (V) for a duty from :meth:`step`."""
        return duty * self.params.motor.supply_voltage

    def position(self, s: ControllerState | None, counts: int | None = None) -> float:
        """Table angle (rad, multi-turn) of ``counts`` (default: ``s``'s last reading)."""
        return (s.counts if counts is None else counts) * self.rad_per_count

    def latched_position(self, s: ControllerState) -> float:
        return s.latched_counts * self.rad_per_count

    def command(self, s: ControllerState, cmd: pr.Command, counts: int | None = None) -> pr.Reply:
        """Execute one protocol command; ``counts`` = the encoder now (for H).

        Values are taken in whole millidegrees, as the wire carries them (an SI value
        from a Drake diagram is rounded to the millidegree first), and the limits are
        compared exactly on that integer: ``S90.001`` is E3 against a 90 deg/s limit.
        Targets are kept in millidegrees, so R steps add exactly."""
        op, v = cmd.op, cmd.value
        if op == pr.READ_POSITION:
            return pr.PositionReply(self.position(s, counts))
        if op == pr.READ_LATCHED:
            return pr.PositionReply(self.latched_position(s))
        if op not in pr.VALUE_OPS:
            return pr.ErrorReply(pr.ErrorCode.UNKNOWN_COMMAND)
        if v is None or not math.isfinite(v):
            return pr.ErrorReply(pr.ErrorCode.BAD_NUMBER)
        mdeg = pr.to_mdeg(v)
        if op == pr.SET_SPEED:
            if not 0 < mdeg <= self._max_speed_mdeg:
                return pr.ErrorReply(pr.ErrorCode.OUT_OF_RANGE)
            s.speed_limit = pr.from_mdeg(mdeg)
            return pr.ACK
        if op == pr.SET_ACCEL:
            if not 0 < mdeg <= self._max_accel_mdeg:
                return pr.ErrorReply(pr.ErrorCode.OUT_OF_RANGE)
            s.accel_limit = pr.from_mdeg(mdeg)
            return pr.ACK
        # R: relative to the last target, in whole millidegrees (steps do not drift).
        target = mdeg if op == pr.MOVE_TO else s.target_mdeg + mdeg
        if abs(target) > self._max_position_mdeg:
            return pr.ErrorReply(pr.ErrorCode.OUT_OF_RANGE)
        self.start_motion(s, pr.from_mdeg(target), counts)
        return pr.ACK

    def start_motion(self, s: ControllerState, target: float, counts: int | None = None) -> None:
        """New profile to ``target`` with the pending S and A, from the current
        reference (moving: continuous speed) or the measured position (at rest)."""
        if s.moving:
            x0, v0 = s.x_ref, s.v_ref
        else:
            x0, v0 = self.position(s, counts), 0.0
            s.i_term = s.d_filt = s.e_prev = 0.0
        s.profile = plan_trapezoid(x0, v0, target, s.speed_limit, s.accel_limit)
        s.motion_speed, s.motion_accel = s.speed_limit, s.accel_limit
        s.target = target
        s.target_mdeg = pr.to_mdeg(target)
        s.segment = 0
        s.profile_tick = 0
        s.settle_ticks = 0
        s.x_ref, s.v_ref = x0, v0
        s.moving = True


class TableSim:
    """Firmware + physics in lockstep: the emulator's core, deterministic.

    Tick k: the plant runs one period at the held duty, then the controller reads
    the counter and sets the duty for the next period.  Between ticks the plant's
    state is known exactly (constant voltage), which gives exact latches and reads.
    """

    def __init__(self, params: TableParams | None = None, substeps: int = 2):
        self.params = params or TableParams()
        self.controller = TableController(self.params)
        self.plant = TablePlant(self.params, substeps=substeps)
        self.state = self.controller.initial_state(self.plant.counts)
        self.dt = self.controller.dt
        self.tick = 0
        self._vs = self.params.motor.supply_voltage

    @property
    def time(self) -> float:
        return self.tick * self.dt

    def step(self, n: int = 1) -> None:
        plant, ctrl, s, vs = self.plant, self.controller, self.state, self._vs
        plant_step, ctrl_step = plant.step, ctrl.step
        mpc = plant._cpt
        floor = math.floor
        for _ in range(n):
            plant_step(s.duty * vs)
            ctrl_step(s, floor(plant.motor_angle * mpc))
        self.tick += n

    def run(self, seconds: float) -> None:
        self.step(round(seconds / self.dt))

    def advance_to(self, t: float) -> None:
        """Step whole ticks up to time ``t`` (no-op if already there)."""
        n = math.floor((t - self.time) / self.dt + 1e-9)
        if n > 0:
            self.step(n)

    def counts_at(self, t: float | None = None) -> int:
        """Encoder counter at ``t`` (>= the last tick, < the next), default: now."""
        if t is None or t <= self.time:
            return self.plant.counts
        return self.plant.counts_after(self.state.duty * self._vs, t - self.time)

    def angle_at(self, t: float | None = None) -> float:
        """True table angle at ``t`` (between ticks as in :meth:`counts_at`)."""
        if t is None or t <= self.time:
            return self.plant.angle
        return self.plant.angle_after(self.state.duty * self._vs, t - self.time)

    def command(self, cmd: pr.Command, t: float | None = None) -> pr.Reply:
        """Handle one command arriving at time ``t`` (after :meth:`advance_to`)."""
        return self.controller.command(self.state, cmd, self.counts_at(t))

    def trigger(self, t: float | None = None) -> None:
        """Sync trigger at time ``t``: latch the counter at that instant."""
        self.controller.latch(self.state, self.counts_at(t))

    @property
    def position(self) -> float:
        """What H would report now (rad), from the encoder."""
        return self.controller.position(self.state, self.plant.counts)

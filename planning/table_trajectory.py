"""The rotary table's motion model (Eq. 3-4), its limits, the cost weights, and the
trajectory every planner returns.

One sample per scan location j = 0..n-1: ``theta[j]`` is the table angle while
location j is scanned, ``omega[j]`` its speed there, ``accel[k]`` the constant
acceleration held over step k (location k -> k+1, duration dt).  theta is
continuous and unwrapped (the map lookup wraps).

A **pause** at step k (Algorithm 1): the scan stops after location k, the table
turns to ``theta[k+1]`` and the scan resumes at rest.  Such a step is exempt from
Eq. 3-4; by convention ``accel[k] = 0`` and ``omega[k+1] = 0``.  Every other step
obeys Eq. 3-4 exactly::

    omega[k+1] = omega[k] + accel[k]*dt
    theta[k+1] = theta[k] + omega[k]*dt + accel[k]*dt**2/2

``step`` is the scalar definition (the online planner calls it); ``integrate`` and
``rollout`` are the same equations as prefix sums, vectorized.  No other module
integrates table motion.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scancell import limits as lim
from scancell.units import deg_to_rad, rad_to_deg


@dataclass(frozen=True)
class TableLimits:
    """Speed and acceleration limits of the rotary table (SI: rad/s, rad/s^2).

    Defaults: a 12 V DC motor through a 1:480 spur-gear chain.  A ~8100 rpm motor
    gives ~100 deg/s no-load at the table (the firmware accepts up to 90 deg/s);
    30 deg/s, the firmware's power-up speed, leaves margin for the PID.  The
    acceleration is bounded by the motor's torque against the load's inertia and
    by the workpiece not slipping; 60 deg/s^2 reaches full speed in 0.5 s.
    """

    omega_max: float = deg_to_rad(30.0)
    accel_max: float = deg_to_rad(60.0)

    def __post_init__(self):
        for name, (lo, hi) in (("omega_max", lim.TABLE_SPEED_RANGE), ("accel_max", lim.TABLE_ACCEL_RANGE)):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"table limit {name} must be a finite number > 0, got {v!r}")
            if not lo <= v <= hi:
                unit = "deg/s" if name == "omega_max" else "deg/s^2"
                raise ValueError(f"table limit {name} = {rad_to_deg(v):.6g} {unit} is outside "
                                 f"[{rad_to_deg(lo):g}, {rad_to_deg(hi):g}] {unit} (scancell.limits)")


@dataclass(frozen=True)
class CostWeights:
    """Weights of the path cost (Eq. 5-7), SI units.

    k_a (s^4/rad^2) and k_w (s^2/rad^2) weight a^2 and omega^2 per step.  With the
    default limits, full acceleration costs ~1.1 per step and full speed ~0.14 per
    step, against a grey cost 1 - f_R in [0, 1] per location: the table moves to a
    lighter region when it stays there for a few steps, and does not race around.

    c_pause is what one pause (Algorithm 1) costs: the scan stops, so it is priced
    like many steps on a dark cell; a path with a pause never looks cheaper than a
    pause-free path merely because the pause "teleported" the table.  c_turn (per
    radian, default 0: the paper charges the pause, not its turn) prices the turn
    made during a pause; ``cost.pause_cost`` is the one definition.
    """

    k_a: float = 10.0
    k_w: float = 1.0
    c_pause: float = 50.0
    c_turn: float = 0.0

    def __post_init__(self):
        for name in ("k_a", "k_w", "c_pause", "c_turn"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"cost weight {name} must be a finite number >= 0, got {v!r}")


def step(theta, omega, accel, dt):
    """One step of Eq. 3-4: (theta, omega) after holding ``accel`` for ``dt``."""
    return theta + omega * dt + accel * (0.5 * dt * dt), omega + accel * dt


def rollout(theta0, omega0, accel, dt):
    """Eq. 3-4 iterated over the last axis of ``accel`` (..., n), vectorized.

    Returns (theta, omega), each (..., n): the states after steps 1..n.
    """
    accel = np.asarray(accel, dtype=float)
    omega = np.asarray(omega0, dtype=float)[..., None] + np.cumsum(accel, axis=-1) * dt
    omega_before = np.concatenate([np.broadcast_to(np.asarray(omega0, dtype=float)[..., None], omega[..., :1].shape),
                                   omega[..., :-1]], axis=-1)
    theta = np.asarray(theta0, dtype=float)[..., None] + np.cumsum(omega_before * dt + accel * (0.5 * dt * dt), axis=-1)
    return theta, omega


def saturated_rays(omega0, accel, n_steps, dt, omega_max):
    """Per-step accelerations of constant-acceleration rays that stop accelerating at
    the speed limit: ``accel`` (n_r,) -> (n_r, n_steps).  The step where a ray
    reaches the limit holds the partial acceleration that lands exactly on it."""
    k = np.arange(1, n_steps + 1)
    omega = np.clip(omega0 + np.asarray(accel, dtype=float)[:, None] * (k * dt), -omega_max, omega_max)
    return np.diff(omega, axis=1, prepend=omega0) / dt


@dataclass
class TableTrajectory:
    """A planned table motion: one (theta, omega) per location, one accel per step.

    Build with ``TableTrajectory.integrate`` so that Eq. 3-4 hold by construction.
    ``pauses`` are the steps k whose transition k -> k+1 is a pause (sorted).
    """

    theta: np.ndarray
    omega: np.ndarray
    accel: np.ndarray
    dt: float
    pauses: tuple = ()
    planner: str = ""
    info: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.theta)

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n) * self.dt

    @classmethod
    def integrate(cls, theta0, omega0, accel, dt, pause_thetas: dict | None = None, **kw) -> "TableTrajectory":
        """The trajectory from (theta0, omega0) holding ``accel[k]`` over step k.

        ``pause_thetas`` maps a step k to the angle the table is turned to during a
        pause after location k (the scan resumes at rest); accel[k] is ignored there.
        """
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"integrate: time step dt must be a finite number > 0, got {dt!r}")
        if not (np.isfinite(theta0) and np.isfinite(omega0)):
            raise ValueError(f"integrate: start theta0 = {theta0!r}, omega0 = {omega0!r} must be finite")
        accel = np.array(accel, dtype=float)
        if accel.ndim != 1:
            raise ValueError(f"integrate: accel must be a 1-D sequence, got shape {accel.shape}")
        if not np.all(np.isfinite(accel)):
            raise ValueError(f"integrate: accel has NaN or inf at step(s) {np.flatnonzero(~np.isfinite(accel))[:5].tolist()}")
        n = len(accel) + 1
        theta = np.empty(n)
        omega = np.empty(n)
        pause_thetas = dict(pause_thetas or {})
        for k in pause_thetas:
            accel[k] = 0.0
        # Segments between pauses are prefix sums of Eq. 3-4.
        start, th0, om0 = 0, float(theta0), float(omega0)
        for k in sorted(pause_thetas) + [n - 1]:
            theta[start] = th0
            omega[start] = om0
            if k > start:
                th, om = rollout(th0, om0, accel[start:k], dt)
                theta[start + 1 : k + 1] = th
                omega[start + 1 : k + 1] = om
            if k < n - 1:
                start, th0, om0 = k + 1, float(pause_thetas[k]), 0.0
        return cls(theta=theta, omega=omega, accel=accel, dt=float(dt), pauses=tuple(sorted(pause_thetas)), **kw)

    def motion_errors(self) -> tuple[float, float]:
        """Largest residuals of Eq. 3 (speed) and Eq. 4 (angle) over non-pause steps."""
        th_next, om_next = step(self.theta[:-1], self.omega[:-1], self.accel, self.dt)
        ok = np.ones(self.n - 1, dtype=bool)
        ok[list(self.pauses)] = False
        if not ok.any():
            return 0.0, 0.0
        return (float(np.max(np.abs(om_next - self.omega[1:])[ok])),
                float(np.max(np.abs(th_next - self.theta[1:])[ok])))

    def limit_excess(self, limits: TableLimits) -> tuple[float, float]:
        """(max |omega| / omega_max, max |a| / accel_max): <= 1 when within limits."""
        a = np.delete(self.accel, list(self.pauses)) if self.pauses else self.accel
        return (float(np.max(np.abs(self.omega)) / limits.omega_max),
                float(np.max(np.abs(a), initial=0.0) / limits.accel_max))

    def jerk_peak(self) -> float:
        """Peak |a[k+1] - a[k]| over consecutive steps not separated by a pause."""
        da = np.abs(np.diff(self.accel))
        bad = set(self.pauses) | {p - 1 for p in self.pauses}
        keep = [i for i in range(len(da)) if i not in bad]
        return float(np.max(da[keep], initial=0.0))


def require_passable(cmap) -> None:
    """ValueError if some location is black at every table angle: no plan can pass."""
    all_black = np.flatnonzero(cmap.black.all(axis=0))
    if all_black.size:
        raise ValueError(f"every table angle is black at location(s) {all_black[:10].tolist()}: no plan can pass")


def check_start(cmap, theta0, omega0, limits: TableLimits):
    """The bad-input rules every offline planner shares (clear ValueErrors)."""
    if not (np.isfinite(theta0) and np.isfinite(omega0)):
        raise ValueError(f"start state must be finite, got theta0={theta0!r}, omega0={omega0!r}")
    if abs(omega0) > limits.omega_max * (1 + 1e-12):
        raise ValueError(f"start speed |omega0|={abs(omega0):g} rad/s exceeds omega_max={limits.omega_max:g} rad/s")
    if cmap.n_locations < 2:
        raise ValueError("a plan needs at least 2 locations")
    require_passable(cmap)
    if not bool(cmap.inrange(theta0, 0)):
        raise ValueError(f"start angle theta0={theta0:g} rad is on a black cell of location 0; "
                         "turn the table to an allowed angle before the scan starts")

"""A closed-loop optimal policy: the backward DP's cost-to-go, used online.

Once per map, ``optimal.cost_to_go`` computes V_j(theta, omega) on a state lattice
(float32; memory 4 * n_locations * n_speeds * n_angles bytes, stated by
``OptimalPolicyStepper.table_bytes`` and bounded by ``OptimalPolicyParams.max_table_bytes``:
the lattice is coarsened until the tables fit).  Online, at the *measured*
continuous state (theta, omega) of location k, every candidate acceleration a
(``n_actions`` spread over what the limits allow from omega, plus a = 0) is scored

    k_a a^2 + k_w omega^2 + (1 - f(theta', k+1)) + V_{k+1}(theta', omega')

with (theta', omega') from Eq. 3-4 and V interpolated bilinearly in (omega, theta)
(nodes with no path hold a large finite cost, so states near black are avoided
rather than poisoning the interpolation); a next state on black is not a candidate.
A pause (the scan stops, the table turns to the best landing angle of location k+1
and stops) costs ``k_w omega^2 + pause_cost(turn) + grey + V_{k+1}(rest)``, priced
by the same ``cost.pause_cost``; the policy pauses when that is cheaper than every
motion, or when every motion lands on black.

Because it decides from the measured state, it needs no plan to follow: a start off
the lattice, a table that lags its commands, or a stale measurement only change the
state it decides from.  ``OptimalPolicyStepper.step`` has the interface of
``RayShootingStepper.step`` (returns a ``RayStep``; holds no state that changes).

**Following the offline optimum.**  V is the cost-to-go of a coarse lattice (its
accelerations come in steps of d_omega/dt, 30 deg/s^2 at the defaults), so V alone
steers 4-5 % above the continuous optimum even with no disturbance (measured: the
gap is the policy's, not the noise's).  Given a ``reference`` plan (the refined
offline optimum), each step adds the candidates "rejoin the reference over H steps"
(H = rejoin_time/dt, 2x, 4x; ``_rejoin``: the reference's accelerations plus the
least-squares correction that cancels the angle and speed deviation after H steps),
priced by their own stage costs plus the reference's *exact* remaining cost.  Rays
priced by V still win where V knows a cheaper way (after a large disturbance, or
where the reference's corridor is lost), so the policy stays closed-loop and global;
near the reference it is a tracking controller whose corrections are spread over
seconds rather than fought step by step.  Where the reference pauses, its landing is
a pause option beside V's.

**Estimating the speed.**  A real speed measurement is noisy; reacting to every
wiggle costs k_a a^2.  ``estimate_state`` keeps the speed predicted from the last
command and moves it toward the measurement with a gain while the two agree within
3x the expected noise; a larger discrepancy (a lagging table, a push, a stale
reading caught up) is taken as measured.  The angle is taken as measured.  The
prediction lives with the caller (``plan_policy``'s loop, the diagram planner's
state), so the stepper stays stateless.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba
import numpy as np

from scancell.planning.configuration_map import map_value
from scancell.planning.cost import pause_cost, step_costs
from scancell.planning.optimal import PauseLandings, cost_to_go, interp_v, make_lattice
from scancell.planning.ray_shooting import RayStep
from scancell.planning.table_trajectory import CostWeights, TableLimits, TableTrajectory, check_start, require_passable, step
from scancell.units import deg_to_rad

# Rejoin candidates per step: a span of 2 steps (the shortest that cancels both the
# angle and the speed deviation), then rejoin_time/4, /2, x1, x2, x4 (REJOIN_SPANS of
# these; measured on a tuning suite, unseen_suite(seed=50000): one
# span of 0.8 s cost 6 % under 0.5 deg/s speed pushes, 1.6/3.2/6.4 s 2 %; the short
# spans snap back before a narrow passage the reference threads, where a slower
# rejoin would clip black and be refused, leaving V and often a pause).
REJOIN_SPANS = 5
# V at nodes with no path to the end (inf in the DP) is stored as this finite cost.
NO_PATH = np.float32(1e7)


@dataclass(frozen=True)
class OptimalPolicyParams:
    """Settings of the closed-loop policy.

    speed_steps: lattice speed cells from 0 to omega_max of the cost-to-go tables
    (10: 3 deg/s at the default limits; dt = 0.1 s gives 2400 angle nodes).
    n_actions: accelerations tried per step (evenly over the feasible range, plus 0).
    horizon: steps each candidate acceleration is held (a ray, as in Ray Shooting)
    before V prices the state reached; 1 = the plain one-step lookahead on V.
    max_table_bytes: the tables' memory bound; speed_steps is lowered until they fit.
    rejoin_time: with a reference plan, the middle one of the REJOIN_SPANS spans
    (rejoin_time/4 ... 4*rejoin_time) over which a deviation from it is cancelled
    (``_rejoin``).
    speed_noise: rms noise of the speed measurement (rad/s) the estimator expects
    (default 0.5 deg/s, an assumption: set your table's): the measured speed is
    blended into the speed predicted from the last command with ``speed_gain`` while
    the two agree within 3 x speed_noise, and taken as it is beyond (a real
    discrepancy: a lagging table, a disturbance, a stale reading caught up).
    0: no filtering.
    """

    speed_steps: int = 10
    n_actions: int = 41
    horizon: int = 8
    pauses: bool = True
    max_table_bytes: float = 400e6
    rejoin_time: float = 1.6
    speed_noise: float = deg_to_rad(0.5)
    speed_gain: float = 0.3

    def __post_init__(self):
        if self.speed_steps < 2 or self.n_actions < 3 or self.horizon < 1:
            raise ValueError(f"speed_steps must be >= 2, n_actions >= 3 and horizon >= 1, got "
                             f"{self.speed_steps}, {self.n_actions}, {self.horizon}")
        if not self.max_table_bytes > 0:
            raise ValueError(f"max_table_bytes must be > 0, got {self.max_table_bytes!r}")
        if not (self.rejoin_time > 0 and self.speed_noise >= 0 and 0 < self.speed_gain <= 1):
            raise ValueError(f"rejoin_time must be > 0 s, speed_noise >= 0 and speed_gain in (0, 1], got "
                             f"{self.rejoin_time!r}, {self.speed_noise!r}, {self.speed_gain!r}")


@numba.njit(cache=True)
def _decide(values, map_d_theta, V, theta, omega, alt_lo, alt_hi, k, horizon, rejoin_steps, dt, a_max, omega_max, k_a, k_w,
            d_theta, d_omega, q_min, n_actions, out_costs, ref_theta, ref_omega, ref_accel, ref_ctg, ref_next_pause):
    """Score the candidate accelerations, each held for ``horizon`` steps (stopping at
    the speed limit) and then priced by V; a candidate whose first step lands on black
    is out, one that would hit black later is priced by V from its last state off
    black (only the first step is committed).  With a reference plan (ref_theta.size
    > 0) one more candidate, index n_actions + 1: rejoin it (``_rejoin``), priced by
    the reference's own remaining cost.  Returns (best index or -1, accel)."""
    lo = max(-a_max, (-omega_max - omega) / dt)
    hi = min(a_max, (omega_max - omega) / dt)
    if hi < lo:  # measured above the speed limit: brake as hard as allowed
        lo = hi = -a_max if omega > 0 else a_max
    L = V.shape[0]
    h_end = min(k + horizon, L - 1)
    best, best_c, best_a = -1, np.inf, 0.0
    for i in range(n_actions + 1):
        a0 = 0.0 if i == n_actions else lo + (hi - lo) * i / (n_actions - 1)
        if a0 < lo or a0 > hi:
            out_costs[i] = np.inf
            continue
        th, om, c = theta, omega, 0.0
        first_ok = True
        for j in range(k + 1, h_end + 1):
            om_next = min(max(om + a0 * dt, -omega_max), omega_max)
            a = (om_next - om) / dt
            th_prev, om_prev = th, om
            step_c = k_a * a * a + k_w * om * om
            th = th + om * dt + a * (0.5 * dt * dt)
            om = om_next
            f = map_value(values, map_d_theta, th, j)
            if j == k + 1 and f > 0.0 and not _off_black_for(values, map_d_theta, th, omega, alt_lo, alt_hi, dt, j):
                f = 0.0
            if f <= 0.0:
                if j == k + 1:
                    first_ok = False
                else:  # held no further: V prices the rest from the last state off black
                    c += interp_v(V[j - 1], th_prev, om_prev, d_theta, d_omega, q_min)
                break
            c += step_c
            c += 1.0 - f
            if j == h_end:
                c += interp_v(V[j], th, om, d_theta, d_omega, q_min)
        if not first_ok:
            out_costs[i] = np.inf
            continue
        out_costs[i] = c
        if c < best_c:
            best, best_c, best_a = i, c, a0
    if ref_theta.size > 0:  # rejoin the reference over 2, rejoin_steps/4, /2, x1, x2, x4 steps
        i = n_actions + 1
        out_costs[i] = np.inf
        h = 2
        for span in range(REJOIN_SPANS + 1):
            if span == 1:
                h = max(2, rejoin_steps // 4)
            elif span > 1:
                h *= 2
            c, a0 = _rejoin(values, map_d_theta, theta, omega, alt_lo, alt_hi, k, h, dt, a_max, omega_max, k_a, k_w,
                            ref_theta, ref_omega, ref_accel, ref_ctg, ref_next_pause)
            if c < out_costs[i]:
                out_costs[i] = c
            if c < best_c:
                best, best_c, best_a = i, c, a0
    return best, best_a


@numba.njit(cache=True, inline="always")
def _off_black_for(values, map_d_theta, th, omega, alt_lo, alt_hi, dt, j):
    """Is the next angle ``th`` (reached from speed ``omega``) off black also if the
    speed was any in [alt_lo, alt_hi]?  Both ends are checked: the angles between are
    less than a map cell apart, so no black cell fits between two allowed ends."""
    if alt_lo != omega and map_value(values, map_d_theta, th + (alt_lo - omega) * dt, j) <= 0.0:
        return False
    if alt_hi != omega and map_value(values, map_d_theta, th + (alt_hi - omega) * dt, j) <= 0.0:
        return False
    return True


@numba.njit(cache=True)
def _rejoin(values, map_d_theta, theta, omega, alt_lo, alt_hi, k, horizon, dt, a_max, omega_max, k_a, k_w,
            ref_theta, ref_omega, ref_accel, ref_ctg, ref_next_pause):
    """(cost, first acceleration) of rejoining the reference plan from (theta, omega)
    at location k: the reference's accelerations plus the least-squares correction
    c_i = alpha + beta*(H - i - 1/2) that cancels the angle and speed deviation after
    H = min(horizon, steps to the reference's next pause) steps (H = 1: the angle
    only), then the reference's exact remaining cost.  inf if a step breaks a limit
    or lands on black (then it is no plan), or if the reference pauses at step k."""
    p = ref_next_pause[k]  # the reference's first pause step >= k (L - 1 if none)
    H = min(horizon, p - k)
    if H < 1:
        return np.inf, 0.0
    e_th = theta - ref_theta[k]
    e_om = omega - ref_omega[k]
    # final deviation = (e_th + H dt e_om + dt^2 sum c_i w_i,  e_om + dt sum c_i), w_i = H - i - 1/2
    alpha, beta = 0.0, 0.0
    if H == 1:
        alpha = -(e_th + dt * e_om) / (0.5 * dt * dt)
    else:
        s0 = float(H)
        s1 = H * H / 2.0
        s2 = H * H * H / 3.0 - H / 12.0
        r0 = -e_om / dt
        r1 = -(e_th + H * dt * e_om) / (dt * dt)
        det = s0 * s2 - s1 * s1
        alpha = (r0 * s2 - r1 * s1) / det
        beta = (s0 * r1 - s1 * r0) / det
    th, om, c = theta, omega, 0.0
    tol = 1e-9
    first_a = 0.0
    for i in range(H):
        a = ref_accel[k + i] + alpha + beta * (H - i - 0.5)
        if abs(a) > a_max * (1 + tol):
            return np.inf, 0.0
        if i == 0:
            first_a = a
        c += k_a * a * a + k_w * om * om
        th = th + om * dt + a * (0.5 * dt * dt)
        om = om + a * dt
        if abs(om) > omega_max * (1 + tol):
            return np.inf, 0.0
        f = map_value(values, map_d_theta, th, k + i + 1)
        if i == 0 and f > 0.0 and not _off_black_for(values, map_d_theta, th, omega, alt_lo, alt_hi, dt, k + 1):
            f = 0.0
        if f <= 0.0:
            return np.inf, 0.0
        c += 1.0 - f
    return c + ref_ctg[k + H], first_a


class OptimalPolicyStepper:
    """The closed-loop policy (module docstring): ``step(k, theta, omega)`` -> RayStep."""

    def __init__(self, cmap, limits: TableLimits | None = None, weights: CostWeights | None = None,
                 params: OptimalPolicyParams | None = None, reference: TableTrajectory | None = None):
        self.cmap = cmap
        self.limits = limits or TableLimits()
        self.weights = weights or CostWeights()
        self.params = params or OptimalPolicyParams()
        require_passable(cmap)
        t0 = time.perf_counter()
        ss = self.params.speed_steps
        need, last_n = np.inf, None
        while ss >= 2:
            try:
                lat = make_lattice(cmap.dt, self.limits, 0.0, ss, min_angles=cmap.n_angles)
            except ValueError:  # too coarse for the limits
                break
            if lat.n_theta == last_n:  # make_lattice's floor for the acceleration limit: no coarser lattice
                break
            last_n = lat.n_theta
            need = 4 * cmap.n_locations * lat.n_theta * (lat.n_speeds + 1) + 8 * cmap.n_locations * lat.n_theta
            if need <= self.params.max_table_bytes:
                break
            ss -= 1
        if need > self.params.max_table_bytes:
            raise ValueError(f"the policy tables need {need / 1e6:.1f} MB even at the coarsest lattice, above "
                             f"max_table_bytes {self.params.max_table_bytes / 1e6:.0f} MB")
        self.tables = cost_to_go(cmap, self.limits, self.weights, speed_steps=ss, pauses=self.params.pauses)
        lat = self.tables.lattice
        V = self.tables.V
        np.minimum(V, NO_PATH, out=V)
        self._values = np.ascontiguousarray(cmap.values)
        self._pauses = PauseLandings(self.tables, self.weights, float(NO_PATH))
        self.table_time = time.perf_counter() - t0
        self._rejoin_steps = max(1, int(round(self.params.rejoin_time / cmap.dt)))
        self.set_reference(reference)

    def with_options(self, reference="same", params: OptimalPolicyParams | None = None) -> "OptimalPolicyStepper":
        """A stepper sharing these tables with another reference plan (None: V alone)
        and/or other params (the lattice settings must match the tables')."""
        import copy

        other = copy.copy(self)
        if params is not None:
            other.params = params
            other._rejoin_steps = max(1, int(round(params.rejoin_time / self.cmap.dt)))
        if reference != "same":
            other.set_reference(reference)
        elif params is not None:
            other.set_reference(self.reference)
        return other

    def estimate(self, measured: tuple[float, float], predicted: tuple[float, float] | None) -> tuple[float, float]:
        """The state to decide from: the measured angle, and the measured speed
        filtered against ``predicted`` (the state the last command leads to), see
        ``OptimalPolicyParams.speed_noise``.  No prediction (the first step, after a
        pause) or no noise: the measurement."""
        return estimate_state(measured, predicted, self.params)

    def set_reference(self, reference: TableTrajectory | None) -> None:
        """Follow ``reference`` (a plan of this map, e.g. the offline optimum) where
        rejoining it is the cheapest candidate; None: V alone."""
        self.reference = reference
        if reference is None:
            e = np.zeros(0)
            self._ref = (e, e, e, e, np.zeros(0, dtype=np.int64))
            return
        if reference.n != self.cmap.n_locations or abs(reference.dt - self.cmap.dt) > 1e-12:
            raise ValueError(f"reference plan has {reference.n} samples at dt {reference.dt:g} s; the map "
                             f"{self.cmap.n_locations} locations at dt {self.cmap.dt:g} s")
        self._ref = _reference_arrays(reference, self.cmap, self.weights)

    @property
    def table_bytes(self) -> int:
        return self.tables.nbytes + self._pauses.nbytes

    def pause_option(self, k: int, theta: float, omega: float) -> tuple[float, float]:
        """(cost, landing angle) of pausing after location k."""
        return self._pauses.option(k, theta, omega)

    def decide(self, k: int, measured: tuple[float, float], predicted: tuple[float, float] | None) -> RayStep:
        """The step from location k given the measured state and the state the last
        command predicts (None: none): ``step`` from the estimated state, the
        plausible speeds spanning the estimate, the measurement and the prediction
        (the next location must be off black for all of them: the true speed may be
        the measured one, as after a push, or the predicted one, as when only the
        reading is noisy).  What ``plan_policy`` and the diagram's planner call."""
        theta, omega = self.estimate(measured, predicted)
        speeds = [omega, float(measured[1])] + ([float(predicted[1])] if predicted is not None else [])
        return self.step(k, theta, omega, plausible=(min(speeds), max(speeds)))

    def step(self, k: int, theta: float, omega: float, plausible: tuple[float, float] | None = None) -> RayStep:
        """The decision at location k from (theta, omega); ``plausible`` = the range
        of speeds the table may really have (the next location must be off black for
        all of them; default: omega exactly)."""
        if not (0 <= k < self.cmap.n_locations - 1):
            raise ValueError(f"step index k={k} outside 0..{self.cmap.n_locations - 2}")
        if not (np.isfinite(theta) and np.isfinite(omega)):
            raise ValueError(f"measured table state must be finite, got theta={theta!r}, omega={omega!r}")
        theta, omega = float(theta), float(omega)
        lat, w, lim = self.tables.lattice, self.weights, self.limits
        costs = np.empty(self.params.n_actions + 2)
        costs[-1] = np.inf
        lo, hi = (omega, omega) if plausible is None else (float(min(plausible[0], omega)), float(max(plausible[1], omega)))
        if not (np.isfinite(lo) and np.isfinite(hi)):
            lo = hi = omega
        best, a = _decide(self._values, self.cmap.d_theta, self.tables.V, theta, omega, lo, hi, k, self.params.horizon,
                          self._rejoin_steps, self.cmap.dt,
                          lim.accel_max, lim.omega_max, w.k_a, w.k_w, lat.d_theta, lat.d_omega, lat.q_min,
                          self.params.n_actions, costs, *self._ref)
        best_cost = costs[best] if best >= 0 else np.inf
        if self.params.pauses:
            p_cost, target = self.pause_option(k, theta, omega)
            ref_theta, _, _, ref_ctg, ref_next_pause = self._ref
            if ref_theta.size and ref_next_pause[k] == k:  # the reference pauses here: its landing
                land = float(ref_theta[k + 1])
                r_cost = (w.k_w * omega * omega + float(pause_cost(land - theta, w)) + 1.0
                          - float(self.cmap.lookup(land, k + 1)) + float(ref_ctg[k + 1]))
                if r_cost < p_cost:
                    p_cost, target = r_cost, land
            if p_cost < best_cost or best < 0:
                if not np.isfinite(p_cost):  # no lattice landing in range: Algorithm 1's angle
                    from scancell.planning.ray_shooting import fallback_angle

                    target = fallback_angle(self.cmap, theta, k + 1)
                return RayStep(0.0, target, 0.0, True, best, costs)
        elif best < 0:
            from scancell.planning.ray_shooting import fallback_angle

            return RayStep(0.0, fallback_angle(self.cmap, theta, k + 1), 0.0, True, best, costs)
        dt = self.cmap.dt
        return RayStep(a, theta + omega * dt + a * (0.5 * dt * dt), omega + a * dt, False, best, costs)


def estimate_state(measured, predicted, params: OptimalPolicyParams) -> tuple[float, float]:
    """``OptimalPolicyStepper.estimate`` (one definition for the offline runs and the
    diagram's planner)."""
    theta, omega = float(measured[0]), float(measured[1])
    if predicted is None or params.speed_noise <= 0.0:
        return theta, omega
    nu = omega - float(predicted[1])
    if abs(nu) > 3.0 * params.speed_noise:
        return theta, omega
    return theta, float(predicted[1]) + params.speed_gain * nu


def _reference_arrays(ref: TableTrajectory, cmap, weights: CostWeights):
    """(theta, omega, accel, remaining cost, next pause) of a reference plan for
    ``_decide``: remaining[j] = its cost from location j to the end, not counting
    location j's grey (as V), priced by ``cost`` like ``path_cost``; next_pause[k] =
    its first pause step >= k (n - 1 if none)."""
    n = ref.n
    grey = 1.0 - cmap.lookup(ref.theta, np.arange(n))
    stage = step_costs(ref.accel, ref.omega[:-1], weights)
    pauses = np.asarray(ref.pauses, dtype=np.int64)
    if pauses.size:
        stage[pauses] += pause_cost(ref.theta[pauses + 1] - ref.theta[pauses], weights)
    per_step = stage + grey[1:]
    remaining = np.zeros(n)
    remaining[:-1] = np.cumsum(per_step[::-1])[::-1]
    next_pause = np.full(n, n - 1, dtype=np.int64)
    for k in sorted(ref.pauses, reverse=True):
        next_pause[: k + 1] = k
    accel = np.append(ref.accel, 0.0)  # step n-1 does not exist; padded for the numba kernel
    return (np.ascontiguousarray(ref.theta, dtype=float), np.ascontiguousarray(ref.omega, dtype=float), accel,
            remaining, next_pause)


def plan_policy(cmap, theta0: float = 0.0, omega0: float = 0.0, limits: TableLimits | None = None,
                weights: CostWeights | None = None, params: OptimalPolicyParams | None = None,
                stepper: OptimalPolicyStepper | None = None, measure=None, disturb=None) -> TableTrajectory:
    """The policy run over the whole map from (theta0, omega0), the table following
    each decision exactly (Eq. 3-4 from its true state).  ``measure(k, theta, omega)
    -> (theta, omega)``, if given, is what the policy sees instead of the true state
    (noise, a stale or lagging reading); ``disturb(k, theta, omega) -> (theta, omega)``
    perturbs the true state after each motion step (a table that does not do exactly
    what it was told).  The executed states are returned, with the *commanded*
    accelerations in ``accel`` (what the planner asked for; a disturbance's own
    speed change is not charged to it), so ``path_cost`` scores the executed angles
    and speeds and the planner's commands."""
    limits = limits or TableLimits()
    theta0, omega0 = float(theta0), float(omega0)
    check_start(cmap, theta0, omega0, limits)
    stepper = stepper or OptimalPolicyStepper(cmap, limits, weights, params)
    t0 = time.perf_counter()
    n = cmap.n_locations
    accel = np.zeros(n - 1)
    thetas, omegas = np.empty(n), np.empty(n)
    thetas[0], omegas[0] = theta0, omega0
    pauses = []
    th, om = theta0, omega0
    om_max = limits.omega_max
    predicted = None
    for k in range(n - 1):
        seen = (th, om) if measure is None else measure(k, th, om)
        s = stepper.decide(k, seen, predicted)
        predicted = None if s.paused else (s.theta_next, s.omega_next)
        if s.paused:
            pauses.append(k)
            th, om = s.theta_next, 0.0
        else:
            # the decided acceleration, from the true state, within the speed limit
            a = (min(max(om + s.accel * cmap.dt, -om_max), om_max) - om) / cmap.dt
            accel[k] = a
            th, om = step(th, om, a, cmap.dt)
            if disturb is not None:
                th, om = disturb(k, th, om)
                om = min(max(om, -om_max), om_max)
        thetas[k + 1], omegas[k + 1] = th, om
    elapsed = time.perf_counter() - t0
    traj = TableTrajectory(theta=thetas, omega=omegas, accel=accel, dt=cmap.dt, pauses=tuple(pauses),
                           planner="optimal_policy")
    traj.info.update(time=elapsed, time_per_step=elapsed / max(n - 1, 1), table_time=stepper.table_time,
                     table_bytes=stepper.table_bytes)
    return traj

"""Ray Shooting (the paper's Algorithm 2 with evalpath) and the Algorithm 1 fallback.

At location k the planner shoots n_r constant-acceleration rays over the next p
locations, scores each (Eq. 5-6 along the ray, plus a penalty if it hits black),
applies the best ray's acceleration for one step, and repeats.  If that step lands
on black, the scan pauses and the table turns to the nearest allowed angle
(Algorithm 1), the pause is recorded and the table resumes at rest.

Choices beyond the paper's text, each measured on random maps (docs/planners.md):

- rays are ``a_max * sign(x) * |x|**ray_power`` for x uniform in [-1, 1], an odd
  count so 0 is a ray: denser near zero;
- a ray that would pass omega_max holds the speed limit from then on (the step that
  reaches it takes the partial acceleration), so every ray obeys the limits;
- a ray that hits black costs what it accumulated plus ``c_big`` per lookahead step
  it fails to survive (the step that hits black included).  With a constant c_big
  (``growing_penalty=False``, the paper's rule) the ray that hits black soonest is cheapest among failing rays and
  the table falls into pause loops; the growing penalty prefers the ray that
  survives longest.

``RayShootingStepper.step`` is the online form (one decision from a measured
state); ``plan_ray_shooting`` runs it over the whole map from (theta0, omega0).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from scancell.planning.configuration_map import map_value, map_values
from scancell.planning.optimal import PauseLandings, cost_to_go, interp_v
from scancell.planning.table_trajectory import (
    CostWeights,
    TableLimits,
    TableTrajectory,
    check_start,
    rollout,
    saturated_rays,
    require_passable,
    step,
)

try:  # numba pays here: ~10x on the per-step ray scoring (bench/planners.py)
    import numba

    _step_nb = numba.njit(cache=True)(step)  # the same Eq. 3-4, compiled
except ImportError:  # pragma: no cover - numba is a dependency; numpy is the fallback
    numba = None


# With the terminal-value option, a ray whose first step is on black costs this much.
NOT_A_MOVE = 1e9


@dataclass(frozen=True)
class RayShootingParams:
    """Ray Shooting settings.

    lookahead p in steps: 45 = 4.5 s at dt = 0.1 s.  The table needs ~0.5 s to stop
    from full speed and ~2-3 s to turn 60 deg, so it must see a band coming that
    far ahead; on the random suite p = 20 -> 45 cut the worst cost ratio 3.6 -> 1.4.
    n_rays, ray_power: 21 rays a_max*x**3: the finest ray ~0.1 % of a_max.
    c_big: the penalty per lookahead step a ray fails to survive (see the module).
    """

    lookahead: int = 45
    n_rays: int = 21
    ray_power: float = 3.0
    c_big: float = 10.0
    growing_penalty: bool = True
    use_numba: bool = True
    # Option (not the paper's): price the state where a ray ends, or the last state
    # before it would hit black (instead of c_big), by the backward DP's cost-to-go on a
    # coarse lattice (``optimal.cost_to_go``), so the rays see past their lookahead
    # (which way round an obstacle is shorter), and pause where V says a pause is
    # cheaper than every ray.
    terminal_value: bool = False
    value_speed_steps: int = 10

    def __post_init__(self):
        if self.lookahead < 1 or self.n_rays < 1:
            raise ValueError(f"lookahead and n_rays must be >= 1, got {self.lookahead}, {self.n_rays}")
        if not (self.ray_power > 0 and self.c_big > 0):
            raise ValueError("ray_power and c_big must be > 0")

    def rays(self, accel_max: float) -> np.ndarray:
        n = self.n_rays | 1  # odd: zero is a ray
        x = np.linspace(-1.0, 1.0, n)
        return accel_max * np.sign(x) * np.abs(x) ** self.ray_power


# The best real-time option measured (docs/planners.md): the cost-to-go at the rays'
# ends, with a shorter lookahead.  `scancell compare` reports it; plan_optimal refines
# its plan as one of the optimum's starts.
VALUE_PARAMS = RayShootingParams(terminal_value=True, lookahead=15)


@dataclass
class RayStep:
    """One Ray Shooting decision: the state at location k+1 and how it is reached."""

    accel: float  # acceleration held over the step (0 for a pause)
    theta_next: float
    omega_next: float
    paused: bool
    best_ray: int
    ray_costs: np.ndarray


def ray_costs_numpy(values, d_theta, theta, omega, rays, k, h, dt, omega_max, weights, c_big, growing):
    """evalpath for every ray at once (reference implementation); also returns the
    rays' angles (n_r, h) for plotting."""
    acc = saturated_rays(omega, rays, h, dt, omega_max)
    th, om = rollout(theta, omega, acc, dt)
    om_before = np.concatenate([np.full((len(rays), 1), float(omega)), om[:, :-1]], axis=1)
    j = np.arange(k + 1, k + 1 + h)[None, :]
    f = map_values(values, d_theta, th, j)
    ok = f > 0.0
    cost = weights.k_a * acc**2 + weights.k_w * om_before**2 + (1.0 - f)
    alive = np.cumprod(ok, axis=1).astype(bool)
    survived = alive.sum(axis=1)
    total = np.where(alive, cost, 0.0).sum(axis=1)
    failed = survived < h
    penalty = c_big * (h - survived) if growing else np.full(len(rays), c_big)
    return total + np.where(failed, penalty, 0.0), th


if numba is not None:

    @numba.njit(cache=True)
    def _ray_costs_numba(values, d_theta, theta, omega, rays, k, h, dt, omega_max, k_a, k_w, c_big, growing, out,
                         V, v_d_theta, v_d_omega, v_q_min):
        use_v = V.shape[0] > 1
        for i in range(rays.shape[0]):
            th = theta
            om = omega
            c = 0.0
            for s in range(h):
                om_next = min(max(om + rays[i] * dt, -omega_max), omega_max)
                a = (om_next - om) / dt
                smooth_cost = k_a * a * a + k_w * om * om
                th_prev, om_prev = th, om
                th, om = _step_nb(th, om, a, dt)
                f = map_value(values, d_theta, th, k + 1 + s)
                if f <= 0.0:  # hit black (the rule of inrange)
                    if not use_v:
                        c += c_big * (h - s) if growing else c_big
                    elif s == 0:  # its first step is on black: not a move
                        c += NOT_A_MOVE
                    else:  # the rest of the map priced by V from the last state off black
                        c += interp_v(V[k + s], th_prev, om_prev, v_d_theta, v_d_omega, v_q_min)
                    break
                c += smooth_cost + 1.0 - f
                if use_v and s == h - 1:
                    c += interp_v(V[k + h], th, om, v_d_theta, v_d_omega, v_q_min)
            out[i] = c


def fallback_angle(cmap, theta: float, j: int) -> float:
    """Algorithm 1: the nearest allowed angle to theta at location j, trying
    phi = 0, d, 2d, ... 180 deg on both sides (theta + phi first)."""
    n_half = cmap.n_angles // 2 + 1
    phi = np.arange(n_half) * cmap.d_theta
    cand = np.stack([theta + phi, theta - phi], axis=1).ravel()
    ok = np.flatnonzero(cmap.inrange(cand, j))
    if ok.size == 0:
        raise ValueError(f"every table angle is black at location {j}: Algorithm 1 finds no allowed angle")
    return float(cand[ok[0]])


class RayShootingStepper:
    """Online Ray Shooting: call ``step(k, theta, omega)`` once per dt with the table
    state measured at location k; it returns the state to reach at location k+1
    (``RayStep``): command ``accel`` for dt, or, if ``paused``, stop the scan, turn
    the table to ``theta_next`` and resume at rest.  The stepper holds no state that
    changes: the caller records the pauses (``RayStep.paused``), so a Drake system can
    keep them in its Context.
    """

    def __init__(self, cmap, limits: TableLimits | None = None, weights: CostWeights | None = None,
                 params: RayShootingParams | None = None):
        self.cmap = cmap
        self.limits = limits or TableLimits()
        self.weights = weights or CostWeights()
        self.params = params or RayShootingParams()
        self.rays = self.params.rays(self.limits.accel_max)
        self._values = np.ascontiguousarray(cmap.values)
        self._numba = numba is not None and self.params.use_numba
        require_passable(cmap)
        self._V, self._v_lat = np.zeros((1, 1, 1), dtype=np.float32), (1.0, 1.0, 0)
        if self.params.terminal_value:
            tables = cost_to_go(cmap, self.limits, self.weights, speed_steps=self.params.value_speed_steps)
            self._V = np.minimum(tables.V, np.float32(1e7))  # no-path nodes: large and finite
            lat = tables.lattice
            self._v_lat = (lat.d_theta, lat.d_omega, lat.q_min)
            self._pauses = PauseLandings(tables, self.weights)

    def ray_costs(self, k: int, theta: float, omega: float, with_angles: bool = False):
        """evalpath of every ray from location k over locations k+1..min(k+p, n-1)."""
        h = min(self.params.lookahead, self.cmap.n_locations - 1 - k)
        p, w, lim = self.params, self.weights, self.limits
        if self._numba and not with_angles:
            costs = np.empty(len(self.rays))  # per call: no scratch shared between callers
            _ray_costs_numba(self._values, self.cmap.d_theta, theta, omega, self.rays, k, h, self.cmap.dt,
                             lim.omega_max, w.k_a, w.k_w, p.c_big, p.growing_penalty, costs, self._V, *self._v_lat)
            return costs
        costs, angles = ray_costs_numpy(self._values, self.cmap.d_theta, theta, omega, self.rays, k, h,
                                        self.cmap.dt, lim.omega_max, w, p.c_big, p.growing_penalty)
        if self._V.shape[0] > 1:
            acc = saturated_rays(omega, self.rays, h, self.cmap.dt, lim.omega_max)
            _, om = rollout(theta, omega, acc, self.cmap.dt)
            th_all = np.concatenate([np.full((len(self.rays), 1), theta), angles], axis=1)
            om_all = np.concatenate([np.full((len(self.rays), 1), omega), om], axis=1)
            ok = self.cmap.inrange(angles, np.arange(k + 1, k + 1 + h)[None, :])
            for i in range(len(self.rays)):
                s = int(np.argmin(ok[i])) if not ok[i].all() else h  # states alive: 0..s
                if s < h:  # the numpy form charged the growing penalty: take it back
                    costs[i] -= p.c_big * (h - s) if p.growing_penalty else p.c_big
                costs[i] += NOT_A_MOVE if s == 0 else interp_v(self._V[k + s], th_all[i, s], om_all[i, s],
                                                              *self._v_lat)
        return (costs, angles) if with_angles else costs

    def step(self, k: int, theta: float, omega: float) -> RayStep:
        if not (0 <= k < self.cmap.n_locations - 1):
            raise ValueError(f"step index k={k} outside 0..{self.cmap.n_locations - 2}")
        if not (np.isfinite(theta) and np.isfinite(omega)):
            raise ValueError(f"measured table state must be finite, got theta={theta!r}, omega={omega!r}")
        theta, omega = float(theta), float(omega)
        costs = self.ray_costs(k, theta, omega)
        best = int(np.argmin(costs))
        om_max, dt = self.limits.omega_max, self.cmap.dt
        a = (min(max(omega + self.rays[best] * dt, -om_max), om_max) - omega) / dt  # saturated, as scored
        th_new, om_new = step(theta, omega, a, dt)
        if self.params.terminal_value:  # pause where V says that is cheaper than the best ray
            p_cost, target = self._pauses.option(k, theta, omega)
            if p_cost < costs[best]:
                return RayStep(0.0, target, 0.0, True, best, costs)
        if bool(self.cmap.inrange(th_new, k + 1)):
            return RayStep(a, th_new, om_new, False, best, costs)
        return RayStep(0.0, fallback_angle(self.cmap, theta, k + 1), 0.0, True, best, costs)


def plan_ray_shooting(cmap, theta0: float = 0.0, omega0: float = 0.0, limits: TableLimits | None = None,
                      weights: CostWeights | None = None, params: RayShootingParams | None = None,
                      record_rays=()) -> TableTrajectory:
    """Ray Shooting over the whole map from (theta0, omega0).  ``record_rays``: steps
    whose rays (angles and costs) are kept in ``info['rays']`` for plotting."""
    limits = limits or TableLimits()
    theta0, omega0 = float(theta0), float(omega0)
    check_start(cmap, theta0, omega0, limits)
    t0 = time.perf_counter()
    stepper = RayShootingStepper(cmap, limits, weights, params)
    n = cmap.n_locations
    accel = np.zeros(n - 1)
    thetas, omegas = np.empty(n), np.empty(n)
    thetas[0], omegas[0] = theta0, omega0
    pause_thetas = {}
    record = set(record_rays)
    rays = {}
    th, om = theta0, omega0
    for k in range(n - 1):
        if k in record:
            c, ang = stepper.ray_costs(k, th, om, with_angles=True)
            rays[k] = dict(theta0=th, angles=ang, costs=c.copy())
        s = stepper.step(k, th, om)
        accel[k] = s.accel
        if s.paused:
            pause_thetas[k] = s.theta_next
        th, om = s.theta_next, s.omega_next
        thetas[k + 1], omegas[k + 1] = th, om
    elapsed = time.perf_counter() - t0
    # The states exactly as stepped (Eq. 3-4 via ``step``), not re-integrated.
    traj = TableTrajectory(theta=thetas, omega=omegas, accel=accel, dt=cmap.dt, pauses=tuple(sorted(pause_thetas)),
                           planner="ray_shooting")
    traj.info.update(time=elapsed, rays=rays, ray_accels=stepper.rays)
    return traj

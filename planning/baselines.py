"""The naive planners the paper compares against.

- ``plan_local_maxima``: follow the brightest cell of each column (ties: the one
  nearest the previous angle), with the speeds and accelerations that takes.  It
  breaks the table limits and Eq. 4 by nature; ``info['limit_excess']`` says by
  how much (max |omega|/omega_max, max |a|/a_max) and ``info['eq4_error']`` the
  largest angle residual of Eq. 4 (rad).
- ``plan_still`` (Algorithm 1 alone): keep the table still (braking at a_max first
  if it starts moving) and, when the next location is black at the current angle,
  pause and turn to the nearest allowed angle.
"""

from __future__ import annotations

import time

import numpy as np

from scancell.planning.ray_shooting import fallback_angle
from scancell.planning.table_trajectory import TableLimits, TableTrajectory, check_start, step


def plan_local_maxima(cmap, theta0: float = 0.0, omega0: float = 0.0, limits: TableLimits | None = None,
                      **_) -> TableTrajectory:
    limits = limits or TableLimits()
    check_start(cmap, float(theta0), float(omega0), limits)
    t0 = time.perf_counter()
    n, dt = cmap.n_locations, cmap.dt
    theta = np.empty(n)
    theta[0] = theta0
    col_max = cmap.values.max(axis=0)
    for j in range(1, n):
        best = np.flatnonzero(cmap.values[:, j] >= col_max[j] - 1e-12) * cmap.d_theta
        delta = (best - theta[j - 1] + np.pi) % (2 * np.pi) - np.pi  # nearest equivalent, unwrapped
        theta[j] = theta[j - 1] + delta[np.argmin(np.abs(delta))]
    # The speeds it takes to follow those angles (central differences) and the
    # accelerations between them: Eq. 3 holds, Eq. 4 cannot (no constant-acceleration
    # motion jumps between column maxima) -- the exception by nature, reported.
    omega = np.empty(n)
    omega[0] = omega0
    omega[1:-1] = (theta[2:] - theta[:-2]) / (2 * dt)
    omega[-1] = (theta[-1] - theta[-2]) / dt
    accel = np.diff(omega) / dt
    traj = TableTrajectory(theta=theta, omega=omega, accel=accel, dt=dt, planner="local_maxima")
    traj.info.update(time=time.perf_counter() - t0, limit_excess=traj.limit_excess(limits),
                     eq4_error=traj.motion_errors()[1])
    return traj


def plan_still(cmap, theta0: float = 0.0, omega0: float = 0.0, limits: TableLimits | None = None,
               **_) -> TableTrajectory:
    limits = limits or TableLimits()
    theta0, omega0 = float(theta0), float(omega0)
    check_start(cmap, theta0, omega0, limits)
    t0 = time.perf_counter()
    n, dt = cmap.n_locations, cmap.dt
    theta, omega, accel = np.empty(n), np.empty(n), np.zeros(n - 1)
    theta[0], omega[0] = theta0, omega0
    pauses = []
    for k in range(n - 1):
        a = float(np.clip(-omega[k] / dt, -limits.accel_max, limits.accel_max))  # brake to rest
        th, om = step(theta[k], omega[k], a, dt)
        if om != 0.0 and abs(om) < 1e-15:
            om = 0.0
        if bool(cmap.inrange(th, k + 1)):
            accel[k], theta[k + 1], omega[k + 1] = a, th, om
        else:
            pauses.append(k)
            theta[k + 1], omega[k + 1] = fallback_angle(cmap, theta[k], k + 1), 0.0
    traj = TableTrajectory(theta=theta, omega=omega, accel=accel, dt=dt, pauses=tuple(pauses), planner="still")
    traj.info.update(time=time.perf_counter() - t0)
    return traj

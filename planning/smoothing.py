"""Smoothing post-pass: removes small acceleration peaks (e.g. Ray Shooting's) without
entering black or breaking the limits.

Greedy on the largest jump |a[k+1] - a[k]|: diffuse the accelerations in a small
window around it.  The diffusion keeps the window's sum of accelerations and a
two-point correction keeps its first moment, so omega and theta *after* the window
are unchanged (Eq. 3-4 are linear in a): only the window's own angles move.  The
change is kept only if it stays within the limits, off black, and does not raise
the path cost; pauses and the steps around them are left alone.
"""

from __future__ import annotations

import numpy as np

from scancell.planning.cost import path_cost
from scancell.planning.table_trajectory import CostWeights, TableLimits, TableTrajectory


def _diffuse(seg: np.ndarray, passes: int, rate: float = 0.25) -> np.ndarray:
    out = seg.copy()
    for _ in range(passes):
        flux = np.diff(out)
        out[:-1] += rate * flux
        out[1:] -= rate * flux
    k = np.arange(len(seg))
    m1 = np.dot(k, out - seg)  # restore the first moment: theta after the window unchanged
    if len(seg) > 1:
        c = m1 / (len(seg) - 1)
        out[0] += c
        out[-1] -= c
    return out


def smooth(traj: TableTrajectory, cmap, limits: TableLimits | None = None, weights: CostWeights | None = None,
           half_windows=(3,), max_iter: int = 400, min_jump: float = 1e-6) -> TableTrajectory:
    """Greedy smoothing with each half window in turn (diffusion passes ~ window^2)."""
    for hw in half_windows:
        traj = _smooth_once(traj, cmap, limits or TableLimits(), weights or CostWeights(), int(hw),
                            max(4, hw * hw // 2), max_iter, min_jump)
    return traj


def _smooth_once(traj, cmap, limits, weights, half_window, passes, max_iter, min_jump):
    n_steps = traj.n - 1
    pause_thetas = {k: float(traj.theta[k + 1]) for k in traj.pauses}
    frozen = np.zeros(n_steps, dtype=bool)
    frozen[list(traj.pauses)] = True  # pause steps hold a = 0 by definition
    accel = traj.accel.copy()
    best = traj
    best_cost = path_cost(traj, cmap, weights).c_path
    failed = np.zeros(max(n_steps - 1, 0), dtype=bool)
    tol = 1e-9 * max(1.0, abs(best_cost))
    for _ in range(max_iter):
        jump = np.abs(np.diff(accel))
        jump[frozen[:-1] | frozen[1:] | failed] = 0.0
        if jump.size == 0 or jump.max() <= min_jump:
            break
        i = int(np.argmax(jump))
        frozen_idx = np.flatnonzero(frozen)
        left = frozen_idx[frozen_idx < i]
        right = frozen_idx[frozen_idx > i + 1]
        lo = max(0, i - half_window, left.max() + 1 if left.size else 0)  # one pause-free segment
        hi = min(n_steps, i + 2 + half_window, right.min() if right.size else n_steps)
        trial = accel.copy()
        trial[lo:hi] = _diffuse(accel[lo:hi], passes)
        cand = TableTrajectory.integrate(traj.theta[0], traj.omega[0], trial, traj.dt, pause_thetas,
                                         planner=traj.planner if traj.planner.endswith("+smoothed")
                                         else traj.planner + "+smoothed")
        om_x, a_x = cand.limit_excess(limits)
        c = path_cost(cand, cmap, weights)
        new_jump = np.abs(np.diff(trial[max(lo - 1, 0):min(hi + 1, n_steps)])).max()
        if (om_x <= 1 + 1e-12 and a_x <= 1 + 1e-12 and c.n_black == 0 and c.c_path <= best_cost + tol
                and new_jump < jump[i]):
            accel, best, best_cost = trial, cand, c.c_path
        else:
            failed[i] = True
    best.info = dict(traj.info, smoothed_from=traj.info.get("smoothed_from", traj.planner))
    return best

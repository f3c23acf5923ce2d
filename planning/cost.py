"""The one path scorer (Eq. 5-7) every planner and every comparison uses.

C_acc  = sum over steps k = 0..n-2 of  k_a*a_k^2 + k_w*omega_k^2          (Eq. 5)
C_gray = sum over locations j = 0..n-1 of  1 - f_R(theta_j, j)              (Eq. 6)
C_path = C_acc + C_gray (+ pause_cost per pause)                          (Eq. 7)

Locations are 0-based: location 0 is scanned at the start angle, so its grey term
is the same for every plan from that start.  f_R is the map's interpolated lookup
at the continuous angle; a location on black adds 1 (and is reported).  A pause
step holds no acceleration (accel = 0 there, so it still pays k_w*omega^2 of the
speed it stops from) and costs ``pause_cost``: c_pause plus c_turn per radian the
table turns (theta[k+1] - theta[k]).  Every planner that pauses (Ray Shooting's
Algorithm 1, the optimum's pause edges, the policy) is priced by these two functions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scancell.planning.table_trajectory import CostWeights


@dataclass(frozen=True)
class PathCost:
    c_acc: float
    c_gray: float
    c_pause: float
    n_black: int  # locations whose angle is on a black cell (0 for a valid plan)
    min_value: float  # smallest f_R along the path

    @property
    def c_path(self) -> float:
        return self.c_acc + self.c_gray + self.c_pause


def step_costs(accel, omega, weights: CostWeights):
    """Per-step smoothness term k_a*a^2 + k_w*omega^2 (omega at the step's start)."""
    return weights.k_a * np.square(accel) + weights.k_w * np.square(omega)


def pause_cost(turn, weights: CostWeights):
    """What a pause costs beyond its step's k_w*omega^2: c_pause + c_turn*|turn| (rad)."""
    return weights.c_pause + weights.c_turn * np.abs(turn)


def path_cost(traj, cmap, weights: CostWeights | None = None) -> PathCost:
    weights = weights or CostWeights()
    if traj.n != cmap.n_locations:
        raise ValueError(f"trajectory has {traj.n} samples, the map {cmap.n_locations} locations")
    j = np.arange(traj.n)
    f = cmap.lookup(traj.theta, j)
    c_acc = float(np.sum(step_costs(traj.accel, traj.omega[:-1], weights)))
    return PathCost(
        c_acc=c_acc,
        c_gray=float(np.sum(1.0 - f)),
        c_pause=float(np.sum(pause_cost(np.diff(traj.theta)[list(traj.pauses)], weights))),
        n_black=int(np.count_nonzero(~cmap.inrange(traj.theta, j))),
        min_value=float(f.min()),
    )

"""A certified lower bound on the continuous planning problem (a cell relaxation).

The continuous problem: any (theta_j, omega_j, a_j) obeying Eq. 3-4, the limits,
in range at every location, pauses allowed, scored by ``path_cost``.  Cover the
state space by cells (angle bins of width h_theta, wrapping; speed bins of width
h_omega over [-omega_max, omega_max]) and give every cell-to-cell transition the
*smallest* cost any continuous step between points of those cells can have:

- k_a * a^2 with a = (omega' - omega)/dt over the two speed bins (0 if they touch);
- k_w * omega^2 over the source speed bin;
- the grey cost 1 - f over the target angle bin: f is at most the largest value of
  the map's interpolant on the bin (its ends and the cell centres inside it);
- the angle bins reachable: theta' - theta = (omega + omega') * dt / 2 (Eq. 3-4
  combined) over the two speed bins, widened by the angle bins' widths;
- a target bin none of whose points is in range (nearest cell black) is forbidden;
  a pause costs ``cost.pause_cost`` with the smallest turn between the bins.

Every continuous plan maps to a path through the cells whose relaxed cost is <= its
cost, so the relaxed DP's optimum is <= the continuous optimum: a lower bound.  It
is loose by construction where the bins are coarse (an acceleration is only known
to within 2*h_omega/dt per step), so it measures the remaining gap from below
rather than closing it; finer bins tighten it at a cost in time (docs/planners.md).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from scancell.planning.table_trajectory import CostWeights, TableLimits


def _grey_bounds(cmap, n_bins: int) -> np.ndarray:
    """(n_locations, n_bins) lower bound of 1 - f over each angle bin, inf where no
    point of the bin is in range."""
    A = cmap.n_angles
    d = cmap.d_theta
    h = math.tau / n_bins
    v = cmap.values  # (A, L)
    lo = np.arange(n_bins) * h
    hi = lo + h
    # interpolant at the bin ends (raw values: >= the map's f, which is 0 off range)
    def interp(theta):
        u = theta / d
        i0 = np.floor(u).astype(np.int64)
        w = (u - i0)[:, None]
        return (1 - w) * v[i0 % A] + w * v[(i0 + 1) % A]

    fmax = np.maximum(interp(lo), interp(hi))
    c_first = np.ceil(lo / d - 1e-12).astype(np.int64)
    c_last = np.floor(hi / d + 1e-12).astype(np.int64)
    free = np.zeros((n_bins, v.shape[1]), dtype=bool)
    # cells whose nearest-angle interval [(c - 1/2) d, (c + 1/2) d] meets the bin
    n_first = np.floor(lo / d + 0.5).astype(np.int64)
    n_last = np.floor(hi / d + 0.5).astype(np.int64)
    span = int((c_last - c_first).max()) + 1
    nspan = int((n_last - n_first).max()) + 1
    for s in range(span):
        c = c_first + s
        inside = c <= c_last
        fmax = np.where(inside[:, None], np.maximum(fmax, v[c % A]), fmax)
    for s in range(nspan):
        c = n_first + s
        inside = c <= n_last
        free |= inside[:, None] & (v[c % A] > 0.0)
    return np.where(free, 1.0 - np.minimum(fmax, 1.0), np.inf).T.copy()


@numba.njit(cache=True)
def _relaxed_dp(grey, D, lo_w, hi_w, dt, h, k_a, k_w, a_max, c_pause, c_turn):
    """Min-plus DP over (angle bin, speed bin); D (S, N) holds layer 0 on entry and
    the last layer on exit.  Pauses land in the speed bin(s) holding 0."""
    L, N = grey.shape
    S = D.shape[0]
    B = np.empty((S, N))
    E = np.empty(N)
    for t in range(L - 1):
        B[:, :] = np.inf
        for b in range(S):
            row = D[b]
            live = False
            for i in range(N):
                if row[i] < np.inf:
                    live = True
                    break
            if not live:
                continue
            wmin = 0.0 if lo_w[b] <= 0.0 <= hi_w[b] else min(lo_w[b] ** 2, hi_w[b] ** 2)
            for b2 in range(S):
                gap = max(0.0, lo_w[b2] - hi_w[b], lo_w[b] - hi_w[b2])
                if gap > a_max * dt * (1 + 1e-12):
                    continue
                c = k_a * (gap / dt) ** 2 + k_w * wmin
                d_lo = (lo_w[b] + lo_w[b2]) * dt / 2.0
                d_hi = (hi_w[b] + hi_w[b2]) * dt / 2.0
                o_lo = int(math.ceil(d_lo / h - 1e-9)) - 1
                o_hi = int(math.floor(d_hi / h + 1e-9)) + 1
                dst = B[b2]
                for i2 in range(N):
                    best = np.inf
                    for o in range(o_lo, o_hi + 1):
                        x = row[(i2 - o) % N]
                        if x < best:
                            best = x
                    if best + c < dst[i2]:
                        dst[i2] = best + c
        if c_pause < np.inf:
            # pause: from any cell, k_w*omega^2 lower bound + c_pause + c_turn * the gap
            # between angle bins; lands at rest
            E[:] = np.inf
            for b in range(S):
                wmin = 0.0 if lo_w[b] <= 0.0 <= hi_w[b] else min(lo_w[b] ** 2, hi_w[b] ** 2)
                for i in range(N):
                    v = D[b, i] + k_w * wmin + c_pause
                    if v < E[i]:
                        E[i] = v
            if c_turn <= 0.0:  # a free turn reaches every angle
                e = E.min()
                E[:] = e
            else:
                for lap in range(2):
                    for i in range(N):
                        p = i - 1 if i > 0 else N - 1
                        if E[p] + c_turn * h < E[i]:
                            E[i] = E[p] + c_turn * h
                    for i in range(N - 1, -1, -1):
                        p = i + 1 if i < N - 1 else 0
                        if E[p] + c_turn * h < E[i]:
                            E[i] = E[p] + c_turn * h
            for b in range(S):
                if lo_w[b] <= 0.0 <= hi_w[b]:
                    for i in range(N):
                        if E[i] < B[b, i]:
                            B[b, i] = E[i]
        for b in range(S):
            for i in range(N):
                B[b, i] += grey[t + 1, i]
        D[:, :] = B


def continuous_lower_bound(cmap, theta0: float, omega0: float, limits: TableLimits | None = None,
                           weights: CostWeights | None = None, angle_bins: int | None = None,
                           speed_bins: int = 60) -> float:
    """A lower bound on the cost of every continuous plan from (theta0, omega0)
    (module docstring).  Default angle bins: two per map cell."""
    limits = limits or TableLimits()
    weights = weights or CostWeights()
    N = int(angle_bins or 2 * cmap.n_angles)
    S = int(speed_bins)
    if N < 2 or S < 1:
        raise ValueError(f"angle_bins must be >= 2 and speed_bins >= 1, got {N}, {S}")
    h = math.tau / N
    edges = np.linspace(-limits.omega_max, limits.omega_max, S + 1)
    lo_w, hi_w = edges[:-1].copy(), edges[1:].copy()
    grey = _grey_bounds(cmap, N)
    grey[0, :] = np.inf
    i0 = int(math.floor((theta0 % math.tau) / h)) % N
    f0 = float(cmap.lookup(theta0, 0))
    D = np.full((S, N), np.inf)
    b0 = np.flatnonzero((lo_w <= omega0) & (omega0 <= hi_w))
    D[b0, i0] = 1.0 - f0
    _relaxed_dp(grey, D, lo_w, hi_w, float(cmap.dt), h, weights.k_a, weights.k_w, limits.accel_max,
                weights.c_pause, weights.c_turn)
    return float(D.min())

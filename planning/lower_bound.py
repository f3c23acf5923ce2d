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
cost (assign each sample to a cell holding it; each step's relaxed cost is a minimum
over a set that contains the real step), so the relaxed DP's optimum is <= the
continuous optimum: a lower bound.

Where it is loose (measured, docs/planners.md): a cell forgets where in it the
state is, so each step may *slip* by up to one angle bin beyond the motion (free
motion at h_theta/dt) and change the speed by up to two bins at no acceleration
cost (free acceleration up to 2*h_omega/dt).  With angle bins of two map cells'
width (the first version: 0.5-1 deg) the slip let the relaxed path follow bright
ridges at 5-10 deg/s for free; the defaults now tie the angle bins to the speed
bins, h_theta = h_omega*dt (0.05 deg at dt 0.1 s with 120 speed bins of 0.5 deg/s),
so the slip (0.5 deg/s) is no more than a speed bin.  What remains is mostly the
free acceleration (10 deg/s^2 per step at 120 bins, about the size of the optimum's
own accelerations): the gap closes roughly in proportion to h_omega (60 -> 90 ->
120 bins: 14 % -> 12 % -> 10 % on a 360 x 480 map) at a cost growing like
h_omega^-3, so a 1 % bound this way is out of reach at scan sizes.

Solver: numba, the target speed rows of a layer in parallel; the angle windows are
sliding minima of each source row, shared by its targets.  float32 by default: the
step costs are rounded *down* to float32, and the float32 sums' rounding (each of
the <= n additions on the optimal relaxed path is within 2^-24 of a partial sum no
larger than the total) is taken off the result, so it stays a bound (1.6x faster
than float64, tested to agree within that allowance).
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


def _angle_windows(lo_w, hi_w, dt, h, a_max):
    """Per pair of speed bins (b, b2): allowed (gap within a_max*dt), the step cost's
    acceleration part, and the target angle offsets [o_lo, o_hi] (in bins) that
    theta' - theta = (omega + omega')*dt/2 can reach from a point of a bin to a point
    of another, taken conservatively (a bin boundary belongs to both bins)."""
    gap = np.maximum(0.0, np.maximum(lo_w[None, :] - hi_w[:, None], lo_w[:, None] - hi_w[None, :]))
    allowed = gap <= a_max * dt * (1 + 1e-12)
    d_lo = (lo_w[:, None] + lo_w[None, :]) * dt / 2.0
    d_hi = (hi_w[:, None] + hi_w[None, :]) * dt / 2.0
    o_lo = np.floor(d_lo / h - 1e-9).astype(np.int64)
    o_hi = np.floor(d_hi / h + 1e-9).astype(np.int64) + 1
    return allowed, gap, o_lo, o_hi


@numba.njit(cache=True, parallel=True)
def _relaxed_dp(grey, D, lo_w, hi_w, allowed, step_cost, o_lo, o_hi, w_min, w_max, k_w, c_pause, turn_bin):
    """Min-plus DP over (speed bin, angle bin); D (S, N) holds layer 0 on entry and the
    last layer on exit.  Per layer: for each live source row, its sliding minima over
    every window width in [w_min, w_max] (the doubled row: no modulo); then each
    target row (numba prange) takes, per source row it can come from, the window
    minimum at its offset plus the step's cost.  Pauses land in the speed bin(s)
    holding 0."""
    L, N = grey.shape
    S = D.shape[0]
    nw = w_max - w_min + 1
    SM = np.empty((S, nw, N), dtype=D.dtype)
    B = np.empty((S, N), dtype=D.dtype)
    E = np.empty(N, dtype=D.dtype)
    live = np.zeros(S, dtype=np.bool_)
    wmin2 = np.empty(S)
    for b in range(S):
        wmin2[b] = 0.0 if lo_w[b] <= 0.0 <= hi_w[b] else min(lo_w[b] ** 2, hi_w[b] ** 2)
    for t in range(L - 1):
        for b in range(S):
            live[b] = False
            for i in range(N):
                if D[b, i] < np.inf:
                    live[b] = True
                    break
        for b in numba.prange(S):
            if not live[b]:
                continue
            row = D[b]
            for j in range(N):  # width w_min: the plain minimum over the window
                m = row[j]
                for o in range(1, w_min):
                    jj = j + o
                    v = row[jj - N] if jj >= N else row[jj]
                    m = v if v < m else m
                SM[b, 0, j] = m
            for wi in range(1, nw):
                o = w_min + wi - 1
                for j in range(N):
                    jj = j + o
                    while jj >= N:
                        jj -= N
                    v = row[jj]
                    p = SM[b, wi - 1, j]
                    SM[b, wi, j] = v if v < p else p
        for b2 in numba.prange(S):
            dst = B[b2]
            dst[:] = np.inf
            for b in range(S):
                if not live[b] or not allowed[b, b2]:
                    continue
                c = step_cost[b, b2]
                w = o_hi[b, b2] - o_lo[b, b2] + 1
                src = SM[b, w - w_min]
                s0 = (-o_hi[b, b2]) % N  # target i2 reads the window starting at source i2 - o_hi
                for i2 in range(N - s0):
                    v = src[i2 + s0] + c
                    dst[i2] = v if v < dst[i2] else dst[i2]
                for i2 in range(N - s0, N):
                    v = src[i2 + s0 - N] + c
                    dst[i2] = v if v < dst[i2] else dst[i2]
        if c_pause < np.inf:
            # pause: from any cell, the k_w*omega^2 bound + c_pause + c_turn * the gap
            # between angle bins; lands at rest
            E[:] = np.inf
            for b in range(S):
                if not live[b]:
                    continue
                for i in range(N):
                    v = D[b, i] + k_w * wmin2[b] + c_pause
                    if v < E[i]:
                        E[i] = v
            if turn_bin <= 0.0:  # a free turn reaches every angle
                e = E.min()
                E[:] = e
            else:
                for lap in range(2):
                    for i in range(N):
                        p = i - 1 if i > 0 else N - 1
                        if E[p] + turn_bin < E[i]:
                            E[i] = E[p] + turn_bin
                    for i in range(N - 1, -1, -1):
                        p = i + 1 if i < N - 1 else 0
                        if E[p] + turn_bin < E[i]:
                            E[i] = E[p] + turn_bin
            for b in range(S):
                if lo_w[b] <= 0.0 <= hi_w[b]:
                    for i in range(N):
                        if E[i] < B[b, i]:
                            B[b, i] = E[i]
        g = grey[t + 1]
        for b in numba.prange(S):
            for i in range(N):
                D[b, i] = B[b, i] + g[i]


def continuous_lower_bound(cmap, theta0: float, omega0: float, limits: TableLimits | None = None,
                           weights: CostWeights | None = None, angle_bins: int | None = None,
                           speed_bins: int = 120, single: bool = True) -> float:
    """A lower bound on the cost of every continuous plan from (theta0, omega0)
    (module docstring).  Default angle bins: width h_omega*dt (h_omega = the speed
    bins' width), at least two per map cell."""
    limits = limits or TableLimits()
    weights = weights or CostWeights()
    S = int(speed_bins)
    if S < 1:
        raise ValueError(f"speed_bins must be >= 1, got {S}")
    h_w = 2.0 * limits.omega_max / S
    N = int(angle_bins or max(2 * cmap.n_angles, math.ceil(math.tau / (h_w * cmap.dt) - 1e-9)))
    if N < 2:
        raise ValueError(f"angle_bins must be >= 2, got {N}")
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
    allowed, gap, o_lo, o_hi = _angle_windows(lo_w, hi_w, float(cmap.dt), h, limits.accel_max)
    widths = (o_hi - o_lo + 1)[allowed]
    wmin2 = np.where((lo_w <= 0.0) & (0.0 <= hi_w), 0.0, np.minimum(lo_w ** 2, hi_w ** 2))
    step_cost = weights.k_a * (gap / cmap.dt) ** 2 + weights.k_w * wmin2[:, None]
    dtype = np.float32 if single else np.float64
    if single:  # costs rounded down to float32, so no step is priced above its bound
        step_cost = _round_down32(step_cost)
        grey = _round_down32(grey)
    D = D.astype(dtype)
    _relaxed_dp(grey, D, lo_w, hi_w, allowed, step_cost, o_lo, o_hi, int(widths.min()), int(widths.max()),
                weights.k_w, weights.c_pause, weights.c_turn * h)
    value = float(D.min())
    if single:
        # float32 sums: each of the <= n_locations additions along the relaxed optimum
        # rounds by <= 2^-24 of a partial sum <= the total; take that off (min is exact)
        value -= 2.0 * cmap.n_locations * 2.0 ** -24 * abs(value)
    return value


def _round_down32(x):
    """x as float32, each entry rounded toward -inf (inf stays inf)."""
    y = x.astype(np.float32)
    over = np.isfinite(x) & (y.astype(np.float64) > x)
    y[over] = np.nextafter(y[over], np.float32(-np.inf))
    return y

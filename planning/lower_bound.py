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

``corridor_lower_bound`` (``plan_lower_bound`` with a plan as incumbent: what the
comparison reports) tightens it where it matters: a branch-and-bound over corridors
(cells whose forward + backward relaxed values exceed the incumbent's cost are
dropped, the bins halved inside the rest, level by level: in angle and speed, or
in speed only when that is what fits the budget, or pruned at a target below the
incumbent's cost when nothing else fits, the bound then capped at that target; level 0's
angle bins are twice the speed bin's step motion, as the bound gains more from speed
bins) with the speed cost
minimized jointly over each pair of bins and a telescoping speed potential from the
incumbent, which removes the relaxation's first-order loss near it, its slope fading to 0
away from the incumbent's speed (docs/planners.md).
``plan_lower_bound`` then runs ``envelope_bound`` on the last level: a convex QP with
the grey term's convex envelope over the corridor's live angle intervals, exact on
the acceleration, certified by its Lagrangian dual (and its solution, refined, is
often a cheaper incumbent).

Solver: numba, the target speed rows of a layer in parallel; the angle windows are
sliding minima of each source row, shared by its targets.  float32 by default: the
step costs are rounded *down* to float32, and the float32 sums' rounding (each of
the <= n additions on the optimal relaxed path is within 2^-24 of a partial sum no
larger than the total) is taken off the result, so it stays a bound (1.6x faster
than float64, tested to agree within that allowance).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from scancell.limits import BOUND_SECONDS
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
            _turn_transform(E, turn_bin)  # a free turn (turn_bin 0) reaches every angle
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


# -- branch-and-bound over corridors -------------------------------------------------
#
# The cell relaxation above on a *restricted* cell set: per layer t and speed row b an
# arc of angle bins (start s[t, b], length n[t, b], wrapping; n = 0 a dead row).  A
# layer's cell values are one flat array, row b at off[b] .. off[b] + n[b].  The same
# steps, step costs, grey bounds and pauses as ``_relaxed_dp``, in float64.


@numba.njit(cache=True)
def _box_qp_min(x0, x1, y0, y1, A, C, p, q):
    """min of A*(y - x)^2 + C*x^2 + p*y + q*x over the box [x0, x1] x [y0, y1]
    (A > 0, C >= 0: convex), exactly: the stationary point if inside, else the
    best of the four edges' clipped 1-D minima."""
    best = np.inf
    if C > 0.0:
        xs = -(p + q) / (2.0 * C)
        ys = xs - p / (2.0 * A)
        if x0 <= xs <= x1 and y0 <= ys <= y1:
            return A * (ys - xs) ** 2 + C * xs * xs + p * ys + q * xs
    for x in (x0, x1):  # x fixed: y* = x - p/(2A)
        y = min(max(x - p / (2.0 * A), y0), y1)
        v = A * (y - x) ** 2 + C * x * x + p * y + q * x
        best = v if v < best else best
    for y in (y0, y1):  # y fixed: x* = (2Ay - q)/(2A + 2C)
        x = min(max((2.0 * A * y - q) / (2.0 * A + 2.0 * C), x0), x1)
        v = A * (y - x) ** 2 + C * x * x + p * y + q * x
        best = v if v < best else best
    return best


@numba.njit(cache=True, parallel=True)
def _relax_rows(src, src_off, src_s, src_n, dst, dst_off, dst_s, dst_n, N, allowed, lo, hi,
                lo_w, hi_w, A, C, mu_x, mu_y, c_x, c_y, low_x, low_y, limit, backward):
    """dst row b2, arc position k2 (angle i2) = min over source rows b (allowed[b, b2])
    and source angles i in [i2 - hi[b, b2], i2 - lo[b, b2]] of src + the step's cost.
    The step's cost: the least k_a a^2 + k_w omega^2 + mu_y*omega' - mu_x*omega
    over the two speed bins (``_box_qp_min``; omega the step's start speed, in the
    source row forward and the destination row ``backward``; Phi = mu*omega + c per
    row of the step's start (x) and end (y) layer).  A pair of rows is skipped when
    low_x (a lower bound of the cost-to-come on the start row) + the step's cost +
    low_y (of grey + cost-to-go on the end row) > limit: no path through it can be
    cheaper than the incumbent, so the values it would lower are pruned anyway.

    The windows: each source row is copied once into a buffer padded with inf (with
    its own cells where the arc is the full circle) and its pairwise minima taken,
    so a window of width <= 4 is one or two reads and the target positions whose
    window misses the source arc are not visited (the sliding-minimum form of the
    plain loop, which handles the rest: a window wider than 4, or an arc whose gap
    is narrower than a window)."""
    S = src_s.shape[0]
    pad = 3
    xo = np.empty(S + 1, dtype=np.int64)
    xo[0] = 0
    for b in range(S):
        xo[b + 1] = xo[b] + (src_n[b] + 2 * pad if src_n[b] > 0 else 0)
    X = np.empty(xo[S], dtype=src.dtype)
    M2 = np.empty(xo[S], dtype=src.dtype)
    for b in range(S):  # serial: one parallel region per call (each costs a wake-up on busy cores)
        n = src_n[b]
        if n == 0:
            continue
        o1, x0 = src_off[b], xo[b]
        for q in range(-pad, n + pad):
            if 0 <= q < n:
                v = src[o1 + q]
            elif n == N:
                v = src[o1 + (q % N)]
            else:
                v = np.inf
            X[x0 + pad + q] = v
        for i in range(x0, xo[b + 1] - 1):
            a, c = X[i], X[i + 1]
            M2[i] = a if a < c else c
        M2[xo[b + 1] - 1] = X[xo[b + 1] - 1]
    for b2 in numba.prange(S):
        n2 = dst_n[b2]
        if n2 == 0:
            continue
        o2 = dst_off[b2]
        for k2 in range(n2):
            dst[o2 + k2] = np.inf
        s2 = dst_s[b2]
        for b in range(S):
            n = src_n[b]
            if n == 0 or not allowed[b, b2]:
                continue
            o1 = src_off[b]
            if backward:
                c = _box_qp_min(lo_w[b2], hi_w[b2], lo_w[b], hi_w[b], A, C, mu_y[b], -mu_x[b2]) + c_y[b] - c_x[b2]
                if low_x[b2] + c + low_y[b] > limit:
                    continue
            else:
                c = _box_qp_min(lo_w[b], hi_w[b], lo_w[b2], hi_w[b2], A, C, mu_y[b2], -mu_x[b]) + c_y[b2] - c_x[b]
                if low_x[b] + c + low_y[b2] > limit:
                    continue
            c -= 1e-12 * (1.0 + abs(c))  # float rounding: stay below the exact minimum
            w = hi[b, b2] - lo[b, b2] + 1
            k = (s2 - hi[b, b2] - src_s[b]) % N  # arc position of the window's first source angle
            if w <= pad + 1 and (n == N or N - n >= w):
                x0 = xo[b] + pad
                if n == N:  # every window meets the arc: positions k .. N-1, then 0 ..
                    d0, ln, shift = k, N, 0
                else:  # windows meeting the arc start at positions -(w-1) .. n-1
                    d0, ln, shift = (k + w - 1) % N, n + w - 1, w - 1
                for part in range(2):
                    if part == 0:
                        a0, a1 = (0, min(n2, ln - d0)) if d0 < ln else (0, 0)
                        base = x0 + d0 - shift
                    else:
                        a0 = N - d0 if d0 > 0 else n2
                        a1 = min(n2, N - d0 + ln)
                        base = x0 + d0 - N - shift
                    if w == 1:
                        for k2 in range(a0, a1):
                            v = X[base + k2] + c
                            if v < dst[o2 + k2]:
                                dst[o2 + k2] = v
                    elif w == 2:
                        for k2 in range(a0, a1):
                            v = M2[base + k2] + c
                            if v < dst[o2 + k2]:
                                dst[o2 + k2] = v
                    else:
                        sh = w - 2  # width 3: M2[i], M2[i+1]; width 4: M2[i], M2[i+2]
                        for k2 in range(a0, a1):
                            m1, m2 = M2[base + k2], M2[base + k2 + sh]
                            v = (m1 if m1 < m2 else m2) + c
                            if v < dst[o2 + k2]:
                                dst[o2 + k2] = v
                continue
            for k2 in range(n2):
                m = np.inf
                kk = k
                for _ in range(w):
                    if kk < n:
                        v = src[o1 + kk]
                        if v < m:
                            m = v
                    kk += 1
                    if kk == N:
                        kk = 0
                v = m + c
                if v < dst[o2 + k2]:
                    dst[o2 + k2] = v
                k += 1
                if k == N:
                    k = 0


@numba.njit(cache=True)
def _turn_transform(E, turn_bin):
    """E[i] <- min over j of E[j] + turn_bin * (circular bin distance from i to j)."""
    N = E.shape[0]
    if turn_bin <= 0.0:
        e = E.min()
        E[:] = e
        return
    for lap in range(2):
        for i in range(N):
            p = i - 1 if i > 0 else N - 1
            if E[p] + turn_bin < E[i]:
                E[i] = E[p] + turn_bin
        for i in range(N - 1, -1, -1):
            p = i + 1 if i < N - 1 else 0
            if E[p] + turn_bin < E[i]:
                E[i] = E[p] + turn_bin


@numba.njit(cache=True)
def _pause_in(src, off, s, n, N, add, rows, E):
    """E[i] = min over rows b with rows[b] of src at angle i + add[b] (inf elsewhere)."""
    E[:] = np.inf
    for b in range(s.shape[0]):
        if not rows[b]:
            continue
        for k in range(n[b]):
            i = s[b] + k
            if i >= N:
                i -= N
            v = src[off[b] + k] + add[b]
            if v < E[i]:
                E[i] = v


@numba.njit(cache=True)
def _pause_out(dst, off, s, n, N, add, rows, E):
    """dst at angle i of rows b with rows[b] <- min(itself, E[i] + add[b])."""
    for b in range(s.shape[0]):
        if not rows[b]:
            continue
        for k in range(n[b]):
            i = s[b] + k
            if i >= N:
                i -= N
            v = E[i] + add[b]
            if v < dst[off[b] + k]:
                dst[off[b] + k] = v


@numba.njit(cache=True)
def _add_grey(val, off, s, n, N, g):
    for b in range(s.shape[0]):
        for k in range(n[b]):
            i = s[b] + k
            if i >= N:
                i -= N
            val[off[b] + k] += g[i]


@numba.njit(cache=True)
def _row_minima(val, off, n, out):
    for b in range(n.shape[0]):
        m = np.inf
        for k in range(n[b]):
            v = val[off[b] + k]
            m = v if v < m else m
        out[b] = m


@numba.njit(cache=True)
def _survivor_arcs(F, B, off, s, n, N, limit, out_s, out_n):
    """Per row, the shortest arc holding every cell with F + B <= limit (n = 0: none)."""
    for b in range(s.shape[0]):
        first, last, cnt, best_gap, gap_end = -1, -1, 0, 0, -1
        prev = -1
        for k in range(n[b]):
            if F[off[b] + k] + B[off[b] + k] <= limit:
                if first < 0:
                    first = k
                elif k - prev - 1 > best_gap:
                    best_gap, gap_end = k - prev - 1, k
                prev = k
                last = k
                cnt += 1
        if cnt == 0:
            out_s[b], out_n[b] = 0, 0
            continue
        if n[b] == N:  # a full circle: drop the largest gap (the wrap-around one included)
            wrap = first + (N - 1 - last)
            if wrap >= best_gap:
                out_s[b], out_n[b] = s[b] + first, last - first + 1
            else:
                out_s[b], out_n[b] = s[b] + gap_end, N - best_gap
        else:
            out_s[b], out_n[b] = s[b] + first, last - first + 1
        out_s[b] %= N


def _bin_quad_min(lo, hi, C, q):
    """min over omega in [lo, hi] (arrays) of C*omega^2 + q*omega (C >= 0)."""
    ends = np.minimum(C * lo ** 2 + q * lo, C * hi ** 2 + q * hi)
    if C > 0.0:
        w = np.clip(-q / (2.0 * C), lo, hi)
        ends = np.minimum(ends, C * w ** 2 + q * w)
    return ends


def _band_weight(lo_w, hi_w, speed, band, omega_max, grid_bins):
    """(L, S) weight of the potential's slope per location and speed bin: 1 at the
    incumbent's speed, falling linearly to 0 at ``band`` from it, taken at the centre of
    the ``grid_bins`` bin holding each bin (constant on every finer bin inside it, so the
    levels keep the same costs)."""
    h = 2.0 * omega_max / grid_bins
    k = np.clip(np.floor((0.5 * (lo_w + hi_w) + omega_max) / h), 0, grid_bins - 1)
    centre = -omega_max + (k + 0.5) * h
    return np.clip(1.0 - np.abs(centre[None, :] - np.asarray(speed, dtype=float)[:, None]) / band, 0.0, 1.0)


def _profile_potential(omega, dt, weights, motion=None):
    """mu_j from a speed profile (see ``speed_potential``)."""
    n = omega.size
    a = np.diff(omega) / dt
    motion = np.ones(n - 1, dtype=bool) if motion is None else motion
    arrive = np.full(n, np.nan)
    leave = np.full(n, np.nan)
    arrive[1:] = np.where(motion, -2.0 * weights.k_a * a / dt, np.nan)
    leave[:-1] = np.where(motion, 2.0 * weights.k_w * omega[:-1] - 2.0 * weights.k_a * a / dt, np.nan)
    both = np.vstack([arrive, leave])
    cnt = np.isfinite(both).sum(axis=0)
    mu = np.where(cnt > 0, np.nansum(both, axis=0) / np.maximum(cnt, 1), 0.0)
    mu[-1] = 0.0
    return mu


def speed_potential(traj, weights: CostWeights | None = None) -> np.ndarray:
    """mu_j of a plan, for the potential Phi_j(omega) = mu_j*omega that
    makes the relaxed step costs stationary along ``traj`` (docs/planners.md): mu_j
    is the derivative of k_a a^2 + k_w omega^2 by the speed at location j, from the
    step arriving there (-2 k_a a_{j-1}/dt) and the step leaving it (2 k_w omega_j -
    2 k_a a_j/dt), averaged (pause steps skipped); 0 at the last location.  Any mu
    gives a valid bound; this one makes it tight near ``traj``."""
    weights = weights or CostWeights()
    motion = np.ones(traj.n - 1, dtype=bool)
    motion[list(traj.pauses)] = False
    return _profile_potential(np.asarray(traj.omega, dtype=float), traj.dt, weights, motion)


@dataclass
class CorridorBound:
    """The branch-and-bound result: ``value`` = min(upper, the last level's bound), a
    certified lower bound on the continuous optimum; per level its speed bins, angle
    bins, bound, live cells and time."""

    value: float
    upper: float
    levels: list
    # the last level's cells and values (``keep_last``): what ``envelope_bound`` reads
    last: dict | None = None
    # a plan cheaper than the incumbent found on the way (``plan_lower_bound``), else None
    plan: object = None
    # what the bound cannot exceed: ``upper``, or the target the cells were pruned at
    cap: float = np.inf


# the speed potential's slope fades linearly to 0 at this fraction of omega_max from the
# incumbent's speed (``corridor_lower_bound``'s ``potential_band``; measured in docs/planners.md)
POTENTIAL_BAND = 0.25

# where a level that does not fit at the incumbent's cost may prune instead: these fractions of the
# way from the level's bound to it (``corridor_lower_bound``'s ``prune_targets``; measured in
# docs/planners.md)
PRUNE_TARGETS = (0.25, 0.5, 0.75)

# predicted time per cell of the next level / this level's, by how the next level splits the
# cells: in angle and speed, or in speed only (each target row then reads twice the source rows;
# 1.5-1.7x measured on the tuning maps)
LEVEL_CELL_GROWTH = {"both": 1.5, "speed": 2.0}
# a retry's predicted time per cell / that of the level that just reached its target (the same
# bins, more cells live at the higher target)
RETRY_CELL_GROWTH = 1.5


def corridor_lower_bound(cmap, theta0: float, omega0: float, upper: float, limits: TableLimits | None = None,
                         weights: CostWeights | None = None, speed_bins: int = 30, max_levels: int = 5,
                         max_cells: float = 6e7, time_budget: float = np.inf, potential=None, tol: float = 1e-9,
                         potential_from: int = 0, log=None, keep_last: bool = False,
                         on_level=None, floor: float = -np.inf, angle_bin_ratio: float = 2.0,
                         speed_only_fallback: bool = True, potential_speed=None,
                         potential_band: float = np.inf, prune_targets=()) -> CorridorBound:
    """A certified lower bound by branch-and-bound over corridors (docs/planners.md).

    ``upper`` is the cost of any plan (or any number: the result is a bound whatever
    it is; it prunes only when it is a real plan's cost).  ``potential``: mu_j per
    location (``speed_potential`` of the incumbent plan; None: 0), added to every
    step as mu_{j+1}*omega_{j+1} - mu_j*omega_j, which telescopes (the plan's cost is
    unchanged; the start's mu_0*omega_0 and the end's -mu*omega are added), so the
    relaxation of the shifted costs is still a bound, and tight where the shifted
    step costs are flat (near the incumbent).  Level 0 is the cell relaxation with
    ``speed_bins`` on every cell, the step's speed cost minimized jointly over the
    two speed bins (``_box_qp_min``); each level computes forward (cost-to-come F)
    and backward (cost-to-go B) relaxed values on its live cells, and a cell with
    F + B > upper holds no continuous plan cheaper than ``upper`` (F + B is a lower
    bound on every plan through it).  The next level halves the bins inside the live
    cells only (each child inside its parent).  Any plan cheaper than ``upper`` lies
    in the live cells of every level, so min(upper, the best level's relaxed
    optimum) is below the continuous optimum.  The last level's record says why the
    search ended (``stop``: "upper", "target", "levels", "cells" or "time").  Level 0's angle bins are
    ``angle_bin_ratio`` times the speed bin's motion in one step (h_theta = ratio *
    h_omega * dt, and at least two per map cell): the bound gains more from finer speed
    bins than from finer angle bins in the same time (docs/planners.md), so the angle
    bins start coarser (ratio 1 before).  Stops after ``max_levels`` levels, when the
    bound reaches ``upper``, or when the next level would hold more than ``max_cells``
    cells or its predicted time (this level's per cell, times ``LEVEL_CELL_GROWTH``)
    would overrun ``time_budget`` (s); with ``speed_only_fallback``, a level that does
    not fit split both ways is split in speed only (about half the cells) if that fits.
    ``prune_targets`` (fractions r in (0, 1)): when neither split fits at the limit, the
    level's survivors at the target T = bound + r * (limit - bound) are split instead, the
    highest T that fits (its record gets ``target``): every plan cheaper than T lies in
    them, so the bound becomes min(T, what follows), ``cap`` in the result (else the
    incumbent's cost): fewer cells for a bound that can no longer pass T; later levels
    prune at T (and may take a lower target).  ``keep_last``: the result's ``last`` holds
    the last level's bins, live arcs, backward values and survivors.  ``on_level``:
    called after each level but the last with that level's record (as ``last``); it may
    return the cost of a cheaper plan found meanwhile, which becomes the incumbent
    (later levels prune with it; the potential stays).  ``potential_speed`` (the
    incumbent's speed per location) and ``potential_band`` (rad/s): the slope mu_j is
    weighted, per speed bin, by 1 - |bin centre - potential_speed_j| / band (0 beyond),
    the centre taken on the potential's first level's bins so every level has the same
    costs: the incumbent's slopes are its own accelerations' and mislead the relaxation at
    speeds far from it.  A level with the potential
    whose bound is below the levels before it or below ``floor`` (what the same level
    reaches without the potential, e.g. the plain relaxation at its bins) is run again
    without it, and the potential is dropped from then on."""
    import time as _time

    limits = limits or TableLimits()
    weights = weights or CostWeights()
    t_start = _time.perf_counter()
    L, dt = cmap.n_locations, float(cmap.dt)
    S = int(speed_bins)
    if S < 1:
        raise ValueError(f"speed_bins must be >= 1, got {S}")
    mu_j = np.zeros(L) if potential is None else np.asarray(potential, dtype=float)
    if mu_j.shape != (L,) or not np.isfinite(mu_j).all():
        raise ValueError(f"potential must be {L} finite numbers (one slope per location), got shape {mu_j.shape}")
    if potential_speed is not None:
        potential_speed = np.asarray(potential_speed, dtype=float)
        if potential_speed.shape != (L,) or not np.isfinite(potential_speed).all():
            raise ValueError(f"potential_speed must be {L} finite speeds (the incumbent's, one per location), "
                             f"got shape {potential_speed.shape}")
    if not potential_band > 0:
        raise ValueError(f"potential_band must be a positive speed (rad/s) or inf, got {potential_band}")
    h_w0 = 2.0 * limits.omega_max / S
    if not (np.isfinite(angle_bin_ratio) and angle_bin_ratio > 0):
        raise ValueError(f"angle_bin_ratio must be a positive number, got {angle_bin_ratio}")
    N = int(max(2 * cmap.n_angles, math.ceil(math.tau / (angle_bin_ratio * h_w0 * dt) - 1e-9)))
    s_arc = np.zeros((L, S), dtype=np.int64)
    n_arc = np.full((L, S), N, dtype=np.int64)
    levels = []
    best = -np.inf
    f0 = float(cmap.lookup(theta0, 0))
    limit = upper + tol * max(1.0, abs(upper))
    cap = upper  # the bound is at most this: the incumbent's cost, or a target pruned at (below it)
    targets = sorted(float(r) for r in prune_targets)
    if not all(0.0 < r < 1.0 for r in targets):
        raise ValueError(f"prune_targets must be fractions strictly between 0 and 1, got {tuple(prune_targets)}")
    low_F = np.full((L, S), -np.inf)  # no pair skipped on level 0
    low_G = np.full((L, S), -np.inf)
    A, C = weights.k_a / dt ** 2, weights.k_w
    pauses = weights.c_pause < np.inf
    last = None
    use_pot, prev_pot, redo, level = True, False, False, 0
    branch, proven = None, -np.inf  # the level last pruned at a target; a bound a target proved

    def choose(surv_n, qs, predict):
        # (q, how, next level's arcs) for the first of the survivors qs whose split fits the cells
        # and the time left, splits tried both ways then in speed only; else why none does
        too_many = True
        for q in qs:
            for how in ("both", "speed") if speed_only_fallback else ("both",):
                n_next = np.repeat((2 if how == "both" else 1) * surv_n[q], 2, axis=1)
                too_many &= n_next.sum() > max_cells
                if (n_next.sum() <= max_cells
                        and _time.perf_counter() - t_start + predict(how, n_next.sum()) <= time_budget):
                    return q, how, n_next
        return "cells" if too_many else "time"
    while level < max_levels:
        t_level = _time.perf_counter()
        last = None  # freed before this level allocates its own
        if not redo:
            saved = (s_arc.copy(), n_arc.copy(), low_F, low_G, best)
        pot_on = use_pot and level >= potential_from
        h = math.tau / N
        edges = np.linspace(-limits.omega_max, limits.omega_max, S + 1)
        lo_w, hi_w = edges[:-1].copy(), edges[1:].copy()
        grey = _grey_bounds(cmap, N)
        allowed, gap, o_lo, o_hi = _angle_windows(lo_w, hi_w, dt, h, limits.accel_max)
        rest = (lo_w <= 0.0) & (0.0 <= hi_w)
        # Phi_t(omega) = mu[t, bin]*omega + cst[t, bin] (the kernels take per-bin slopes and offsets;
        # here one slope per location, faded per bin by a weight fixed on the potential's first
        # level's bins, so every level has the same costs and the levels nest)
        mu = np.repeat((mu_j if pot_on else 0.0 * mu_j)[:, None], S, axis=1)
        if pot_on and potential_speed is not None and np.isfinite(potential_band):
            mu = mu * _band_weight(lo_w, hi_w, potential_speed, potential_band, limits.omega_max,
                                   speed_bins * 2 ** potential_from)
        if pot_on != prev_pot and level > 0:  # other costs than the last level's: its minima do not bound these
            low_F = np.full((L, S), -np.inf)
            low_G = np.full((L, S), -np.inf)
        cst = np.zeros_like(mu)
        # a pause from location t: min over the bin of k_w omega^2 - Phi_t, + c_pause; it lands at rest (Phi_{t+1}(0))
        pause_add = _bin_quad_min(lo_w[None, :], hi_w[None, :], C, -mu) - cst + weights.c_pause
        pause_add -= 1e-12 * (1.0 + np.abs(pause_add))
        land_add = np.where(rest[None, :], cst, 0.0)
        end_add = _bin_quad_min(lo_w, hi_w, 0.0, -mu[-1]) - cst[-1]  # -Phi at the end
        all_rows = np.ones(S, dtype=bool)
        turn_bin = weights.c_turn * h
        # the start cell(s)
        i0 = int(math.floor((theta0 % math.tau) / h)) % N
        b0 = (lo_w <= omega0) & (omega0 <= hi_w)
        n_arc[0] = np.where(b0 & (((i0 - s_arc[0]) % N) < n_arc[0]), 1, 0)
        s_arc[0] = i0
        if not n_arc[0].any():
            break
        cells = n_arc.sum(axis=1)
        offs = np.zeros((L, S), dtype=np.int64)
        offs[:, 1:] = np.cumsum(n_arc, axis=1)[:, :-1]
        base = np.r_[0, np.cumsum(cells)]
        Bs = np.empty(int(base[-1]), dtype=np.float32)  # backward values, rounded down
        # backward: B_t = min over steps of cost + grey_{t+1} + B_{t+1}
        nxt = np.repeat(end_add, n_arc[L - 1])
        Bs[base[L - 1]:base[L]] = _round_down32(nxt)
        E = np.empty(N)
        aT, loT, hiT = allowed.T.copy(), (-o_hi).T.copy(), (-o_lo).T.copy()
        rm = np.empty(S)
        for t in range(L - 2, -1, -1):
            _add_grey(nxt, offs[t + 1], s_arc[t + 1], n_arc[t + 1], N, grey[t + 1])
            cur = np.empty(int(cells[t]))
            _row_minima(nxt, offs[t + 1], n_arc[t + 1], rm)  # this level's own: tighter than the last level's
            _relax_rows(nxt, offs[t + 1], s_arc[t + 1], n_arc[t + 1], cur, offs[t], s_arc[t], n_arc[t], N,
                        aT, loT, hiT, lo_w, hi_w, A, C, mu[t], mu[t + 1], cst[t], cst[t + 1], low_F[t],
                        np.maximum(low_G[t + 1], rm), limit, True)
            if pauses:
                _pause_in(nxt, offs[t + 1], s_arc[t + 1], n_arc[t + 1], N, land_add[t + 1], rest, E)
                _turn_transform(E, turn_bin)
                _pause_out(cur, offs[t], s_arc[t], n_arc[t], N, pause_add[t], all_rows, E)
            Bs[base[t]:base[t + 1]] = _round_down32(cur)
            nxt = cur
        # forward: F_{t+1} = min over steps of F_t + cost, + grey_{t+1}; survivors, at the pruning
        # limit and at each target between this level's bound (F + B at the start) and the limit
        F = np.repeat(1.0 - f0 + mu[0] * omega0 + cst[0], n_arc[0])
        B0 = Bs[base[0]:base[1]].astype(np.float64)
        pre = max(best, float((F + B0).min()) if F.size else np.inf)
        cuts = [pre + r * (limit - pre) for r in targets if pre < limit] + [limit]
        new_s = np.zeros((len(cuts), L, S), dtype=np.int64)
        new_n = np.zeros((len(cuts), L, S), dtype=np.int64)
        row_F = np.full((L, S), np.inf)  # this level's row minima: lower bounds for the next level's rows
        row_G = np.full((L, S), np.inf)
        row_G[0] = -np.inf
        for q, cut in enumerate(cuts):
            _survivor_arcs(F, B0, offs[0], s_arc[0], n_arc[0], N, cut, new_s[q, 0], new_n[q, 0])
        _row_minima(F, offs[0], n_arc[0], row_F[0])
        for t in range(L - 1):
            nF = np.empty(int(cells[t + 1]))
            G_raw = Bs[base[t + 1]:base[t + 2]].astype(np.float64)
            G = G_raw.copy()
            _add_grey(G, offs[t + 1], s_arc[t + 1], n_arc[t + 1], N, grey[t + 1])
            _row_minima(G, offs[t + 1], n_arc[t + 1], row_G[t + 1])
            # pairs of rows skipped by this level's own row minima (cost-to-come on the start row,
            # grey + cost-to-go on the end row): tighter than the last level's
            _relax_rows(F, offs[t], s_arc[t], n_arc[t], nF, offs[t + 1], s_arc[t + 1], n_arc[t + 1], N,
                        allowed, o_lo, o_hi, lo_w, hi_w, A, C, mu[t], mu[t + 1], cst[t], cst[t + 1],
                        np.maximum(low_F[t], row_F[t]), np.maximum(low_G[t + 1], row_G[t + 1]), limit, False)
            if pauses:
                _pause_in(F, offs[t], s_arc[t], n_arc[t], N, pause_add[t], all_rows, E)
                _turn_transform(E, turn_bin)
                _pause_out(nF, offs[t + 1], s_arc[t + 1], n_arc[t + 1], N, land_add[t + 1], rest, E)
            _add_grey(nF, offs[t + 1], s_arc[t + 1], n_arc[t + 1], N, grey[t + 1])
            F = nF
            _row_minima(F, offs[t + 1], n_arc[t + 1], row_F[t + 1])
            for q, cut in enumerate(cuts):
                _survivor_arcs(F, G_raw, offs[t + 1], s_arc[t + 1], n_arc[t + 1], N, cut, new_s[q, t + 1],
                               new_n[q, t + 1])
        value = float((F + np.repeat(end_add, n_arc[L - 1])).min()) if F.size else np.inf
        best = max(best, value)
        levels.append(dict(speed_bins=S, angle_bins=N, bound=value, cells=int(base[-1]),
                           time=_time.perf_counter() - t_level))
        if keep_last:
            last = dict(upper=upper, S=S, N=N, h=h, lo_w=lo_w, hi_w=hi_w, rest=rest, s_arc=s_arc, n_arc=n_arc, offs=offs,
                        base=base, Bs=Bs, surv_s=new_s[-1], surv_n=new_n[-1], low_F=low_F, low_G=low_G, mu=mu, cst=cst,
                        pause_add=pause_add, land_add=land_add, end_add=end_add, allowed=allowed, o_lo=o_lo,
                        o_hi=o_hi, grey=grey, A=A, C=C, turn_bin=turn_bin, limit=limit, f0=f0, omega0=omega0,
                        pauses=pauses, bound=value, row_F=row_F, row_G=row_G)
        if log:
            log(f"    level {level}: {S} speed x {N} angle bins, {base[-1] / 1e6:.1f} M live cells, "
                f"bound {value:.4f} ({levels[-1]['time']:.1f} s)")
        if (pot_on and value < max(saved[4], floor) and not best >= cap
                and _time.perf_counter() - t_start + levels[-1]["time"] <= time_budget):
            # the potential lowered this level below what it reaches without it (the levels before, or
            # ``floor``): the same cells again without it, and no potential from here on
            levels[-1]["potential_dropped"] = True
            use_pot, redo = False, True
            s_arc, n_arc, low_F, low_G = saved[0], saved[1], saved[2], saved[3]
            if log:
                log(f"    level {level}: the potential lowered the bound; again without it")
            continue
        redo, prev_pot = False, pot_on
        if best >= cap or level + 1 >= max_levels or _time.perf_counter() - t_start > time_budget:
            levels[-1]["stop"] = ("target" if cap < upper and best >= cap else "upper" if best >= cap
                                  else "levels" if level + 1 >= max_levels else "time")
            if not (levels[-1]["stop"] == "target" and branch is not None):
                break
            # every plan costs cap or more (proven); when time is left, the branch level's survivors at
            # a higher target, the time per cell predicted from the level that just ran on the lower one
            proven = max(proven, cap)
            per_cell = levels[-1]["time"] / max(levels[-1]["cells"], 1)
            got = choose(branch["new_n"], range(len(branch["cuts"]) - 1, branch["q"], -1),
                         lambda how, cells: RETRY_CELL_GROWTH * per_cell * cells)
            if not isinstance(got, tuple):
                break
            q, how, n_next = got
            (new_s, cuts, row_F, row_G, S, N) = (branch[k] for k in ("new_s", "cuts", "row_F", "row_G", "S", "N"))
            best, prev_pot = branch["best"], branch["pot"]  # (the costs' last minima are the branch level's)
            branch["q"] = q
            limit = cuts[q]
            cap = branch["cap"] if q == len(cuts) - 1 else limit  # the top cut: the limit the branch had
            levels[-1]["retry_target"] = cap
            level = branch["level"]
        else:
            if on_level is not None:
                rec = last if keep_last else dict(S=S, N=N, h=h, lo_w=lo_w, hi_w=hi_w, surv_s=new_s[-1],
                                                   surv_n=new_n[-1], omega0=omega0, upper=upper)
                rec["upper"] = upper
                cheaper = on_level(rec)
                if cheaper is not None and cheaper < upper:
                    upper = float(cheaper)
                    if upper < cap:
                        cap, limit = upper, upper + tol * max(1.0, abs(upper))
                    if best >= cap:
                        levels[-1]["stop"] = "target" if cap < upper else "upper"
                        break
            # the next level: each live arc's cells split in two, in angle and in speed (or in speed
            # only, when that is all that fits); its time predicted from this level's per cell.  When
            # neither fits at the limit, the survivors at the highest target that fits (``prune_targets``)
            per_cell = levels[-1]["time"] / max(levels[-1]["cells"], 1)
            got = choose(new_n, range(len(cuts) - 1, -1, -1),
                         lambda how, cells: LEVEL_CELL_GROWTH[how] * per_cell * cells)
            if not isinstance(got, tuple):
                # why the search ends here: every split over the cell limit, else the predicted time
                levels[-1]["stop"] = got
                break
            q, how, n_next = got
            if q < len(cuts) - 1:
                # every plan cheaper than cuts[q] lies in its survivors: the bound is min(cuts[q], what
                # follows); the other targets' survivors are kept for a retry if it reaches cuts[q] early
                branch = dict(level=level, new_s=new_s, new_n=new_n, cuts=cuts, q=q, row_F=row_F, row_G=row_G,
                              S=S, N=N, best=best, pot=pot_on, cap=cap)
                cap = limit = cuts[q]
                levels[-1]["target"] = cap
            levels[-1]["next_split"] = how
        fa = 2 if how == "both" else 1
        s_arc = np.repeat(fa * new_s[q], 2, axis=1)
        n_arc = n_next
        low_F = np.repeat(row_F, 2, axis=1)
        low_G = np.repeat(row_G, 2, axis=1)
        S, N = 2 * S, fa * N
        level += 1
    return CorridorBound(value=float(max(proven, min(cap, best))), upper=float(upper), levels=levels, last=last,
                         cap=float(cap))


def plan_lower_bound(cmap, theta0: float, omega0: float, plan, limits: TableLimits | None = None,
                     weights: CostWeights | None = None, plain_speed_bins: int = 120, envelope: bool = True,
                     envelope_share: float = 0.25, improve: bool = True, **kw) -> CorridorBound:
    """The certified lower bound the comparison reports: ``corridor_lower_bound`` with
    ``plan`` (a feasible plan, e.g. the refined optimum) as the incumbent (its cost
    by ``path_cost`` prunes) and the source of the speed potential, then (``envelope``)
    the convex QP with the grey term's convex envelope over the corridor's last level
    (``envelope_bound.envelope_bound``: the tree over pause patterns and the QP's
    boxes, given ``envelope_share`` of the time budget on top, or what the corridor
    left of it if more, for its tree: its root's work is done whatever the time), and
    never below the plain ``continuous_lower_bound`` (``plain_speed_bins``); all are
    bounds, so is the largest.  The corridor's defaults (30 speed bins on level 0, up to
    twelve levels and 4e8 live cells, pruning at
    ``PRUNE_TARGETS`` when a level does not fit at the incumbent's cost, the potential from
    level 2 (120 bins) on, where it helps, its slope fading to 0 at
    ``POTENTIAL_BAND`` * omega_max from the plan's speed: measured in
    docs/planners.md; a time budget of ``BOUND_SECONDS`` per location for the plain
    bound and the corridor) can be
    overridden by keyword.  ``levels`` gets an entry for the envelope and a last one
    for the plain bound.  ``improve``: the envelope QP's solution, refined, replaces
    the incumbent when cheaper; the result's ``plan`` is then that plan (else None)
    and ``upper`` its cost."""
    import time as _time

    from scancell.planning.cost import path_cost

    weights = weights or CostWeights()
    opts = dict(speed_bins=30, max_levels=12, max_cells=4e8, potential_from=2, prune_targets=PRUNE_TARGETS,
                time_budget=BOUND_SECONDS * cmap.n_locations, potential_speed=np.asarray(plan.omega, dtype=float),
                potential_band=POTENTIAL_BAND * (limits or TableLimits()).omega_max)
    opts.update(kw)
    budget = opts["time_budget"]
    upper = path_cost(plan, cmap, weights).c_path
    found = dict(plan=None)

    def on_level(rec):  # the envelope QP's solution on this level's corridor, refined: a cheaper incumbent?
        from scancell.planning.envelope_bound import envelope_qp

        inc = found["plan"] or plan
        got = envelope_qp(cmap, theta0, omega0, rec, inc, limits or TableLimits(), weights)
        if got["plan_cost"] < rec["upper"]:
            found["plan"] = got["plan"]
            return got["plan_cost"]
        return None

    t0 = _time.perf_counter()
    plain = continuous_lower_bound(cmap, theta0, omega0, limits, weights, speed_bins=plain_speed_bins)
    t_plain = _time.perf_counter() - t0
    res = corridor_lower_bound(cmap, theta0, omega0, upper, limits, weights,
                               potential=speed_potential(plan, weights), keep_last=envelope,
                               on_level=on_level if envelope and improve else None,
                               floor=plain if plain_speed_bins == 4 * opts["speed_bins"] else -np.inf, **opts)
    res.plan = found["plan"]
    if res.plan is not None:
        plan = res.plan
    if envelope:
        from scancell.planning.envelope_bound import envelope_bound

        env = envelope_bound(cmap, theta0, omega0, res, plan, limits, weights,
                             time_budget=max(envelope_share * budget, budget - (_time.perf_counter() - t0)),  # on top
                             improve=improve,
                             log=opts.get("log"))
        res.last = None
        res.levels.append(dict(envelope=True, bound=env["value"], qp_primal=env["qp_primal"],
                               qp_certified=env["qp_dual"], deviation=env["deviation"], boxes_split=env["nodes"],
                               pause_patterns=env["patterns"],
                               time=env.get("time", 0.0)))
        res.value = max(res.value, env["value"])
        if env["plan"] is not None:
            res.plan, res.upper = env["plan"], env["upper"]
    res.levels.append(dict(plain=True, speed_bins=plain_speed_bins, bound=plain, time=t_plain))
    res.value = float(min(res.upper, max(res.value, plain)))
    return res

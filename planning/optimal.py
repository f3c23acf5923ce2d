"""The optimum of the discretized planning problem (docs/system.md, Eq. 8), pauses
included, and the cost-to-go tables of the closed-loop policy.

Discretization: a **consistent state lattice**.  Snapping each step's motion to the
nearest angle cell (the plain reading of Eq. 8) gives paths that disagree with their
own accelerations; here every lattice edge *is* an exact Eq. 3-4 step:

    speed      omega = omega0 + q * d_omega                 (q integer)
    accel      a     = m * d_omega / dt,  |m| <= m_max      (m integer)
    angle      theta = theta0 + omega0 * t * dt + u * d_theta,  d_theta = d_omega * dt / 2

so a step (u, q) --m--> (u + 2q + m, q + m) lands on a node (u mod n_theta wraps).

**Pause edges** (Algorithm 1's pause, priced by ``cost.pause_cost``): from any node
of layer t the scan stops, the table turns to any angle and stops, and the scan
resumes at rest at layer t+1.  The edge costs what the scorer charges for that
step: k_w*omega^2 (the step's smoothness term with a = 0), ``c_pause`` plus
``c_turn`` per radian turned, plus the landing cell's grey cost.  Relaxing all of
them is a min over the layer (per landing angle) and a circular 1-D L1 distance
transform for the turn cost: O(S*N) per layer beside the 2*m_max+1 shifts of the
motion edges.  Pauses need the rest speed on the lattice (omega0 a multiple of
d_omega: a scan starts at rest); otherwise the plan has none and ``info`` says so.

The lattice optimum is exact **on the lattice** (equal to scipy's Dijkstra on the
same graph, ``lattice_graph``), but its accelerations come in steps of d_omega/dt
(20 deg/s^2 at the defaults, dt = 0.1 s).  ``plan_optimal`` then refines it in
continuous accelerations (``planning.refine``: convex QPs in the plan's corridor,
never raising the cost) and can report a certified lower bound on the continuous
problem (``planning.lower_bound``), so the remaining gap is a measured number.

Solver: the graph is layered in time, so dynamic programming layer by layer is
Dijkstra's optimum.  In sheared coordinates phi = u - 2*q*t the edge of
acceleration m moves phi by -m*(2t+1) whatever q is.  The forward pass keeps two
layers of cost-to-come (float64, float32 above ``SINGLE_ABOVE_NODES``) and one
decision per node (the acceleration step m, or a pause), 4 bits when the 2*m_max+1
levels and the pause fit in 15 codes (L*S*N/2 bytes), else a byte; the path is read
back from the decisions.  A layer's speed rows are computed in parallel (numba
prange; each node's minimum is taken in the same order, so the result does not
depend on the thread count).
``cost_to_go`` is the backward pass: V_t(q, u) of every layer, float32, in natural
angle coordinates, for the online policy (``planning.optimal_policy``).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

# The DP's numba prange regions are short (one per layer, ~0.1-0.3 ms): OpenMP's
# default spin-waiting between them, on a machine whose cores are busy with other
# work, left the threads spinning for a descheduled peer (measured on 2 shared cores:
# 360 x 5000 at dt 0.1 s took 1.5-17 s; passive waiting 3.1-3.4 s, one thread 2.5-3
# s).  Passive waiting unless the user chose otherwise; read when numba first starts
# its OpenMP threads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba  # noqa: E402
import numpy as np  # noqa: E402

from scancell import limits as lim  # noqa: E402
from scancell.planning.configuration_map import ConfigurationMap, map_stencil, map_value, map_value_at  # noqa: E402
from scancell.planning.cost import path_cost, pause_cost, step_costs  # noqa: E402
from scancell.planning.table_trajectory import CostWeights, TableLimits, TableTrajectory, check_start, step  # noqa: E402


@dataclass(frozen=True)
class Lattice:
    """The state lattice of plan_optimal (see the module docstring)."""

    n_theta: int  # angle nodes over one turn
    dt: float
    q_min: int  # speed offsets q in [q_min, q_max]
    q_max: int
    m_max: int  # acceleration steps m in [-m_max, m_max]
    omega0: float

    @property
    def d_theta(self) -> float:
        return math.tau / self.n_theta

    @property
    def d_omega(self) -> float:
        return 2.0 * self.d_theta / self.dt

    @property
    def n_speeds(self) -> int:
        return self.q_max - self.q_min + 1

    @property
    def speeds(self) -> np.ndarray:
        return self.omega0 + np.arange(self.q_min, self.q_max + 1) * self.d_omega

    @property
    def accels(self) -> np.ndarray:
        return np.arange(-self.m_max, self.m_max + 1) * (self.d_omega / self.dt)

    def n_nodes(self, n_layers: int) -> int:
        return self.n_theta * self.n_speeds * n_layers


def make_lattice(dt: float, limits: TableLimits, omega0: float = 0.0, speed_steps: int = 15,
                 n_theta: int | None = None, m_max: int | None = None, min_angles: int = 0) -> Lattice:
    """The lattice with about ``speed_steps`` speed cells from 0 to omega_max (d_omega
    rounded down so n_theta is whole), or with ``n_theta`` angle nodes if given.
    ``m_max`` defaults to the most acceleration steps within accel_max.  A speed step
    larger than accel_max*dt would leave the lattice no acceleration at all (a table
    fast for its acceleration, or a short dt), so ``speed_steps`` is raised to the
    smallest count whose speed step fits (an explicit ``n_theta`` is kept, and such a
    lattice is refused).  ``min_angles``: likewise raised until the lattice has at least
    that many angle nodes (``plan_optimal`` asks for the map's angle count, so that
    every free map cell holds a node: a fast table's coarse angle step could miss a
    narrow gap that a continuous plan passes)."""
    eps = 1e-9
    if n_theta is None:
        if speed_steps < 1:
            raise ValueError(f"speed_steps must be >= 1, got {speed_steps}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"the map's time step must be a finite number > 0, got {dt!r}")
        ss = max(int(speed_steps), math.floor(limits.omega_max / (limits.accel_max * dt)))
        while True:
            n_theta = math.ceil(2.0 * math.tau / (limits.omega_max / ss * dt) - 1e-9)
            if math.floor(limits.accel_max * dt / (2.0 * (math.tau / n_theta) / dt) + eps) >= 1 and n_theta >= min_angles:
                break
            ss += 1
    d_omega = 2.0 * (math.tau / n_theta) / dt
    q_min = math.ceil((-limits.omega_max - omega0) / d_omega - eps)
    q_max = math.floor((limits.omega_max - omega0) / d_omega + eps)
    m_fit = math.floor(limits.accel_max * dt / d_omega + eps)
    m_max = m_fit if m_max is None else min(m_max, m_fit)
    if m_max < 1 or q_max < q_min:
        raise ValueError(f"lattice too coarse for the limits: speed step {d_omega:g} rad/s against "
                         f"omega_max {limits.omega_max:g} and accel_max*dt {limits.accel_max * dt:g}; "
                         "use more speed_steps / angle nodes")
    return Lattice(n_theta=int(n_theta), dt=float(dt), q_min=q_min, q_max=q_max, m_max=m_max, omega0=float(omega0))


def check_lattice_size(lat: Lattice, n_layers: int) -> None:
    """ValueError unless the lattice's cells (angles x speeds x locations) fit the limit."""
    lim.check_size(f"optimal planner: lattice of {lat.n_theta} angles x {lat.n_speeds} speeds x {n_layers} "
                   "locations", float(lat.n_theta) * lat.n_speeds * n_layers, "MAX_LATTICE_CELLS", "cells")


def _node_costs(cmap, theta0: float, lat: Lattice, dtype=np.float64) -> np.ndarray:
    """(n_layers, n_theta): grey cost 1 - f of every lattice angle, inf on black.  A
    node within NODE_EDGE of a half-cell boundary counts as black if either side is
    (lattice angles fall exactly on such boundaries, and the integrated plan is only
    equal to them to rounding).  f is ``map_value`` (the one lookup), read from a
    column-major copy of the map so a location's angles are contiguous."""
    out = np.empty((cmap.n_locations, lat.n_theta), dtype=dtype)
    _node_cost_kernel(np.asfortranarray(cmap.values), float(cmap.d_theta), float(theta0),
                      float(lat.omega0), float(lat.dt), float(lat.d_theta), NODE_EDGE, out)
    return out


@numba.njit(cache=True, parallel=True)
def _node_cost_kernel(values, map_d_theta, theta0, omega0, dt, d_theta, edge, out):
    """The sides theta -+ edge are looked up only for a node near a half-cell boundary
    (within ``margin`` cells; 2x faster at 360 x 5000): farther, both sides have theta's
    nearest cell, so ``map_value`` is > 0 there exactly when it is at theta (that cell
    weighs more than 1/2 in the interpolation, and such a product of a value > 0 does
    not round to 0, even for a denormal value).  With omega0 = 0 every layer has the
    same angles: their ``map_stencil`` is found once, not per layer."""
    L, N = out.shape
    n_ang = values.shape[0]
    margin = 2.0 * edge / map_d_theta + 1e-6  # cells; rounding of theta / map_d_theta is ~1e-12
    if omega0 == 0.0:
        idx = np.empty((3, 3, N), dtype=np.int64)  # stencils of theta, theta - edge, theta + edge
        wgt = np.empty((3, N))
        near = np.empty(N, dtype=np.bool_)
        for u in range(N):
            theta = (theta0 + omega0 * 0 * dt) + u * d_theta  # the angle of every layer's node u
            idx[0, 0, u], idx[0, 1, u], idx[0, 2, u], wgt[0, u] = map_stencil(n_ang, map_d_theta, theta)
            idx[1, 0, u], idx[1, 1, u], idx[1, 2, u], wgt[1, u] = map_stencil(n_ang, map_d_theta, theta - edge)
            idx[2, 0, u], idx[2, 1, u], idx[2, 2, u], wgt[2, u] = map_stencil(n_ang, map_d_theta, theta + edge)
            x = theta / map_d_theta
            near[u] = abs(x - np.rint(x)) > 0.5 - margin
        for t in numba.prange(L):
            for u in range(N):
                f = map_value_at(values, (idx[0, 0, u], idx[0, 1, u], idx[0, 2, u], wgt[0, u]), t)
                black = not f > 0.0
                if not black and near[u]:
                    black = not (map_value_at(values, (idx[1, 0, u], idx[1, 1, u], idx[1, 2, u], wgt[1, u]), t) > 0.0
                                 and map_value_at(values, (idx[2, 0, u], idx[2, 1, u], idx[2, 2, u], wgt[2, u]),
                                                  t) > 0.0)
                out[t, u] = np.inf if black else 1.0 - f
        return
    for t in numba.prange(L):
        base = theta0 + omega0 * t * dt
        for u in range(N):
            theta = base + u * d_theta
            f = map_value(values, map_d_theta, theta, t)
            black = not f > 0.0
            if not black:
                x = theta / map_d_theta
                if abs(x - np.rint(x)) > 0.5 - margin:
                    black = not (map_value(values, map_d_theta, theta - edge, t) > 0.0
                                 and map_value(values, map_d_theta, theta + edge, t) > 0.0)
            out[t, u] = np.inf if black else 1.0 - f


NODE_EDGE = 1e-7  # rad: see _node_costs
# Above this many lattice nodes the forward pass keeps its two layers in float32
# (the decisions may then differ from float64's on near-ties, within ~1e-6 relative);
# the path's cost is always re-scored in float64 by path_cost.
SINGLE_ABOVE_NODES = 20_000_000
# plan_optimal refines a Ray Shooting plan as a start when its cost is below this
# multiple of the best refined start (a start far above it does not become the best)
PLANNER_START_MARGIN = 1.05
# The finer lattice of plan_optimal's fine_start is skipped above this many nodes
# (360 x 1000 locations at dt 0.1 s and 2 x 15 speed steps: 440 M, ~2 s).
FINE_START_NODES = 500_000_000


@numba.njit(cache=True)
def _l1_transform(E, Ei, c):
    """In place: E[u] <- min_v E[v] + c * circular_distance(u, v) (Ei follows the argmin);
    c = 0: every entry becomes the minimum (a free turn reaches every angle)."""
    N = E.shape[0]
    if c <= 0.0:
        k = np.argmin(E)
        e, ei = E[k], Ei[k]
        E[:] = e
        Ei[:] = ei
        return
    for lap in range(2):
        for i in range(N):
            u, p = i, i - 1 if i > 0 else N - 1
            if E[p] + c < E[u]:
                E[u] = E[p] + c
                Ei[u] = Ei[p]
    for lap in range(2):
        for i in range(N - 1, -1, -1):
            u, p = i, i + 1 if i < N - 1 else 0
            if E[p] + c < E[u]:
                E[u] = E[p] + c
                Ei[u] = Ei[p]


@numba.njit(cache=True, inline="always")
def _row_min(row, acc):
    """min(row), in the 16 lanes of ``acc`` (scratch; LLVM does not vectorize a plain
    float min reduction): ~5x faster; exact (min is associative)."""
    n = row.shape[0]
    acc[:] = np.inf
    for p0 in range(0, n - 15, 16):
        for k in range(16):
            v = row[p0 + k]
            acc[k] = v if v < acc[k] else acc[k]
    lo = acc.min()
    for p in range(n - n % 16, n):
        lo = min(lo, row[p])
    return lo


@numba.njit(cache=True)
def _pause_sources(D, row_min, speed_cost, q_min, t, c_pause, turn_cell, E, Ei):
    """E[u] = cheapest pause that lands at angle node u (natural coordinates) from layer
    t's costs D[:, :N] (sheared; row_min[q] = min(D[q, :N])), Ei its source
    (q_index * N + phi).  Free turns (turn_cell 0): one minimum over the layer, from
    the row minima (min(D) + c = min(D + c) exactly: rounding is monotone); else per
    landing angle, then the distance transform."""
    S, N = D.shape[0], E.shape[0]
    if turn_cell <= 0.0:
        best, bq = np.inf, -1
        for qs in range(S):
            v = row_min[qs] + (speed_cost[qs] + c_pause)
            if v < best:
                best, bq = v, qs
        src = 0
        if bq >= 0:
            for ph in range(N):
                if D[bq, ph] + (speed_cost[bq] + c_pause) == best:
                    src = bq * N + ph
                    break
        E[:] = best
        Ei[:] = src
        return
    E[:] = np.inf
    for qs in range(S):
        off = (2 * (q_min + qs) * t) % N
        c = speed_cost[qs] + c_pause
        base = qs * N
        for ph in range(N - off):
            v = D[qs, ph] + c
            e = E[ph + off]
            lt = v < e
            E[ph + off] = v if lt else e
            Ei[ph + off] = base + ph if lt else Ei[ph + off]
        for ph in range(N - off, N):
            v = D[qs, ph] + c
            e = E[ph + off - N]
            lt = v < e
            E[ph + off - N] = v if lt else e
            Ei[ph + off - N] = base + ph if lt else Ei[ph + off - N]
    _l1_transform(E, Ei, turn_cell)


# Angle nodes per block of a target row: the forward pass relaxes one block of a row
# from all its sources, then finishes it (grey cost, row minimum, decisions), while the
# block's scratch stays in L1 cache.  Even, so a block's decisions fill whole bytes.
BLOCK = 512
GROUP = 4  # sources relaxed in one pass over a block (_relax4)


@numba.njit(cache=True)
def _relax4(Dx, q, r, c, code, qd, g, p0, fb, ib, i_in, j_in, i_out, n):
    """Block [p0, p0 + n) of row qd: fb[qd, i_out] = min(fb[qd, i_in], the four sources
    g..g+3 of the row's list + their edge costs), ib[qd, i_out] its codes (from ib[qd,
    j_in]); the sources in order, strictly cheaper wins.  Source i is Dx[q[qd, i],
    r[qd, i] + p0:][:n].  The result goes to other arrays than the ones read (in place,
    LLVM makes the selects masked loads and stores)."""
    r0, r1, r2, r3 = r[qd, g] + p0, r[qd, g + 1] + p0, r[qd, g + 2] + p0, r[qd, g + 3] + p0
    s0, s1 = Dx[q[qd, g], r0:r0 + n], Dx[q[qd, g + 1], r1:r1 + n]
    s2, s3 = Dx[q[qd, g + 2], r2:r2 + n], Dx[q[qd, g + 3], r3:r3 + n]
    c0, c1, c2, c3 = c[qd, g], c[qd, g + 1], c[qd, g + 2], c[qd, g + 3]
    k0, k1, k2, k3 = code[qd, g], code[qd, g + 1], code[qd, g + 2], code[qd, g + 3]
    best, cbest, out, cout = fb[qd, i_in], ib[qd, j_in], fb[qd, i_out], ib[qd, i_out]
    for k in range(n):
        b = best[k]
        cb = cbest[k]
        v = s0[k] + c0
        lt = v < b
        b = v if lt else b
        cb = k0 if lt else cb
        v = s1[k] + c1
        lt = v < b
        b = v if lt else b
        cb = k1 if lt else cb
        v = s2[k] + c2
        lt = v < b
        b = v if lt else b
        cb = k2 if lt else cb
        v = s3[k] + c3
        lt = v < b
        out[k] = v if lt else b
        cout[k] = k3 if lt else cb


@numba.njit(cache=True)
def _relax4_finish(Dx, q, r, c, code, qd, g, p0, fb, ib, i_in, j_in, i_out, ncd, off, Dn, lo_in, lo_out, n):
    """``_relax4``, then the block's finish: Dn[qd, p0:][:n] and its copy Dn[qd, N +
    p0:][:n] = the best + the node costs ncd[off + p0:], fb[qd, lo_out] = min(fb[qd,
    lo_in], that) (lanes of the row minimum), ib[qd, i_out] the codes (0 where no edge
    reaches)."""
    r0, r1, r2, r3 = r[qd, g] + p0, r[qd, g + 1] + p0, r[qd, g + 2] + p0, r[qd, g + 3] + p0
    s0, s1 = Dx[q[qd, g], r0:r0 + n], Dx[q[qd, g + 1], r1:r1 + n]
    s2, s3 = Dx[q[qd, g + 2], r2:r2 + n], Dx[q[qd, g + 3], r3:r3 + n]
    c0, c1, c2, c3 = c[qd, g], c[qd, g + 1], c[qd, g + 2], c[qd, g + 3]
    k0, k1, k2, k3 = code[qd, g], code[qd, g + 1], code[qd, g + 2], code[qd, g + 3]
    best, cbest, out, cout = fb[qd, i_in], ib[qd, j_in], fb[qd, i_out], ib[qd, i_out]
    N = ncd.shape[0] // 2
    nc, out0, out1 = ncd[off + p0:off + p0 + n], Dn[qd, p0:p0 + n], Dn[qd, N + p0:N + p0 + n]
    lo_a, lo_b = fb[qd, lo_in], fb[qd, lo_out]
    for k in range(n):
        b = best[k]
        cb = cbest[k]
        v = s0[k] + c0
        lt = v < b
        b = v if lt else b
        cb = k0 if lt else cb
        v = s1[k] + c1
        lt = v < b
        b = v if lt else b
        cb = k1 if lt else cb
        v = s2[k] + c2
        lt = v < b
        b = v if lt else b
        cb = k2 if lt else cb
        v = s3[k] + c3
        lt = v < b
        b = v if lt else b
        cb = k3 if lt else cb
        y = b + nc[k]
        out0[k] = y
        out1[k] = y
        lo = lo_a[k]
        lo_b[k] = y if y < lo else lo
        cout[k] = cb if b < np.inf else 0


@numba.njit(cache=True)
def _pack(ib, qd, i, arg, t, d0, n, packed):
    """The block's int32 codes into its decision bytes: two 4-bit codes a byte (node 2i
    in the low nibble) or one a byte."""
    codes = ib[qd, i]
    dec = arg[t, qd]
    if packed:
        for k in range(n // 2):
            dec[d0 + k] = np.uint8(codes[2 * k] | (codes[2 * k + 1] << 4))
        if n % 2:
            dec[d0 + n // 2] = np.uint8(codes[n - 1])
    else:
        for k in range(n):
            dec[d0 + k] = np.uint8(codes[k])


@numba.njit(cache=True)
def _forward_row(Dx, Dn, arg, t, qd, M, speed_cost, accel_cost, row_min, ncd, off, rest_row, pause_code, packed,
                 fb, ib, sq, sr, sc, sk):
    """Target row qd of layer t + 1: Dn[qd, :N] (twice over in Dn[qd, N:]) its
    cost-to-come, arg[t + 1, qd] its decisions, block by block; returns min(Dn[qd, :N]).
    Dx: layer t's rows (twice over), then one more row: the pause landing costs in the
    rest row's sheared coordinates, then N infinities (the padding source).  Scratch,
    row qd of: fb (S, 5, BLOCK) float, ib (S, 3, BLOCK) int32, and the row's source list
    sq, sr, sc, sk (S, 2M+1+GROUP): row, offset, edge cost, code.  Whole arrays and
    indices are passed, not slices: a slice passed on is reference-counted, atomically,
    on a count the two threads share."""
    S = Dx.shape[0] - 1
    N = ncd.shape[0] // 2
    K = fb.shape[2]
    ns = 0
    for m in range(-M, M + 1):  # the sources in order of m, then the pause
        qs = qd - m
        if qs < 0 or qs >= S or not row_min[qs] < np.inf:
            continue
        sq[qd, ns], sr[qd, ns] = qs, (m * (2 * t + 1)) % N
        sc[qd, ns], sk[qd, ns] = speed_cost[qs] + accel_cost[m + M], m + M
        ns += 1
    if rest_row:
        sq[qd, ns], sr[qd, ns], sc[qd, ns], sk[qd, ns] = S, 0, 0.0, pause_code
        ns += 1
    while ns == 0 or ns % GROUP:  # padding: infinity never wins
        sq[qd, ns], sr[qd, ns], sc[qd, ns], sk[qd, ns] = S, N, 0.0, 0
        ns += 1
    lo_in, lo_out = 2, 3  # fb rows: lanes of the row's running minimum (ping-pong)
    for k in range(K):
        fb[qd, lo_in, k] = np.inf
    for p0 in range(0, N, K):
        n = min(K, N - p0)
        i_in, j_in, i_out = 4, 2, 0  # from the infinities and zero codes into fb[qd, 0], ib[qd, 0]
        for g in range(0, ns, GROUP):
            if g + GROUP < ns:
                _relax4(Dx, sq, sr, sc, sk, qd, g, p0, fb, ib, i_in, j_in, i_out, n)
                i_in, j_in, i_out = i_out, i_out, 1 - i_out
            else:
                _relax4_finish(Dx, sq, sr, sc, sk, qd, g, p0, fb, ib, i_in, j_in, i_out, ncd, off, Dn, lo_in, lo_out, n)
        for k in range(n, K):
            fb[qd, lo_out, k] = fb[qd, lo_in, k]
        lo_in, lo_out = lo_out, lo_in
        _pack(ib, qd, i_out, arg, t + 1, p0 // 2 if packed else p0, n, packed)
    return _lanes_min(fb, qd, lo_in, lo_out)


@numba.njit(cache=True)
def _lanes_min(fb, qd, i, j):
    """min of the lanes fb[qd, i] (fb[qd, j] scratch): halved (vectorized) down to 16,
    then a scalar minimum."""
    lo_a, lo_b = fb[qd, i], fb[qd, j]
    h = lo_a.shape[0] // 2
    while h >= 16:
        for k in range(h):
            x, y = lo_a[k], lo_a[k + h]
            lo_b[k] = y if y < x else x
        lo_a, lo_b = lo_b, lo_a
        h //= 2
    lo = np.inf
    for k in range(2 * h):
        lo = min(lo, lo_a[k])
    return lo


@numba.njit(cache=True, parallel=True)
def _forward(node_cost, speed_cost, accel_cost, q_min, M, rest, c_pause, turn_cell, D, arg, psrc):
    """Forward DP over all layers.  D (S, N) holds layer 0's cost-to-come on entry and
    the last layer's on exit; arg[t] (S, NB) uint8 the decisions into layer t (code m +
    M, or the pause code; two 4-bit codes a byte, node 2i in the low nibble, when NB <
    N; 0 where no edge reaches); psrc[t] (N,) the pause source of landing angle u
    (q_index * N + phi; meaningful where the rest node's decision is a pause).  rest <
    0: no pause edges.

    The target rows of a layer are independent: one numba prange over them per layer
    (the machine's cores share a layer; the pause sources, which need only the source
    layer, are found first), reading layer t from one buffer and writing layer t+1 into
    the other (``_forward_row``).  Rows are stored twice over (no modulo in the inner
    loops), the loops are branch-free (so they vectorize), and each node's minimum is
    taken over m in the same order (strictly cheaper wins, so the smallest m of a tie,
    and a pause only when strictly cheaper) whatever the thread count."""
    L, N = node_cost.shape
    S = D.shape[0]
    packed = arg.shape[2] < N
    pause_code = 15 if packed else 255
    K = BLOCK
    # layer t (each row twice over) and one more row (pause landings, then infinities)
    Dcur = np.empty((S + 1, 2 * N), dtype=D.dtype)
    Dnew = np.empty((S + 1, 2 * N), dtype=D.dtype)  # layer t + 1
    Dcur[S, N:] = np.inf
    Dnew[S, N:] = np.inf
    ncd = np.empty(2 * N, dtype=D.dtype)  # node costs of layer t + 1, twice over
    E = np.empty(N, dtype=D.dtype)
    Ei = np.zeros(N, dtype=np.int64)
    row_min = np.empty(S, dtype=D.dtype)  # min of each row of layer t
    new_min = np.empty(S, dtype=D.dtype)
    fb = np.empty((S, 5, K), dtype=D.dtype)  # per-row scratch of _forward_row
    fb[:, 4] = np.inf
    ib = np.zeros((S, 3, K), dtype=np.int32)
    ns_max = 2 * M + 1 + GROUP
    sq = np.empty((S, ns_max), dtype=np.int64)
    sr = np.empty((S, ns_max), dtype=np.int64)
    sc = np.empty((S, ns_max), dtype=D.dtype)
    sk = np.empty((S, ns_max), dtype=np.int32)
    lanes = np.empty(16, dtype=D.dtype)
    for qs in range(S):
        Dcur[qs, :N] = D[qs]
        Dcur[qs, N:] = D[qs]
        row_min[qs] = _row_min(D[qs], lanes)
    for t in range(L - 1):
        if rest >= 0:
            _pause_sources(Dcur[:S], row_min, speed_cost, q_min, t, c_pause, turn_cell, E, Ei)
            off = (2 * (q_min + rest) * (t + 1)) % N  # E in the rest row's sheared coordinates
            Dcur[S, :N - off] = E[off:]
            Dcur[S, N - off:N] = E[:off]
            psrc[t + 1] = Ei
        ncd[:N] = node_cost[t + 1]
        ncd[N:] = node_cost[t + 1]
        for qd in numba.prange(S):
            off = (2 * (q_min + qd) * (t + 1)) % N
            new_min[qd] = _forward_row(Dcur, Dnew, arg, t, qd, M, speed_cost, accel_cost, row_min, ncd, off,
                                       qd == rest, pause_code, packed, fb, ib, sq, sr, sc, sk)
        Dcur, Dnew = Dnew, Dcur
        row_min, new_min = new_min, row_min
    D[:, :] = Dcur[:S, :N]


def decision_store(n_layers: int, lat: Lattice) -> np.ndarray:
    """The forward pass's decision array, (n_layers, S, NB) uint8, zero: 4-bit codes
    two a byte (NB = ceil(N/2)) when the 2*m_max+1 accelerations and the pause fit in
    15 codes, else a byte per node.  Anonymous mmap memory: pages are zeroed lazily by
    the threads that first write them, with no huge-page compaction stall (measured:
    a 0.5 GB numpy allocation advised as huge pages stalled up to 4 s on this kind of
    machine)."""
    import mmap

    nb = (lat.n_theta + 1) // 2 if 2 * lat.m_max + 1 < 15 else lat.n_theta
    shape = (n_layers, lat.n_speeds, nb)
    size = int(np.prod(shape))
    return np.frombuffer(mmap.mmap(-1, max(size, 1)), dtype=np.uint8, count=size).reshape(shape)


def _decision(arg, t: int, qi: int, ph: int, lat: Lattice) -> int | None:
    """The decision stored into node (qi, ph) of layer t: its m, or None for a pause."""
    if arg.shape[2] < lat.n_theta:
        byte = int(arg[t, qi, ph >> 1])
        code, pause = (byte >> 4 if ph & 1 else byte & 15), 15
    else:
        code, pause = int(arg[t, qi, ph]), 255
    return None if code == pause else code - lat.m_max


@numba.njit(cache=True)
def _backward(node_cost, speed_cost, accel_cost, q_min, M, rest, c_pause, turn_cell, V):
    """Backward DP: V[t, q, u] (natural angle coordinates, float32 store) = the cheapest
    cost from node (q, u) of layer t to the end, not counting layer t's own grey cost.
    rest < 0: no pause edges."""
    L, N = node_cost.shape
    S = V.shape[1]
    W = np.zeros((S, N))  # V of layer t+1 plus its node cost (float64 while computing)
    Vt = np.empty((S, N))
    P = np.empty(N)
    Pi = np.zeros(N, dtype=np.int64)
    V[L - 1] = 0.0
    for t in range(L - 2, -1, -1):
        for qd in range(S):
            for u in range(N):
                W[qd, u] = np.float64(V[t + 1, qd, u]) + node_cost[t + 1, u]
        if rest >= 0:
            for u in range(N):
                P[u] = W[rest, u]
                Pi[u] = u
            _l1_transform(P, Pi, turn_cell)
        for qs in range(S):
            q = q_min + qs
            row = Vt[qs]
            row[:] = np.inf
            for m in range(-M, M + 1):
                qd = qs + m
                if qd < 0 or qd >= S:
                    continue
                c = speed_cost[qs] + accel_cost[m + M]
                r = (2 * q + m) % N  # u -> u + 2q + m
                src = W[qd]
                for u in range(N - r):
                    v = src[u + r] + c
                    if v < row[u]:
                        row[u] = v
                for u in range(N - r, N):
                    v = src[u + r - N] + c
                    if v < row[u]:
                        row[u] = v
            if rest >= 0:
                c = speed_cost[qs] + c_pause
                for u in range(N):
                    v = P[u] + c
                    if v < row[u]:
                        row[u] = v
        for qs in range(S):
            for u in range(N):
                V[t, qs, u] = Vt[qs, u]


@numba.njit(cache=True)
def interp_v(Vt, theta, omega, d_theta, d_omega, q_min):
    """Bilinear interpolation of one layer V[q, u] at continuous (theta, omega).
    Nodes with no path hold a large finite cost, so a state near them is priced high
    (measured: leaving such corners out makes the policy walk into dead ends)."""
    S, N = Vt.shape
    qf = omega / d_omega - q_min
    if qf < 0.0:
        qf = 0.0
    if qf > S - 1:
        qf = S - 1.0
    q0 = min(int(math.floor(qf)), S - 2) if S > 1 else 0
    wq = qf - q0 if S > 1 else 0.0
    q1 = q0 + 1 if S > 1 else 0
    uf = theta / d_theta
    fl = math.floor(uf)
    wu = uf - fl
    u0 = int(fl) % N
    u1 = (u0 + 1) % N
    return ((1 - wq) * ((1 - wu) * Vt[q0, u0] + wu * Vt[q0, u1])
            + wq * ((1 - wu) * Vt[q1, u0] + wu * Vt[q1, u1]))


def _rest_index(lat: Lattice) -> int:
    """Index of the rest speed omega = 0 on the lattice, or -1 if it is not a node."""
    q = -lat.omega0 / lat.d_omega
    qi = int(round(q))
    return qi - lat.q_min if abs(q - qi) < 1e-9 and lat.q_min <= qi <= lat.q_max else -1


def _lattice_optimum(cmap, theta0: float, omega0: float, limits: TableLimits, weights: CostWeights, lat: Lattice,
                     pauses: bool, single: bool | None, rest_start=None):
    """The lattice DP from (theta0, omega0) and its plan: (trajectory, info); pause
    edges when ``pauses`` and the start's speed is on the speed grid.  ``rest_start``
    (N costs; omega0 = 0): start at rest at any lattice angle theta0 + u*d_theta, at
    that extra cost (a pause landing); ``info['start_node']`` is the angle node used."""
    t_start = time.perf_counter()
    n_layers = cmap.n_locations
    N, S, M = lat.n_theta, lat.n_speeds, lat.m_max
    check_lattice_size(lat, n_layers)  # before the cost table is allocated
    if single is None:  # float32 layers above 20 M nodes: ~1.6x faster (bench/planners.py)
        single = lat.n_nodes(n_layers) > SINGLE_ABOVE_NODES
    dtype = np.float32 if single else np.float64
    node_cost = _node_costs(cmap, theta0, lat, dtype)
    speed_cost = step_costs(0.0, lat.speeds, weights)  # k_w*omega^2 of the source speed
    accel_cost = step_costs(lat.accels, 0.0, weights)  # k_a*a^2, index m + M
    rest = _rest_index(lat) if pauses else -1
    speed_cost, accel_cost = (x.astype(dtype) for x in (speed_cost, accel_cost))
    D = np.full((S, N), np.inf, dtype=dtype)
    D[-lat.q_min, 0] = node_cost[0, 0]  # start: u = 0, q = 0 -> phi = 0
    if rest_start is not None:
        D[-lat.q_min, :] = node_cost[0, :] + np.asarray(rest_start, dtype=dtype)
    arg = decision_store(n_layers, lat)
    psrc = np.zeros((n_layers, N), dtype=np.int32) if rest >= 0 else np.zeros((1, 1), dtype=np.int32)
    _forward(node_cost, speed_cost, accel_cost, lat.q_min, M, rest, dtype(weights.c_pause),
             dtype(weights.c_turn * lat.d_theta), D, arg, psrc)
    if not np.isfinite(D).any():
        why = ("" if rest >= 0 else " without pauses (the start speed is not on the lattice's speed grid, "
               "so no pause edge lands at rest)")
        raise ValueError(f"no lattice path crosses the map{why}: the table cannot avoid black within its limits")
    qi, ph = (int(v) for v in np.unravel_index(int(np.argmin(D)), D.shape))
    dp_value = float(D[qi, ph])
    ms = np.zeros(n_layers - 1)
    landing = {}  # step k -> landing angle node u (natural coordinates)
    for t in range(n_layers - 1, 0, -1):
        m = _decision(arg, t, qi, ph, lat)
        if m is None:
            u = (ph + 2 * (lat.q_min + qi) * t) % N
            landing[t - 1] = u
            qi, ph = divmod(int(psrc[t, u]), N)
        else:
            ms[t - 1] = m
            qi, ph = qi - m, (ph + m * (2 * t - 1)) % N
    accel = ms * (lat.d_omega / lat.dt)
    start_node = ph
    if rest_start is not None:
        theta0 = theta0 + ph * lat.d_theta
        landing = {k: (u - ph) % N for k, u in landing.items()}  # landings relative to the start node
    traj = _integrate_with_landings(theta0, omega0, accel, cmap.dt, lat, landing)
    traj.planner = "optimum_lattice"
    elapsed = time.perf_counter() - t_start
    lattice_cost = path_cost(traj, cmap, weights).c_path if single else dp_value
    info = dict(lattice=lat, lattice_cost=lattice_cost, dp_value=dp_value, lattice_time=elapsed,
                nodes=lat.n_nodes(n_layers), lattice_trajectory=traj, pauses_possible=rest >= 0,
                decision_bytes=arg.nbytes, layer_dtype=np.dtype(dtype).name, start_node=start_node)
    return traj, info


def _lead_in_optimum(cmap, theta0: float, omega0: float, limits: TableLimits, weights: CostWeights,
                     lat0: Lattice, speed_steps: int, m_max: int | None, single: bool | None):
    """The optimum from a moving start whose speed is off the rest lattice's grid (so
    a lattice around it has no rest node and no pause edge): the best of that
    pause-free lattice optimum and, for every grid speed one step can reach, that
    step (its acceleration continuous) followed by the lattice optimum with pauses
    from the state it reaches, on the map from location 1, and a pause right away.
    ``lat0``: the lattice around omega0."""
    t_start = time.perf_counter()
    dt = float(cmap.dt)
    found = []  # (cost, trajectory, info)

    def keep(accel, landings, inf, lead_in):  # the whole plan from (theta0, omega0), priced on the whole map
        full = TableTrajectory.integrate(theta0, omega0, accel, dt, landings)
        full.planner = "optimum_lattice"
        cost = path_cost(full, cmap, weights).c_path
        found.append((cost, full, dict(inf, lattice_cost=cost, lead_in=lead_in, lattice_trajectory=full)))

    try:
        tr, inf = _lattice_optimum(cmap, theta0, omega0, limits, weights, lat0, False, single)
        found.append((path_cost(tr, cmap, weights).c_path, tr, inf))
    except ValueError:  # no pause-free lattice path
        pass
    d_omega = make_lattice(dt, limits, 0.0, speed_steps, None, m_max, cmap.n_angles).d_omega
    sub = ConfigurationMap.from_array(cmap.values[:, 1:], dt, meta=dict(cmap.meta))
    reach = limits.accel_max * dt
    for q in range(math.ceil((omega0 - reach) / d_omega - 1e-9), math.floor((omega0 + reach) / d_omega + 1e-9) + 1):
        omega1 = q * d_omega
        if abs(omega1) > limits.omega_max * (1 + 1e-12):
            continue
        a0 = (omega1 - omega0) / dt
        theta1 = float(step(theta0, omega0, a0, dt)[0])
        try:
            lat = make_lattice(dt, limits, omega1, speed_steps, None, m_max, cmap.n_angles)
            tr, inf = _lattice_optimum(sub, theta1, omega1, limits, weights, lat, True, single)
        except ValueError:  # location 1 black there, or no lattice path from it
            continue
        keep(np.r_[a0, tr.accel], {k + 1: float(tr.theta[k + 1]) for k in tr.pauses}, inf,
             dict(accel=a0, omega1=omega1))
    # a pause right away: the table stops and turns to any angle of location 1, the scan resumes at rest
    lat = make_lattice(dt, limits, 0.0, speed_steps, None, m_max, cmap.n_angles)
    turn = np.minimum(np.arange(lat.n_theta), lat.n_theta - np.arange(lat.n_theta)) * lat.d_theta
    land = weights.k_w * omega0 ** 2 + pause_cost(turn, weights)
    try:
        tr, inf = _lattice_optimum(sub, theta0, 0.0, limits, weights, lat, True, single, rest_start=land)
    except ValueError:
        tr = None
    if tr is not None:
        shift = theta0 + _short_turn(tr.theta[0], theta0) - tr.theta[0]  # land the short way round
        keep(np.r_[0.0, tr.accel], {0: float(tr.theta[0] + shift)} | {k + 1: float(tr.theta[k + 1] + shift)
                                                                      for k in tr.pauses}, inf, dict(pause=True))
    if not found:
        raise ValueError("no lattice path crosses the map from this moving start, with or without pauses: "
                         "the table cannot avoid black within its limits")
    cost, traj, info = min(found, key=lambda f: f[0])
    info = dict(info, lattice_time=time.perf_counter() - t_start, lead_in_candidates=len(found))
    return traj, info


def plan_optimal(cmap, theta0: float = 0.0, omega0: float = 0.0, limits: TableLimits | None = None,
                 weights: CostWeights | None = None, speed_steps: int = 15, n_theta: int | None = None,
                 m_max: int | None = None, pauses: bool = True, refine: bool = True,
                 policy_start: bool = True, lower_bound: bool = False, single: bool | None = None,
                 fine_start: int = 2, planner_starts: bool = True) -> TableTrajectory:
    """The minimum-cost trajectory on the state lattice (exact DP, pause edges
    included unless ``pauses=False``), then, with ``refine``, its refinement in
    continuous accelerations (``planning.refine``; with ``policy_start`` the
    closed-loop policy's rollout is refined too, and with ``fine_start`` > 1 the
    lattice optimum on a lattice that many times finer (if it has at most
    FINE_START_NODES nodes), the cheapest result kept: the refinement is local to a
    corridor, and a finer lattice's path is often a better start; with ``planner_starts``
    Ray Shooting's plans, the paper's and with the cost-to-go option, are refined too,
    so the optimum is never above them), and with ``lower_bound`` a certified lower
    bound of the continuous problem (``planning.lower_bound``).  So the result is
    the exact lattice optimum improved continuously, *not* a proven continuous
    optimum; ``lower_bound`` measures how far from one it can be at most.

    Raises ValueError on bad input (see ``check_start``) and when no lattice path
    crosses the map.  ``info``: ``lattice``, ``lattice_cost`` (the exact lattice
    optimum), ``lattice_trajectory``, ``refined_cost``, ``lower_bound`` (if asked),
    ``pauses_possible``, and the times.
    """
    limits = limits or TableLimits()
    weights = weights or CostWeights()
    theta0, omega0 = float(theta0), float(omega0)
    check_start(cmap, theta0, omega0, limits)
    t_start = time.perf_counter()
    lat = make_lattice(cmap.dt, limits, omega0, speed_steps, n_theta, m_max, cmap.n_angles)
    if pauses and _rest_index(lat) < 0 and n_theta is None and cmap.n_locations > 2:
        traj, info = _lead_in_optimum(cmap, theta0, omega0, limits, weights, lat, speed_steps, m_max, single)
    else:
        traj, info = _lattice_optimum(cmap, theta0, omega0, limits, weights, lat, pauses, single)
    refined_cost = path_cost(traj, cmap, weights).c_path
    if refine:
        from scancell.planning.refine import refine_plan

        t_refine = time.perf_counter()
        starts = {"lattice": traj}
        if policy_start:
            # A second corridor: the closed-loop policy's rollout (cost-to-go on a
            # coarser lattice, continuous actions) sometimes finds a cheaper one.
            # Only a start: when its tables do not fit, the optimum goes on without it.
            from scancell.planning.optimal_policy import plan_policy

            try:
                starts["policy"] = plan_policy(cmap, theta0, omega0, limits, weights)
            except ValueError as err:
                info["policy_start_skipped"] = str(err)
        if fine_start > 1 and n_theta is None:
            fine = make_lattice(cmap.dt, limits, omega0, speed_steps * fine_start, None, m_max, cmap.n_angles)
            if fine.n_nodes(cmap.n_locations) <= FINE_START_NODES:
                starts["fine_lattice"] = plan_optimal(cmap, theta0, omega0, limits, weights, speed_steps * fine_start,
                                                      m_max=m_max, pauses=pauses, refine=False)
        refined = {name: refine_plan(tr, cmap, limits, weights) for name, tr in starts.items()}
        costs = {name: path_cost(tr, cmap, weights).c_path for name, tr in refined.items()}
        if planner_starts:
            # Ray Shooting's plans: refined only when they come near the best so far
            # (the refinement never raises a cost, so the optimum stays below them)
            from scancell.planning.ray_shooting import VALUE_PARAMS, plan_ray_shooting

            for name, params in (("ray_shooting", None), ("ray_shooting+value", VALUE_PARAMS)):
                try:
                    rs = plan_ray_shooting(cmap, theta0, omega0, limits, weights, params)
                except ValueError as err:
                    info[f"{name}_start_skipped"] = str(err)
                    continue
                if path_cost(rs, cmap, weights).c_path < PLANNER_START_MARGIN * min(costs.values()):
                    refined[name] = refine_plan(rs, cmap, limits, weights)
                    costs[name] = path_cost(refined[name], cmap, weights).c_path
        best = min(costs, key=costs.get)
        traj = refined[best]
        traj.planner = "optimum_refined"
        refined_cost = costs[best]
        info.update(refine=traj.info["refine"], refine_time=time.perf_counter() - t_refine, refined_from=best,
                    refined_costs=costs)
    info.update(refined_cost=refined_cost)
    if lower_bound:
        from scancell.planning.lower_bound import continuous_lower_bound

        info.update(lower_bound=continuous_lower_bound(cmap, theta0, omega0, limits, weights))
    traj.info = dict(info, time=time.perf_counter() - t_start)
    return traj


def _short_turn(target, theta):
    """The turn from ``theta`` to angle ``target`` the short way round (at most pi)."""
    return (target - theta + math.pi) % math.tau - math.pi


def _integrate_with_landings(theta0, omega0, accel, dt, lat: Lattice, landing: dict) -> TableTrajectory:
    """Eq. 3-4 with pauses that land on lattice angle nodes; each landing angle is the
    representative nearest the angle the pause starts from (the shortest turn)."""
    pause_thetas = {}
    traj = TableTrajectory.integrate(theta0, omega0, accel, dt)
    for k in sorted(landing):
        t = k + 1
        node = theta0 + lat.omega0 * t * lat.dt + landing[k] * lat.d_theta
        pause_thetas[k] = float(traj.theta[k] + _short_turn(node, traj.theta[k]))
        traj = TableTrajectory.integrate(theta0, omega0, accel, dt, pause_thetas)
    return traj


@dataclass
class CostToGo:
    """The backward DP of a map on a lattice in natural coordinates (angle origin 0,
    speeds multiples of d_omega, rest included): ``V[t, q, u]`` (float32) is the
    cheapest cost from table angle u*d_theta at speed speeds[q] at location t to the
    end, not counting location t's own grey cost; inf where no path exists.
    ``landing[t, u]``: the cost of resuming at rest at angle u of location t
    (node cost + V), used to price a pause into layer t."""

    lattice: Lattice
    V: np.ndarray
    node_cost: np.ndarray
    time: float

    @property
    def nbytes(self) -> int:
        return int(self.V.nbytes + self.node_cost.nbytes)


def cost_to_go(cmap, limits: TableLimits | None = None, weights: CostWeights | None = None,
               speed_steps: int = 10, n_theta: int | None = None, m_max: int | None = None,
               pauses: bool = True) -> CostToGo:
    """V_j(theta, omega) for every location (see ``CostToGo``); memory
    4*L*S*N bytes (float32) plus the node costs (float32)."""
    limits = limits or TableLimits()
    weights = weights or CostWeights()
    t0 = time.perf_counter()
    lat = make_lattice(cmap.dt, limits, 0.0, speed_steps, n_theta, m_max, cmap.n_angles)
    node_cost = _node_costs(cmap, 0.0, lat)
    speed_cost = step_costs(0.0, lat.speeds, weights)
    accel_cost = step_costs(lat.accels, 0.0, weights)
    V = np.empty((cmap.n_locations, lat.n_speeds, lat.n_theta), dtype=np.float32)
    rest = _rest_index(lat) if pauses else -1
    _backward(node_cost, speed_cost, accel_cost, lat.q_min, lat.m_max, rest, weights.c_pause,
              weights.c_turn * lat.d_theta, V)
    return CostToGo(lattice=lat, V=V, node_cost=node_cost.astype(np.float32), time=time.perf_counter() - t0)


def lattice_graph(cmap, theta0: float, lat: Lattice, weights: CostWeights | None = None, pauses: bool = True):
    """The same lattice as an explicit directed graph (natural coordinates), for
    scipy's Dijkstra.  Node id = (t*S + q_index)*N + u.  Pause edges go through one
    ring of N "turning" nodes per layer (node -> ring(u): k_w*omega^2 + c_pause;
    ring(u) <-> ring(u+-1): c_turn * d_theta; ring(u) -> rest node (t+1, u): its grey
    cost; with c_turn = 0 one hub per layer instead), so the graph prices a pause as
    ``cost.pause_cost`` does.  Returns (csr,
    source, start_cost): the optimum is start_cost + min over the last layer."""
    import scipy.sparse as sp

    weights = weights or CostWeights()
    N, S, M = lat.n_theta, lat.n_speeds, lat.m_max
    n_layers = cmap.n_locations
    node_cost = _node_costs(cmap, theta0, lat)
    speed_cost = step_costs(0.0, lat.speeds, weights)
    accel_cost = step_costs(lat.accels, 0.0, weights)
    q = np.arange(lat.q_min, lat.q_max + 1)
    u = np.arange(N)
    rest = _rest_index(lat) if pauses else -1
    n_lattice = n_layers * S * N
    rows, cols, vals = [], [], []

    def edges(src, dst, w):
        keep = np.isfinite(w)
        rows.append(np.broadcast_to(src, w.shape)[keep])
        cols.append(np.broadcast_to(dst, w.shape)[keep])
        vals.append(w[keep])

    for t in range(n_layers - 1):
        for m in range(-M, M + 1):
            qi = np.arange(max(0, -m), min(S, S - m))  # sources whose q + m stays in range
            if qi.size == 0:
                continue
            uu = np.broadcast_to(u[None, :], (qi.size, N))
            u_next = (uu + 2 * q[qi][:, None] + m) % N
            w = node_cost[t + 1][u_next] + speed_cost[qi][:, None] + accel_cost[m + M]
            edges((t * S + qi[:, None]) * N + uu, ((t + 1) * S + (qi[:, None] + m)) * N + u_next, w)
        if rest >= 0:
            # free turns: one hub per layer (ring node u = 0) reaches every landing angle
            ring = n_lattice + t * N + (u if weights.c_turn > 0 else 0 * u)
            for qs in range(S):
                edges((t * S + qs) * N + u, ring, np.full(N, speed_cost[qs] + weights.c_pause))
            if weights.c_turn > 0:
                turn = np.full(N, weights.c_turn * lat.d_theta)
                edges(ring, n_lattice + t * N + (u + 1) % N, turn)
                edges(ring, n_lattice + t * N + (u - 1) % N, turn)
            edges(ring, ((t + 1) * S + rest) * N + u, node_cost[t + 1].copy())
    n_nodes = n_lattice + n_layers * N
    graph = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_nodes, n_nodes))
    source = (0 * S + (-lat.q_min)) * N + 0
    return graph, source, float(node_cost[0, 0])


def dijkstra_optimum(cmap, theta0: float, lat: Lattice, weights: CostWeights | None = None, graph=None,
                     pauses: bool = True):
    """Optimal cost by scipy.sparse.csgraph.dijkstra on ``lattice_graph`` (reference)."""
    from scipy.sparse.csgraph import dijkstra

    if graph is None:
        graph = lattice_graph(cmap, theta0, lat, weights, pauses)
    csr, source, start_cost = graph
    dist = dijkstra(csr, directed=True, indices=source)
    n_layers = cmap.n_locations
    last = dist[(n_layers - 1) * lat.n_speeds * lat.n_theta: n_layers * lat.n_speeds * lat.n_theta]
    return start_cost + float(np.min(last))


class PauseLandings:
    """What a pause costs from the cost-to-go tables: resuming at rest at angle node u
    of location j costs node_cost[j, u] + V[j, rest, u]; the pause itself is priced by
    ``cost.pause_cost`` (and its step's k_w*omega^2).  Used by the policy and by Ray
    Shooting's terminal-value option to pause where V says so."""

    def __init__(self, tables: CostToGo, weights: CostWeights, no_path: float = 1e7):
        self.tables, self.weights = tables, weights
        rest = -tables.lattice.q_min
        # no path from a node: a large finite cost (V is clipped); a node on black: inf, never a landing
        self.landing = (tables.node_cost.astype(np.float64)
                        + np.minimum(tables.V[:, rest, :], no_path).astype(np.float64))  # (L, N)
        self.best = np.argmin(self.landing, axis=1)
        self._nodes = np.arange(tables.lattice.n_theta) * tables.lattice.d_theta

    @property
    def nbytes(self) -> int:
        return int(self.landing.nbytes + self.best.nbytes)

    def option(self, k: int, theta: float, omega: float) -> tuple[float, float]:
        """(cost to the end, landing angle) of pausing after location k; inf when no
        lattice node of location k + 1 is in range."""
        w = self.weights
        land = self.landing[k + 1]
        if w.c_turn > 0.0:
            turn = _short_turn(self._nodes, theta)
            total = land + pause_cost(turn, w)
            u = int(np.argmin(total))
            c = float(total[u])
        else:
            u = int(self.best[k + 1])
            c = float(land[u] + pause_cost(0.0, w))
        target = theta + _short_turn(self._nodes[u], theta)
        return c + w.k_w * omega * omega, target


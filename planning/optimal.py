"""The exact optimum of the discretized planning problem (docs/system.md, Eq. 8).

Discretization: a **consistent state lattice**.  Snapping each step's motion to the
nearest angle cell (the plain reading of Eq. 8) gives paths that disagree with their
own accelerations; here every lattice edge *is* an exact Eq. 3-4 step:

    speed      omega = omega0 + q * d_omega                 (q integer)
    accel      a     = m * d_omega / dt,  |m| <= m_max      (m integer)
    angle      theta = theta0 + omega0 * t * dt + u * d_theta,  d_theta = d_omega * dt / 2

so a step (u, q) --m--> (u + 2q + m, q + m) lands on a node (u mod n_theta wraps).
The returned trajectory is rebuilt from the chosen accelerations with
``TableTrajectory.integrate`` and scored by ``path_cost``; its cost is the DP optimum.

What it costs in resolution: d_theta, d_omega and the acceleration step d_omega/dt
are tied.  With the default limits (30 deg/s, 60 deg/s^2, dt = 0.1 s) and
``speed_steps=15``: d_omega = 2 deg/s, d_theta = 0.1 deg (3600 angle nodes),
accelerations in steps of 20 deg/s^2 (7 levels).  The angle lattice is finer than
any map; the coarse part is the acceleration, so a planner with continuous
accelerations can undercut the lattice optimum by a few % when k_a is large;
``refine`` (on by default) removes most of that with the smoothing pass, which
keeps the trajectory exact, off black and within the limits (docs/planners.md).

Solver: the graph is layered in time, so dynamic programming layer by layer is
Dijkstra's optimum.  In sheared coordinates phi = u - 2*q*t the edge of
acceleration m moves phi by -m*(2t+1) whatever q is, so one layer is 2*m_max+1
shifted minima of the whole (speed, angle) array.  The cost-to-come of every layer
is kept (float64, or float32 above a memory budget) and the path is backtracked by
re-deriving each step's best predecessor.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from scancell.planning.cost import step_costs
from scancell.planning.smoothing import smooth
from scancell.planning.table_trajectory import CostWeights, TableLimits, TableTrajectory, check_start

try:  # the layer recursion as compiled loops: ~3-5x the numpy form (bench/planners.py)
    import numba
except ImportError:  # pragma: no cover
    numba = None

# Refinement: the lattice's accelerations come in steps of d_omega/dt (20 deg/s^2 by
# default), which a planner with continuous accelerations can undercut by a few %.
# The smoothing pass (windows of +-3..30 steps) spreads them out without moving the
# path outside each window or raising the cost: measured, it closes that gap.
REFINE_WINDOWS = (3, 8, 15, 30)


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
                 n_theta: int | None = None, m_max: int | None = None) -> Lattice:
    """The lattice with about ``speed_steps`` speed cells from 0 to omega_max (d_omega
    rounded down so n_theta is whole), or with ``n_theta`` angle nodes if given.
    ``m_max`` defaults to the most acceleration steps within accel_max."""
    if n_theta is None:
        if speed_steps < 1:
            raise ValueError(f"speed_steps must be >= 1, got {speed_steps}")
        n_theta = math.ceil(2.0 * math.tau / (limits.omega_max / speed_steps * dt) - 1e-9)
    d_omega = 2.0 * (math.tau / n_theta) / dt
    eps = 1e-9
    q_min = math.ceil((-limits.omega_max - omega0) / d_omega - eps)
    q_max = math.floor((limits.omega_max - omega0) / d_omega + eps)
    m_fit = math.floor(limits.accel_max * dt / d_omega + eps)
    m_max = m_fit if m_max is None else min(m_max, m_fit)
    if m_max < 1 or q_max < q_min:
        raise ValueError(f"lattice too coarse for the limits: speed step {d_omega:g} rad/s against "
                         f"omega_max {limits.omega_max:g} and accel_max*dt {limits.accel_max * dt:g}; "
                         "use more speed_steps / angle nodes")
    return Lattice(n_theta=int(n_theta), dt=float(dt), q_min=q_min, q_max=q_max, m_max=m_max, omega0=float(omega0))


def _node_costs(cmap, theta0: float, lat: Lattice) -> np.ndarray:
    """(n_layers, n_theta): grey cost 1 - f of every lattice angle, inf on black."""
    t = np.arange(cmap.n_locations)
    theta = theta0 + lat.omega0 * t[:, None] * lat.dt + np.arange(lat.n_theta)[None, :] * lat.d_theta
    ok = cmap.inrange(theta, t[:, None])
    return np.where(ok, 1.0 - cmap.lookup(theta, t[:, None]), np.inf)


def _dp_layers_numpy(node_cost, speed_cost, accel_cost, q, M, cost_to_come):
    """Fill cost_to_come[1:] layer by layer (sheared coordinates, see the module)."""
    n_layers, S, N = cost_to_come.shape
    phi = np.arange(N)
    D = cost_to_come[0].astype(float)
    doubled = np.empty((S, 2 * N))
    tmp = np.empty((S, N))
    for t in range(n_layers - 1):
        np.add(D, speed_cost[:, None], out=doubled[:, :N])
        doubled[:, N:] = doubled[:, :N]
        best = np.full((S, N), np.inf)
        for m in range(-M, M + 1):
            r = (m * (2 * t + 1)) % N
            lo, hi = max(0, m), S + min(0, m)  # target speed rows; sources are rows - m
            if hi <= lo:
                continue
            out = tmp[lo:hi]
            np.add(doubled[lo - m : hi - m, r : r + N], accel_cost[m + M], out=out)
            np.minimum(best[lo:hi], out, out=best[lo:hi])
        u = (phi[None, :] + 2 * q[:, None] * (t + 1)) % N
        best += node_cost[t + 1][u]
        D = best
        cost_to_come[t + 1] = D


if numba is not None:

    @numba.njit(cache=True)
    def _dp_layers_numba(node_cost, speed_cost, accel_cost, q_min, M, cost_to_come):
        """The same recursion as _dp_layers_numpy, as loops; skips unreachable speed rows."""
        n_layers, S, N = cost_to_come.shape
        D = np.empty((S, N))
        B = np.empty((S, N))
        D[:, :] = cost_to_come[0]
        for t in range(n_layers - 1):
            B[:, :] = np.inf
            for qs in range(S):
                row = D[qs]
                if row.min() == np.inf:  # unreachable speed (early layers)
                    continue
                for m in range(-M, M + 1):
                    qd = qs + m
                    if qd < 0 or qd >= S:
                        continue
                    c = speed_cost[qs] + accel_cost[m + M]
                    r = (m * (2 * t + 1)) % N
                    dst = B[qd]
                    for ph in range(N - r):
                        v = row[ph + r] + c
                        if v < dst[ph]:
                            dst[ph] = v
                    for ph in range(N - r, N):
                        v = row[ph + r - N] + c
                        if v < dst[ph]:
                            dst[ph] = v
            for qd in range(S):
                off = (2 * (q_min + qd) * (t + 1)) % N
                for ph in range(N):
                    u = ph + off
                    if u >= N:
                        u -= N
                    B[qd, ph] += node_cost[t + 1, u]
            D, B = B, D
            cost_to_come[t + 1] = D


def plan_optimal(cmap, theta0: float = 0.0, omega0: float = 0.0, limits: TableLimits | None = None,
                 weights: CostWeights | None = None, speed_steps: int = 15, n_theta: int | None = None,
                 m_max: int | None = None, memory_budget: float = 512e6, refine: bool = True,
                 use_numba: bool = True) -> TableTrajectory:
    """The minimum-cost pause-free trajectory on the state lattice (exact DP), then,
    with ``refine``, the continuous refinement of ``REFINE_WINDOWS``.

    Raises ValueError on bad input (see ``check_start``) and when no pause-free
    lattice path crosses the map.  ``info`` holds the lattice, the DP cost
    (``dp_cost``, the exact lattice optimum), the lattice trajectory and the times.
    """
    limits = limits or TableLimits()
    weights = weights or CostWeights()
    theta0, omega0 = float(theta0), float(omega0)
    check_start(cmap, theta0, omega0, limits)
    t_start = time.perf_counter()
    lat = make_lattice(cmap.dt, limits, omega0, speed_steps, n_theta, m_max)
    n_layers = cmap.n_locations
    N, S, M = lat.n_theta, lat.n_speeds, lat.m_max
    node_cost = _node_costs(cmap, theta0, lat)
    q = np.arange(lat.q_min, lat.q_max + 1)
    speed_cost = step_costs(0.0, lat.speeds, weights)  # k_w*omega^2 of the source speed
    accel_cost = step_costs(lat.accels, 0.0, weights)  # k_a*a^2, index m + M

    dtype = np.float64 if n_layers * N * S * 8 <= memory_budget else np.float32
    cost_to_come = np.empty((n_layers, S, N), dtype=dtype)
    cost_to_come[0] = np.inf
    cost_to_come[0, -lat.q_min, 0] = node_cost[0, 0]  # start: u = 0, q = 0 -> phi = 0
    if use_numba and numba is not None:
        _dp_layers_numba(node_cost, speed_cost, accel_cost, lat.q_min, M, cost_to_come)
    else:
        _dp_layers_numpy(node_cost, speed_cost, accel_cost, q, M, cost_to_come)

    final = cost_to_come[-1]
    if not np.isfinite(final).any():
        raise ValueError("no pause-free path crosses the map on this lattice (the table cannot avoid black "
                         "within its limits); use a planner with pauses (Ray Shooting / Algorithm 1)")
    qi, ph = np.unravel_index(int(np.argmin(final)), final.shape)
    ms = np.empty(n_layers - 1, dtype=np.int64)
    m_range = np.arange(-M, M + 1)
    for t in range(n_layers - 1, 0, -1):
        src_q = qi - m_range
        src_phi = (ph + m_range * (2 * t - 1)) % N
        valid = (src_q >= 0) & (src_q < S)
        cand = np.full(m_range.shape, np.inf)
        sq = src_q[valid]
        cand[valid] = cost_to_come[t - 1][sq, src_phi[valid]] + speed_cost[sq] + accel_cost[valid]
        k = int(np.argmin(cand))
        ms[t - 1] = m_range[k]
        qi, ph = src_q[k], src_phi[k]
    accel = ms * (lat.d_omega / lat.dt)
    elapsed = time.perf_counter() - t_start
    traj = TableTrajectory.integrate(theta0, omega0, accel, cmap.dt, planner="optimal")
    info = dict(lattice=lat, dp_cost=float(final.min()), dp_time=elapsed, nodes=lat.n_nodes(n_layers),
                store_dtype=np.dtype(dtype).name, lattice_trajectory=traj)
    if refine:
        traj = smooth(traj, cmap, limits, weights, half_windows=REFINE_WINDOWS)
        traj.planner = "optimal"
    traj.info = dict(info, time=time.perf_counter() - t_start)
    return traj


def lattice_graph(cmap, theta0: float, lat: Lattice, weights: CostWeights | None = None):
    """The same lattice as an explicit directed graph (natural coordinates), for
    scipy's Dijkstra.  Node id = (t*S + q_index)*N + u.  Returns (csr, source,
    start_cost): the optimum is start_cost + min over the last layer's distances."""
    import scipy.sparse as sp

    weights = weights or CostWeights()
    N, S, M = lat.n_theta, lat.n_speeds, lat.m_max
    n_layers = cmap.n_locations
    node_cost = _node_costs(cmap, theta0, lat)
    speed_cost = step_costs(0.0, lat.speeds, weights)
    accel_cost = step_costs(lat.accels, 0.0, weights)
    q = np.arange(lat.q_min, lat.q_max + 1)
    u = np.arange(N)
    rows, cols, vals = [], [], []
    for t in range(n_layers - 1):
        for m in range(-M, M + 1):
            qi = np.arange(max(0, -m), min(S, S - m))  # sources whose q + m stays in range
            if qi.size == 0:
                continue
            uu = np.broadcast_to(u[None, :], (qi.size, N))
            u_next = (uu + 2 * q[qi][:, None] + m) % N
            w = node_cost[t + 1][u_next] + speed_cost[qi][:, None] + accel_cost[m + M]
            keep = np.isfinite(w)
            src = (t * S + qi[:, None]) * N + uu
            dst = ((t + 1) * S + (qi[:, None] + m)) * N + u_next
            rows.append(src[keep])
            cols.append(dst[keep])
            vals.append(w[keep])
    n_nodes = n_layers * S * N
    rows = np.concatenate(rows)
    graph = sp.csr_matrix((np.concatenate(vals), (rows, np.concatenate(cols))), shape=(n_nodes, n_nodes))
    source = (0 * S + (-lat.q_min)) * N + 0
    return graph, source, float(node_cost[0, 0])


def dijkstra_optimum(cmap, theta0: float, lat: Lattice, weights: CostWeights | None = None, graph=None):
    """Optimal cost by scipy.sparse.csgraph.dijkstra on ``lattice_graph`` (reference)."""
    from scipy.sparse.csgraph import dijkstra

    if graph is None:
        graph = lattice_graph(cmap, theta0, lat, weights)
    csr, source, start_cost = graph
    dist = dijkstra(csr, directed=True, indices=source)
    n_last = lat.n_theta * lat.n_speeds
    return start_cost + float(np.min(dist[-n_last:]))

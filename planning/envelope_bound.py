"""A lower bound from the corridor and a convex relaxation together.

The cell relaxation of ``lower_bound`` is exact to the bin on the grey term and on
the topology (which way round an obstacle, where to pause) but loses on the
acceleration (a step may change speed by up to two bins for free).  A convex QP in
theta, omega and a is exact on the acceleration, the speed and Eq. 3-4, but cannot
hold the grey term, which is not convex.  Here the two are combined:

1. The corridor branch-and-bound (``corridor_lower_bound``) with the incumbent's cost
   U: every continuous plan cheaper than U lies in the live cells of its last level
   (the survivors: forward + backward relaxed value <= U).
2. Split the plans by their pause steps, in order (a tree): the set "pause steps
   before s are exactly Q" is the plans with no pause from s on (pattern Q, step 3)
   and, for each t >= s, the set "pause steps before t + 1 are exactly Q + {t}".
   One forward pass of the last level's relaxation that follows Q from s prices each
   of those sets (its cost-to-come with a pause at t, plus the level's backward
   value: ``_follow``), so only the sets priced below U are opened.  A counted
   relaxation (``_count_bounds``: a layer per number of pauses) says first which
   numbers of pauses can be below U at all; where one more pause cannot, a pattern's
   set is its QP alone.  (``deviation_bound``, the first form: one pass that follows
   the incumbent's pauses P and prices every plan that leaves them.)
3. Plans with exactly the pauses P in the corridor: per location the live cells give
   an angle interval (unwrapped along the plan, one interval per location: the hull
   of the live bins reachable from the previous interval) and a speed interval.  On
   them a convex QP: Eq. 3-4 as equalities (none across a pause; a pause holds
   a = 0 and lands at rest), the limits and the intervals as bounds, and the grey
   term 1 - f(theta_j, j) replaced by its *convex envelope* over the interval (the
   lower convex hull of the interpolant's breakpoints on the in-range part of the
   interval, as an epigraph t_j >= each hull line).  Every such plan is feasible
   there and the envelope is <= the grey term, so the QP's optimum is below its cost.
   A turn cost (c_turn > 0) is left out of the QP (it is >= 0: still a bound).
4. The QP solver's figure is no certificate.  The bound is the Lagrangian dual
   function at the solver's multipliers y of the equalities, evaluated exactly:
   with the equalities dualized the rest separates per variable (a 1-D quadratic on
   an interval; the envelope plus a linear term, minimized at a hull vertex), and by
   weak duality it is <= the QP's optimum for *any* y (``dual_value``).

(Where the corridor pruned at a target T below U, every plan cheaper than T lies in
its survivors, and T takes U's place in what follows.)
So the lowest open set (a QP box or a set of patterns not yet opened), or U when
every set is priced at U or above, is a lower bound on the continuous optimum;
``plan_lower_bound`` reports the largest of its bounds.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from scancell.planning.lower_bound import (_add_grey, _pause_in, _pause_out, _relax_rows, _round_down32,
                                           _turn_transform)
from scancell.planning.configuration_map import map_values
from scancell.planning.table_trajectory import CostWeights, TableLimits

_SAFETY = 1e-9  # relative allowance for floating-point rounding taken off every certified figure
ARRIVAL_BYTES = 1.5e9  # the most the open pattern sets keep of their start values (beyond: not opened)


@numba.njit(cache=True)
def _live_union(s, n, N, mask, row_lo, row_hi):
    """Per location t: mask[t, i] = some speed row's survivor arc holds angle bin i;
    row_lo/row_hi = the first/last speed row with a survivor (-1: none)."""
    L, S = s.shape
    for t in range(L):
        row_lo[t] = -1
        row_hi[t] = -1
        for b in range(S):
            if n[t, b] > 0:
                if row_lo[t] < 0:
                    row_lo[t] = b
                row_hi[t] = b
                for k in range(n[t, b]):
                    i = s[t, b] + k
                    if i >= N:
                        i -= N
                    mask[t, i] = True


def live_intervals(last: dict, theta0: float, dt: float, pauses=()):
    """Per location the unwrapped angle interval [th_lo, th_hi] and speed interval
    [om_lo, om_hi] holding every plan with pause steps ``pauses`` in the last level's
    survivors (None if there is none).  Location 0 is (theta0, omega0); after a motion
    step the interval is the hull of the live bins (closed) that the previous interval
    reaches with theta' - theta = (omega + omega')*dt/2 over the two speed intervals;
    after a pause, the shortest arc holding the location's live bins (any copy of it:
    the map wraps, so a plan turned by 2*pi costs the same)."""
    S, N, h = last["S"], last["N"], last["h"]
    s, n = last["surv_s"], last["surv_n"]
    L = s.shape[0]
    mask = np.zeros((L, N), dtype=bool)
    row_lo = np.empty(L, dtype=np.int64)
    row_hi = np.empty(L, dtype=np.int64)
    _live_union(s, n, N, mask, row_lo, row_hi)
    if (row_lo < 0).any():
        return None
    om_lo = last["lo_w"][row_lo].copy()
    om_hi = last["hi_w"][row_hi].copy()
    om_lo[0] = om_hi[0] = last["omega0"]
    pause_set = set(int(k) for k in pauses)
    for k in pause_set:
        om_lo[k + 1] = max(om_lo[k + 1], 0.0)
        om_hi[k + 1] = min(om_hi[k + 1], 0.0)
        if om_lo[k + 1] > om_hi[k + 1]:
            return None
    th_lo = np.empty(L)
    th_hi = np.empty(L)
    th_lo[0] = th_hi[0] = theta0
    for t in range(L - 1):
        live = mask[t + 1]
        if t in pause_set:
            idx = np.flatnonzero(live)
            gaps = np.diff(np.r_[idx, idx[0] + N])  # gap after each live bin, the wrap included
            g = int(np.argmax(gaps))
            first = idx[(g + 1) % idx.size]
            width = N - int(gaps[g]) + 1  # bins from first to the last live bin, wrapping
            lo = first * h
            # the copy nearest the previous angle (any copy is as good)
            lo += math.tau * round((th_lo[t] - lo) / math.tau)
            th_lo[t + 1], th_hi[t + 1] = lo, lo + width * h
            continue
        w_lo = th_lo[t] + (om_lo[t] + om_lo[t + 1]) * dt / 2.0
        w_hi = th_hi[t] + (om_hi[t] + om_hi[t + 1]) * dt / 2.0
        i_lo, i_hi = int(math.floor(w_lo / h)) - 1, int(math.floor(w_hi / h))  # closed bins: one touching w_lo too
        ids = np.arange(i_lo, i_hi + 1)
        ok = ids[live[ids % N]]
        if ok.size == 0:
            return None
        th_lo[t + 1] = max(w_lo, ok[0] * h)
        th_hi[t + 1] = min(w_hi, (ok[-1] + 1) * h)
    return th_lo, th_hi, om_lo, om_hi


def _lower_hull(x, y):
    """Vertices of the lower convex hull of points sorted by x (monotone chain)."""
    hx, hy = [], []
    for px, py in zip(x, y):
        while len(hx) >= 2 and (hx[-1] - hx[-2]) * (py - hy[-2]) - (hy[-1] - hy[-2]) * (px - hx[-2]) <= 0.0:
            hx.pop()
            hy.pop()
        hx.append(px)
        hy.append(py)
    return np.array(hx), np.array(hy)


def grey_envelope(cmap, j: int, lo: float, hi: float):
    """The convex envelope of the grey term 1 - f(theta, j) over the in-range part of
    [lo, hi] (unwrapped radians): the vertices (x, y) of the lower convex hull of the
    interpolant's values at the interval's ends, the cells' angles and the half-cell
    boundaries of the black rule, where those points are in range (or on the boundary
    of an in-range half cell).  f is linear between consecutive such points on each
    in-range piece, so the hull is <= the grey term wherever a plan can be.  None if
    no point of [lo, hi] is in range."""
    d, A = cmap.d_theta, cmap.n_angles
    v = cmap.values[:, j]
    c0, c1 = math.ceil(lo / d - 0.5), math.floor(hi / d + 0.5)
    cells = np.arange(c0 - 1, c1 + 2)
    xs = np.concatenate([[lo, hi], cells * d, (cells + 0.5) * d])
    xs = np.unique(xs[(xs >= lo) & (xs <= hi)])
    u = xs / d
    near_lo = np.floor(u + 0.5)  # nearest cell; a half-cell boundary touches both neighbours
    on_half = np.abs(u - np.floor(u) - 0.5) < 1e-12
    ok = v[near_lo.astype(np.int64) % A] > 0.0
    ok |= on_half & (v[(near_lo.astype(np.int64) - 1) % A] > 0.0)
    if not ok.any():
        return None
    xs = xs[ok]
    f = map_values(cmap.values, d, xs, j, black_rule=False)  # the in-range side's limit at a range edge
    return _lower_hull(xs, 1.0 - f)


def _level_start(last: dict):
    """The last level's cost-to-come at location 0 (its start cells)."""
    return np.repeat(1.0 - last["f0"] + last["mu"][0] * last["omega0"] + last["cst"][0], last["n_arc"][0])


def _level_step(last: dict, t: int, F, E):
    """One step of the last level's forward relaxation from the cost-to-come F at
    location t: (moved, paused), the cost-to-come at t + 1 by a motion and by a pause
    (inf where none; no grey added).  E: scratch, one float per angle bin."""
    N, S = last["N"], last["S"]
    s_arc, n_arc, offs = last["s_arc"], last["n_arc"], last["offs"]
    mu, cst = last["mu"], last["cst"]
    moved = np.empty(int(n_arc[t + 1].sum()))
    _relax_rows(F, offs[t], s_arc[t], n_arc[t], moved, offs[t + 1], s_arc[t + 1], n_arc[t + 1], N,
                last["allowed"], last["o_lo"], last["o_hi"], last["lo_w"], last["hi_w"], last["A"], last["C"],
                mu[t], mu[t + 1], cst[t], cst[t + 1], last["low_F"][t], last["low_G"][t + 1], last["limit"], False)
    paused = np.full(moved.size, np.inf)
    if last["pauses"]:
        _pause_in(F, offs[t], s_arc[t], n_arc[t], N, last["pause_add"][t], np.ones(S, dtype=bool), E)
        _turn_transform(E, last["turn_bin"])
        _pause_out(paused, offs[t + 1], s_arc[t + 1], n_arc[t + 1], N, last["land_add"][t + 1], last["rest"], E)
    return moved, paused


def _to_go(last: dict, t: int, grey: bool):
    """The last level's cost-to-go at location t (float64), with the grey of t if ``grey``."""
    base, n_arc = last["base"], last["n_arc"]
    G = last["Bs"][base[t]:base[t + 1]].astype(np.float64)
    if grey:
        _add_grey(G, last["offs"][t], last["s_arc"][t], n_arc[t], last["N"], last["grey"][t])
    return G


def _follow(cmap, last: dict, pause_set, t_from: int, F, limit: float, room=None):
    """The forward pass of the last level's relaxation that follows the pause steps
    ``pause_set`` from location ``t_from`` (``F``: the cost-to-come there, grey
    included; None at the start).  At each step the edge that leaves the pattern (a
    pause where it has none, a motion where it has one) is priced into the level's
    backward values: a bound on every plan that follows the pattern up to that step
    and leaves it there.  Returns [(t, bound, arrival)] for the steps whose bound is
    below ``limit``, arrival = the leaving edge's cost-to-come at t + 1 (grey not yet
    added): the start of the pass that follows the pattern with step t flipped.
    ``room``: [bytes] that the kept arrivals may still take (None: no limit); an
    arrival beyond it is None (its set is priced but cannot be opened)."""
    E = np.empty(last["N"])
    if F is None:
        t_from, F = 0, _level_start(last)
    out = []
    for t in range(t_from, cmap.n_locations - 1):
        moved, paused = _level_step(last, t, F, E)
        follow, leave = (paused, moved) if t in pause_set else (moved, paused)
        if leave.size:
            v = float((leave + _to_go(last, t + 1, True)).min())
            if v < limit:
                out.append((t, v, _keep(leave, room)))
        _add_grey(follow, last["offs"][t + 1], last["s_arc"][t + 1], last["n_arc"][t + 1], last["N"],
                  last["grey"][t + 1])
        F = follow
        if not (F.size and float((F + _to_go(last, t + 1, False)).min()) < limit):
            break  # every plan that follows the pattern to here costs limit or more, whatever it does next
    return out


def _keep(arrival, room):
    """arrival, or None when it does not fit in room[0] bytes (which it then takes)."""
    if room is None:
        return arrival
    if arrival.nbytes > room[0]:
        return None
    room[0] -= arrival.nbytes
    return arrival


def _count_bounds(cmap, last: dict, M: int, limit: float, room=None):
    """(c, first): c[m] = a lower bound on every plan with at least m pauses (m =
    0..M; inf where it is ``limit`` or more), by the last level's forward relaxation
    with the pauses counted (a layer per count, the last one for M or more; a layer
    whose every cell's cost-to-come + cost-to-go reaches ``limit`` is dropped), and
    ``first``: what ``_follow`` returns for the pause-free pattern (the plans whose
    first pause is at t, below ``limit``), which is the count-0 layer's pause edges
    (``room`` as there)."""
    L, N = cmap.n_locations, last["N"]
    E = np.empty(N)
    F = [_level_start(last)] + [None] * M  # None: no plan with that count below the limit
    first = []
    for t in range(L - 1):
        new = [None] * (M + 1)
        for m in range(M + 1):
            if F[m] is None:
                continue
            moved, paused = _level_step(last, t, F[m], E)
            new[m] = moved if new[m] is None else np.minimum(new[m], moved)
            if not last["pauses"]:
                continue
            if m == 0:
                v = float((paused + _to_go(last, t + 1, True)).min()) if paused.size else np.inf
                if v < limit:
                    first.append((t, v, _keep(paused.copy(), room)))
            k = min(m + 1, M)
            new[k] = paused if new[k] is None else np.minimum(new[k], paused)
        B = _to_go(last, t + 1, False)
        for m in range(M + 1):
            if new[m] is not None:
                _add_grey(new[m], last["offs"][t + 1], last["s_arc"][t + 1], last["n_arc"][t + 1], N,
                          last["grey"][t + 1])
                if not (new[m].size and float((new[m] + B).min()) < limit):
                    new[m] = None
        F = new
    end = np.repeat(last["end_add"], last["n_arc"][L - 1])
    exact = np.array([np.inf if f is None else float((f + end).min()) for f in F])
    return np.minimum.accumulate(exact[::-1])[::-1], first


def deviation_bound(cmap, last: dict, pauses=()) -> float:
    """A lower bound on every continuous plan cheaper than the corridor's incumbent
    whose pause steps are not exactly ``pauses`` (module docstring, step 2): a
    forward pass of the last level's relaxation that follows ``pauses``, and at each
    step the edge that leaves it (a pause where it has none, a motion where it has
    one) into the level's backward values.  inf when every such path is pruned."""
    pause_set = set(int(k) for k in pauses)
    if not last["pauses"] and not pause_set:
        return np.inf  # no pause edges at all: every plan follows the (empty) pattern
    return min((v for _, v, _ in _follow(cmap, last, pause_set, 0, None, np.inf)), default=np.inf)


def _build_qp(cmap, iv, pauses, limits, weights):
    """The envelope QP's data: equality rows (sparse), bounds, hull vertices."""
    th_lo, th_hi, om_lo, om_hi = iv
    n, dt = cmap.n_locations, float(cmap.dt)
    pause_set = set(int(k) for k in pauses)
    hulls = []
    lo, hi = th_lo.copy(), th_hi.copy()
    for j in range(n):
        if j == 0:
            hulls.append((np.array([th_lo[0]]), np.array([1.0 - float(cmap.lookup(th_lo[0], 0))])))
            continue
        hull = grey_envelope(cmap, j, th_lo[j], th_hi[j])
        if hull is None:
            return None
        hulls.append(hull)
        lo[j], hi[j] = hull[0][0], hull[0][-1]
    om_lo = np.maximum(om_lo, -limits.omega_max)
    om_hi = np.minimum(om_hi, limits.omega_max)
    a_lo = np.full(n - 1, -limits.accel_max)
    a_hi = np.full(n - 1, limits.accel_max)
    steps = [k for k in range(n - 1) if k not in pause_set]
    for k in pause_set:
        a_lo[k] = a_hi[k] = 0.0
    if (om_lo > om_hi).any():
        return None
    return dict(hulls=hulls, th_lo=lo, th_hi=hi, om_lo=om_lo, om_hi=om_hi, a_lo=a_lo, a_hi=a_hi,
                steps=np.array(steps, dtype=np.int64), n=n, dt=dt)


def _eq_matrix(qp):
    """Rows per motion step k: omega_{k+1} - omega_k - dt*a_k = 0 and theta_{k+1} -
    theta_k - dt*omega_k - dt^2/2*a_k = 0, over x = (theta, omega, a) (sparse)."""
    import scipy.sparse as sp

    n, dt, ks = qp["n"], qp["dt"], qp["steps"]
    m = ks.size
    r = np.arange(m)
    rows = np.r_[r, r, r, m + r, m + r, m + r, m + r]
    cols = np.r_[n + ks + 1, n + ks, 2 * n + ks, ks + 1, ks, n + ks, 2 * n + ks]
    vals = np.r_[np.ones(m), -np.ones(m), -dt * np.ones(m), np.ones(m), -np.ones(m), -dt * np.ones(m),
                 -0.5 * dt * dt * np.ones(m)]
    return sp.csr_matrix((vals, (rows, cols)), shape=(2 * m, 3 * n - 1))


def _quad_box_min(q, r, lo, hi):
    """min over x in [lo, hi] of q*x^2 + r*x (q >= 0), elementwise."""
    ends = np.minimum(q * lo ** 2 + r * lo, q * hi ** 2 + r * hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.clip(np.where(q > 0, -r / (2.0 * np.where(q > 0, q, 1.0)), lo), lo, hi)
    return np.minimum(ends, q * x ** 2 + r * x)


def dual_value(qp, y, weights: CostWeights) -> float:
    """The Lagrangian dual function of the envelope QP at multipliers ``y`` of its
    equality rows, exactly (module docstring, step 4): min over the boxes and the
    epigraphs of cost(x) - y^T (E x).  <= the QP's optimum for any y (weak duality);
    a small allowance for rounding is taken off."""
    n = qp["n"]
    E = _eq_matrix(qp)
    r = -(E.T @ y)  # the linear coefficient each variable gets
    r_th, r_om, r_a = r[:n], r[n:2 * n], r[2 * n:]
    q_om = np.r_[np.full(n - 1, weights.k_w), 0.0]
    terms = [_quad_box_min(q_om, r_om, qp["om_lo"], qp["om_hi"]),
             _quad_box_min(np.full(n - 1, weights.k_a), r_a, qp["a_lo"], qp["a_hi"])]
    th = np.array([float(np.min(hy + r_th[j] * hx)) for j, (hx, hy) in enumerate(qp["hulls"])])
    terms.append(th)
    total = float(sum(t.sum() for t in terms))
    scale = float(sum(np.abs(t).sum() for t in terms)) + float(np.abs(y).sum()) * 1e-3
    return total - _SAFETY * (1.0 + scale)


def solve_envelope_qp(qp, weights: CostWeights):
    """The envelope QP by Drake's MathematicalProgram + Clarabel: (primal objective,
    multipliers of the equality rows, theta, success)."""
    from pydrake.solvers import ClarabelSolver, MathematicalProgram
    import scipy.sparse as sp

    n = qp["n"]
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(3 * n - 1, "x")
    t = prog.NewContinuousVariables(n, "t")
    E = _eq_matrix(qp)
    eq = prog.AddLinearEqualityConstraint(E.tocsc(), np.zeros(E.shape[0]), x)
    prog.AddBoundingBoxConstraint(np.r_[qp["th_lo"], qp["om_lo"], qp["a_lo"]],
                                  np.r_[qp["th_hi"], qp["om_hi"], qp["a_hi"]], x)
    q_diag = np.r_[np.zeros(n), np.full(n - 1, 2 * weights.k_w), 0.0, np.full(n - 1, 2 * weights.k_a)]
    prog.AddQuadraticCost(np.diag(q_diag), np.zeros(3 * n - 1), x, is_convex=True)
    # epigraph: t_j >= each hull line through consecutive vertices (t_j - slope*theta_j >= intercept)
    rows, cols, vals, rhs = [], [], [], []
    m = 0
    for j, (hx, hy) in enumerate(qp["hulls"]):
        if hx.size == 1:
            rows += [m]; cols += [3 * n - 1 + j]; vals += [1.0]; rhs.append(hy[0]); m += 1
            continue
        slope = np.diff(hy) / np.diff(hx)
        icpt = hy[:-1] - slope * hx[:-1]
        for sl, ic in zip(slope, icpt):
            rows += [m, m]; cols += [3 * n - 1 + j, j]; vals += [1.0, -sl]; rhs.append(ic); m += 1
    G = sp.csc_matrix((vals, (rows, cols)), shape=(m, 4 * n - 1))
    prog.AddLinearConstraint(G, np.array(rhs), np.full(m, np.inf), np.r_[x, t])
    prog.AddLinearCost(np.ones(n), 0.0, t)
    result = ClarabelSolver().Solve(prog)
    if not result.is_success():
        return np.nan, np.zeros(E.shape[0]), None, False
    return float(result.get_optimal_cost()), np.asarray(result.GetDualSolution(eq)), result.GetSolution(x), True


def pause_row_bound(last: dict) -> float:
    """A cheaper, looser form of ``deviation_bound`` for an incumbent without pauses:
    every plan that pauses somewhere, after location t say, costs at least the least
    cost-to-come at t plus the pause (per speed row, the level's row minima) plus the
    least grey + cost-to-go of a rest cell at t + 1 (the turn cost, >= 0, left out)."""
    if not last["pauses"]:
        return np.inf
    out = last["row_F"][:-1] + last["pause_add"][:-1]
    come = out.min(axis=1)
    land = np.where(last["rest"][None, :], last["row_G"][1:] + last["land_add"][1:], np.inf).min(axis=1)
    return float((come + land).min())


def _certified(qp, y, weights, const):
    return max(dual_value(qp, y, weights), dual_value(qp, -y, weights)) + const


def _plan_from(x, qp, theta0, omega0, dt, pauses, planner):
    from scancell.planning.table_trajectory import TableTrajectory

    n = qp["n"]
    a = np.array(x[2 * n:], dtype=float)
    return TableTrajectory.integrate(theta0, omega0, a, dt, {k: float(x[k + 1]) for k in pauses}, planner=planner)


def envelope_qp(cmap, theta0: float, omega0: float, last: dict, plan, limits: TableLimits, weights: CostWeights,
                improve: bool = True, pauses=None) -> dict:
    """The root envelope QP on a corridor level's survivors with ``plan``'s pause
    steps (or ``pauses``, if given): qp (None when the corridor holds no plan with
    those pauses), primal (the solver's figure), certified (the dual function's, a
    bound), x, ok; with ``improve``, its solution refined (``refine_plan``) as plan /
    plan_cost (inf when it is not a valid plan)."""
    from scancell.planning.cost import path_cost

    pauses = tuple(sorted(int(k) for k in (plan.pauses if pauses is None else pauses)))
    dt = float(cmap.dt)
    out = dict(qp=None, primal=np.nan, certified=np.inf, x=None, ok=False, y=None, plan=None, plan_cost=np.inf)
    iv = live_intervals(last, theta0, dt, pauses)
    qp = None if iv is None else _build_qp(cmap, iv, pauses, limits, weights)
    if qp is None:
        return out
    const = weights.c_pause * len(pauses)
    primal, y, x, ok = solve_envelope_qp(qp, weights)
    out.update(qp=qp, primal=primal + const, x=x, y=y, ok=ok,
               certified=_certified(qp, y, weights, const) if ok else -np.inf)
    if ok and improve:
        from scancell.planning.refine import refine_plan

        cand = _plan_from(x, qp, theta0, omega0, dt, pauses, plan.planner)
        c = path_cost(cand, cmap, weights)
        om_x, a_x = cand.limit_excess(limits)
        if c.n_black == 0 and om_x <= 1 + 1e-9 and a_x <= 1 + 1e-9:
            cand = refine_plan(cand, cmap, limits, weights)
            cand.info["refined_from"] = "envelope_qp"
            out["plan"], out["plan_cost"] = cand, path_cost(cand, cmap, weights).c_path
    return out


def envelope_bound(cmap, theta0: float, omega0: float, corridor, plan, limits: TableLimits | None = None,
                   weights: CostWeights | None = None, time_budget: float = 0.0, improve: bool = True,
                   log=None) -> dict:
    """The combined bound (module docstring) from a ``corridor_lower_bound`` result run
    with ``keep_last=True`` and its incumbent ``plan``.  One heap holds the open sets,
    lowest value first: sets of pause patterns (opened by ``_follow``) and the boxes of
    each pattern's envelope QP.  A box is split at the location where its solution's
    grey term is furthest above the envelope, at the solution's angle (the two halves
    cover the box; each child's envelope is taken over its own half, so it is at least
    as high).  Each set's value is at least its parent's and the level's own bound.
    The root (every plan) is opened whatever the time; the rest for up to
    ``time_budget`` seconds from then.  ``improve``: each pattern's root QP solution is a motion
    (Eq. 3-4, the limits) and often a good one; refined by ``refine_plan`` it becomes
    ``plan`` in the result when cheaper than the incumbent, and its cost the new U.
    Returns value (the lowest open set, or U), qp_primal / qp_dual (the incumbent's
    pattern's root QP: the solver's figure, no certificate, and the dual's), deviation
    (the bound on plans with at least one pause), nodes (boxes split), patterns."""
    import heapq
    import itertools
    import time as _time

    limits = limits or TableLimits()
    weights = weights or CostWeights()
    t_start = _time.perf_counter()
    last = corridor.last
    out = dict(value=-np.inf, upper=corridor.upper, qp_primal=np.nan, qp_dual=np.nan, deviation=np.nan, plan=None,
               nodes=0, patterns=0)
    if last is None:
        return out
    s_arc, n_arc, offs, N = last["s_arc"], last["n_arc"], last["offs"], last["N"]
    floor = float(last["bound"])  # the level's relaxed optimum: below every plan cheaper than U
    heap, order = [], itertools.count()

    def prune():
        # no plan below this is outside the corridor: the incumbent's cost, or the corridor's target
        return min(out["upper"], corridor.cap)
    qps = {}
    room = [ARRIVAL_BYTES]

    def push(val, kind, payload):
        heapq.heappush(heap, (float(val), next(order), kind, payload))

    def pattern_qp(pauses):
        # the root box of the envelope QP of the plans with exactly these pause steps (once per pattern)
        if pauses not in qps:
            root = qps[pauses] = envelope_qp(cmap, theta0, omega0, last, plan, limits, weights, improve=improve,
                                             pauses=pauses)
            out["patterns"] += 1
            if log:
                log(f"      pauses {pauses}: QP certified {root['certified']:.4f} "
                    f"({_time.perf_counter() - t_start:.1f} s)")
            if root["plan_cost"] < out["upper"]:
                out["plan"], out["upper"] = root["plan"], root["plan_cost"]
        return qps[pauses]

    def split(val, pauses, node, xs):
        n = node["n"]
        const = weights.c_pause * len(pauses)
        th = xs[:n]
        g = 1.0 - cmap.lookup(th, np.arange(n))
        env = np.array([np.interp(th[j], hx, hy) for j, (hx, hy) in enumerate(node["hulls"])])
        j = int(np.argmax(g - env))
        for side in (0, 1):
            child = dict(node, th_lo=node["th_lo"].copy(), th_hi=node["th_hi"].copy(), hulls=list(node["hulls"]))
            if side == 0:
                child["th_hi"][j] = th[j]
            else:
                child["th_lo"][j] = th[j]
            hull = grey_envelope(cmap, j, child["th_lo"][j], child["th_hi"][j])
            if hull is None:
                continue  # no angle of this half is in range: no plan in it
            child["hulls"][j] = hull
            child["th_lo"][j], child["th_hi"][j] = hull[0][0], hull[0][-1]
            p2, y2, x2, ok2 = solve_envelope_qp(child, weights)
            # a failed solve certifies nothing: the child keeps its parent's value (its box is inside)
            v2 = max(val, _certified(child, y2, weights, const)) if ok2 else val
            push(v2, "box", (pauses, child, x2 if ok2 else xs))
        out["nodes"] += 1

    def expand(val, pauses, s, F, found=None):
        # the plans whose pause steps before s are exactly `pauses`: those with no pause from s on
        # (the pattern's QP) and, per step t >= s, those whose next pause is at t
        root = pattern_qp(pauses)
        if root["qp"] is not None:  # else the corridor holds no plan with exactly these pauses
            if root["ok"]:
                push(max(val, root["certified"]), "box", (pauses, root["qp"], root["x"]))
            else:
                push(val, "stuck", None)  # a failed solve certifies nothing, and a split needs a solution
        if more_pauses[min(len(pauses) + 1, M)] < prune():
            if found is None:
                found = _follow(cmap, last, set(pauses), s, F, prune(), room)
            for t, v, arrival in found:
                if v < prune():
                    push(max(val, v), "next_pause" if arrival is not None else "stuck", (pauses, t, arrival))

    pattern = tuple(sorted(int(k) for k in plan.pauses))
    root = pattern_qp(pattern)
    if root["qp"] is not None:
        out["qp_primal"], out["qp_dual"] = root["primal"], root["certified"]
        out["widths_deg"] = np.rad2deg(root["qp"]["th_hi"] - root["qp"]["th_lo"])
    # plans by their number of pauses: which counts can be below U at all
    M = len(pattern) + 1
    more_pauses = np.full(M + 1, np.inf)
    more_pauses[0] = floor
    first = None
    if last["pauses"] and pause_row_bound(last) < prune():
        counted, first = _count_bounds(cmap, last, M, prune(), room)
        more_pauses = np.maximum(counted, floor)
        if log:
            log(f"      plans with >= 0..{M} pauses: {np.round(more_pauses, 4)} ({_time.perf_counter() - t_start:.1f} s)")
    out["deviation"] = float(more_pauses[1])
    # the tree over pause patterns, by their steps in order, and the boxes of each pattern's QP
    expand(floor, (), 0, None, first)
    # the tree's time starts here: the root's work (the incumbent's pattern QP, the pause counts) can
    # take the whole budget on a large last level, and the first sets opened after it are often the
    # ones that lift the bound (a pause map: 0.4 s after 41 s of root work, measured in docs/planners.md)
    t_tree, rose = _time.perf_counter(), -np.inf
    while heap and heap[0][0] < prune() and _time.perf_counter() - t_tree < time_budget:
        val, _, kind, payload = heapq.heappop(heap)
        if log and val > rose + 1e-4 * abs(val):
            rose = val
            log(f"      envelope: every open set at {val:.4f} or above ({_time.perf_counter() - t_start:.1f} s)")
        if kind == "stuck":
            push(val, kind, payload)
            break  # the lowest set cannot be raised
        if kind == "box":
            split(val, *payload)
        else:
            pauses, t, F = payload
            room[0] += F.nbytes  # it is the child's pass's start now, and no set keeps it
            _add_grey(F, offs[t + 1], s_arc[t + 1], n_arc[t + 1], N, last["grey"][t + 1])
            expand(val, tuple(sorted(pauses + (t,))), t + 1, F)
    U = prune()
    out["value"] = float(min(U, heap[0][0])) if heap else float(U)  # every set priced at U or above
    out["time"] = _time.perf_counter() - t_start
    if log:
        log(f"    envelope: QP {out['qp_primal']:.4f} (certified {out['qp_dual']:.4f}), {out['nodes']} boxes split, "
            f"{out['patterns']} pause patterns, deviation {out['deviation']:.4f}, bound {out['value']:.4f} "
            f"({out['time']:.1f} s)")
    return out

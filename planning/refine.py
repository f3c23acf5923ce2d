"""Continuous refinement of a plan in its corridor: a sequence of convex QPs.

The lattice optimum's accelerations come in coarse steps.  Here theta, omega and a
become continuous variables with Eq. 3-4 as equality constraints, the limits as
bounds, pauses kept where they are (the step holds a = 0, the table resumes at rest;
the landing angle stays a variable within its cell when turns are free).  The grey
cost 1 - f(theta_j, j) is piecewise linear in theta (the map interpolates linearly
between angle cells), so inside one interpolation piece it is *exactly* linear:
each QP restricts every theta_j to the piece it is in (and to the side of that
piece whose nearest cell is not black), where the QP's objective is the scorer's
``path_cost`` exactly.  After a solve, every theta_j that ends on a piece boundary
moves its box to the neighbouring piece in that direction, and the next QP starts
from a point that is feasible in the new boxes, so the cost never rises; it stops
when no box moves (a local optimum over the corridor's pieces) or after
``max_iter`` QPs.

Solver: Drake's ``MathematicalProgram`` with Clarabel (an open interior-point
solver shipped with pydrake): one program built once, bounds and linear costs
updated per iteration.  Imported lazily: the lattice planner itself needs no Drake.
"""

from __future__ import annotations

import numpy as np

from scancell.planning.cost import path_cost
from scancell.planning.table_trajectory import CostWeights, TableLimits, TableTrajectory

_EDGE = 1e-4  # keep theta this far (in cells) inside a half-cell boundary of the nearest-cell rule


def _pieces(cmap, theta, j):
    """Interpolation piece index i (theta in [i, i+1] cells, unwrapped) of each sample."""
    return np.floor(theta / cmap.d_theta).astype(np.int64)


def _piece_boxes(cmap, piece, j):
    """Lower/upper bounds (rad) of theta within piece i at location j, restricted to
    the part whose nearest cell is not black, and the grey cost's slope and value at
    the piece's lower end (1 - f = g0 + slope * (theta - i*d))."""
    d, n = cmap.d_theta, cmap.n_angles
    v0 = cmap.values[piece % n, j]
    v1 = cmap.values[(piece + 1) % n, j]
    lo = piece.astype(float)
    hi = lo + 1.0
    lo = np.where(v0 > 0.0, lo, lo + 0.5 + _EDGE)
    hi = np.where(v1 > 0.0, hi, hi - 0.5 - _EDGE)
    slope = -(v1 - v0) / d
    g0 = 1.0 - v0 - slope * (piece * d)  # 1 - f = g0 + slope*theta
    return lo * d, hi * d, slope, g0, (v0 > 0.0) | (v1 > 0.0)


def refine_plan(traj: TableTrajectory, cmap, limits: TableLimits | None = None,
                weights: CostWeights | None = None, max_iter: int = 40, tol: float = 1e-9) -> TableTrajectory:
    """The plan refined in continuous accelerations (module docstring); its cost is
    never above ``traj``'s.  ``info['refine']`` holds the iterations and costs."""
    from pydrake.solvers import ClarabelSolver, MathematicalProgram

    limits = limits or TableLimits()
    weights = weights or CostWeights()
    n, dt = traj.n, traj.dt
    pauses = set(traj.pauses)
    free_turns = weights.c_turn == 0.0
    start_cost = path_cost(traj, cmap, weights).c_path

    prog = MathematicalProgram()
    th = prog.NewContinuousVariables(n, "theta")
    om = prog.NewContinuousVariables(n, "omega")
    a = prog.NewContinuousVariables(n - 1, "a")
    # Eq. 3-4 on motion steps; a pause step: a = 0, the table resumes at rest.
    import scipy.sparse as sp

    rows = [("pause" if k in pauses else "step", k) for k in range(n - 1)]
    nv = 3 * n - 1
    idx_th, idx_om, idx_a = np.arange(n), n + np.arange(n), 2 * n + np.arange(n - 1)
    r, c, v, b = [], [], [], []
    eq = 0

    def add(row, cols, vals, rhs):
        r.extend([row] * len(cols))
        c.extend(cols)
        v.extend(vals)
        b.append(rhs)

    add(eq, [idx_th[0]], [1.0], float(traj.theta[0])); eq += 1
    add(eq, [idx_om[0]], [1.0], float(traj.omega[0])); eq += 1
    for kind, k in rows:
        if kind == "step":
            add(eq, [idx_om[k + 1], idx_om[k], idx_a[k]], [1.0, -1.0, -dt], 0.0); eq += 1
            add(eq, [idx_th[k + 1], idx_th[k], idx_om[k], idx_a[k]], [1.0, -1.0, -dt, -0.5 * dt * dt], 0.0); eq += 1
        else:
            add(eq, [idx_a[k]], [1.0], 0.0); eq += 1
            add(eq, [idx_om[k + 1]], [1.0], 0.0); eq += 1
            if not free_turns:
                add(eq, [idx_th[k + 1]], [1.0], float(traj.theta[k + 1])); eq += 1
    A = sp.csc_matrix((v, (r, c)), shape=(eq, nv))
    allv = np.concatenate([th, om, a])
    prog.AddLinearEqualityConstraint(A, np.array(b), allv)
    # Smoothness (Eq. 5): k_a a^2 + k_w omega^2 over the steps (omega at the step's start).
    q_diag = np.concatenate([np.zeros(n), np.r_[np.full(n - 1, 2 * weights.k_w), 0.0],
                             np.full(n - 1, 2 * weights.k_a)])
    prog.AddQuadraticCost(np.diag(q_diag), np.zeros(nv), allv, is_convex=True)
    prog.AddBoundingBoxConstraint(-limits.omega_max, limits.omega_max, om)
    prog.AddBoundingBoxConstraint(-limits.accel_max, limits.accel_max, a)
    j = np.arange(n)
    piece = _pieces(cmap, traj.theta, j)
    lo, hi, slope, g0, ok = _piece_boxes(cmap, piece, j)
    th_box = prog.AddBoundingBoxConstraint(lo, hi, th)
    grey = prog.AddLinearCost(slope, float(np.sum(g0)), th)
    solver = ClarabelSolver()
    best, best_cost = traj, start_cost
    history = [start_cost]
    it = 0
    for it in range(1, max_iter + 1):
        result = solver.Solve(prog)
        if not result.is_success():
            break
        a_sol = np.where([k in pauses for k in range(n - 1)], 0.0, result.GetSolution(a))
        landing = {k: float(result.GetSolution(th[k + 1])) for k in pauses}
        cand = TableTrajectory.integrate(traj.theta[0], traj.omega[0], a_sol, dt, landing, planner=traj.planner)
        cost = path_cost(cand, cmap, weights)
        om_x, a_x = cand.limit_excess(limits)
        if cost.n_black == 0 and om_x <= 1 + 1e-9 and a_x <= 1 + 1e-9 and cost.c_path < best_cost - tol:
            best, best_cost = cand, cost.c_path
        history.append(cost.c_path)
        # Move the boxes of samples that sit on a piece boundary (the objective pushes past it).
        x = result.GetSolution(th)
        at_hi = x >= hi - 1e-9 * cmap.d_theta
        at_lo = x <= lo + 1e-9 * cmap.d_theta
        new_piece = piece + at_hi.astype(int) - at_lo.astype(int)
        nlo, nhi, nslope, ng0, nok = _piece_boxes(cmap, new_piece, j)
        move = (new_piece != piece) & nok
        # a boundary that is a black half-cell stays: the next piece has no allowed part there
        move &= np.where(at_hi, nlo <= x + 1e-12, nhi >= x - 1e-12)
        if not move.any() or cost.c_path > best_cost + 1e-6 * max(1.0, best_cost):
            break
        piece = np.where(move, new_piece, piece)
        lo, hi, slope, g0 = (np.where(move, nv_, ov_) for nv_, ov_ in ((nlo, lo), (nhi, hi), (nslope, slope), (ng0, g0)))
        th_box.evaluator().UpdateLowerBound(lo)
        th_box.evaluator().UpdateUpperBound(hi)
        grey.evaluator().UpdateCoefficients(slope, float(np.sum(g0)))
    best.info = dict(traj.info, refine=dict(iterations=it, costs=history, start_cost=start_cost, cost=best_cost))
    return best

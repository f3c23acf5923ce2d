"""The envelope bound (``envelope_bound``): the corridor's last level and a convex QP
with the grey term's convex envelope, certified by the Lagrangian dual; a real bound
whatever the incumbent, with and without pauses, and at least the corridor's."""

import numpy as np
import pytest

from scancell.planning.cost import path_cost
from scancell.planning.envelope_bound import (_build_qp, deviation_bound, dual_value, envelope_bound, grey_envelope,
                                              live_intervals, solve_envelope_qp)
from scancell.planning.lower_bound import corridor_lower_bound, plan_lower_bound, speed_potential
from scancell.planning.optimal import plan_optimal
from scancell.planning.random_maps import random_map
from scancell.planning.ray_shooting import plan_ray_shooting
from scancell.planning.table_trajectory import CostWeights, TableLimits
from tests.test_lower_bound_corridor import _perturbed_plans
from tests.test_planners_core import _walls

SMALL = dict(speed_bins=16, max_levels=3)


def _corridor(cmap, theta0, plan, weights, upper=None, **kw):
    upper = path_cost(plan, cmap, weights).c_path if upper is None else upper
    return corridor_lower_bound(cmap, theta0, 0.0, upper, weights=weights, potential=speed_potential(plan, weights),
                                keep_last=True, **dict(SMALL, **kw))


@pytest.mark.parametrize("seed", [100])
def test_envelope_bound_is_below_every_plan_and_at_least_the_corridor(seed):
    cmap, theta0 = random_map(seed, n_angles=36, n_locations=40, dt=0.2)
    limits, weights = TableLimits(), CostWeights(c_pause=5.0)
    opt = plan_optimal(cmap, theta0, 0.0, limits, weights, policy_start=False)
    rs = plan_ray_shooting(cmap, theta0, 0.0, limits=limits, weights=weights)
    plans = [opt, opt.info["lattice_trajectory"], rs] + _perturbed_plans(opt, cmap, limits, np.random.default_rng(seed))
    assert len(plans) > 13
    best = min(path_cost(p, cmap, weights).c_path for p in plans)
    old = plan_lower_bound(cmap, theta0, 0.0, opt, limits, weights, plain_speed_bins=32, envelope=False, **SMALL)
    new = plan_lower_bound(cmap, theta0, 0.0, opt, limits, weights, plain_speed_bins=32, **SMALL)
    env = next(lv for lv in new.levels if lv.get("envelope"))
    assert old.value - 1e-9 <= new.value <= best + 1e-9
    assert env["qp_certified"] <= env["qp_primal"] + 1e-9  # the dual's figure never above the solver's
    if new.plan is not None:  # a cheaper plan found on the way is a real one
        c = path_cost(new.plan, cmap, weights)
        om_x, a_x = new.plan.limit_excess(limits)
        assert c.n_black == 0 and om_x <= 1 + 1e-9 and a_x <= 1 + 1e-9 and max(new.plan.motion_errors()) < 1e-9
        assert abs(c.c_path - new.upper) < 1e-9 and new.upper < path_cost(opt, cmap, weights).c_path
    # a deliberately loose incumbent (Ray Shooting's plan, and a cost 1.5x the best)
    for inc, upper in ((rs, None), (opt, 1.5 * best)):
        res = _corridor(cmap, theta0, inc, weights, upper=upper)
        e = envelope_bound(cmap, theta0, 0.0, res, inc, limits, weights, time_budget=0.3, improve=False)
        assert e["value"] <= best + 1e-9, (e, best)


@pytest.mark.parametrize("walls", [((180,), (10,)), ((180, 0, 180), (10, 25, 40))], ids=["1 pause", "3 pauses"])
def test_envelope_bound_on_maps_that_need_pauses(walls):
    cmap = _walls(*walls)
    weights = CostWeights()
    opt = plan_optimal(cmap, 0.0, 0.0)
    assert len(opt.pauses) == len(walls[0])
    cost = path_cost(opt, cmap, weights).c_path
    res = _corridor(cmap, 0.0, opt, weights, speed_bins=10)
    e = envelope_bound(cmap, 0.0, 0.0, res, opt, time_budget=0.3)
    assert len(walls[0]) * weights.c_pause <= e["value"] <= cost + 1e-9
    # with the pause-free pattern the QP has no plan (every path pauses); the
    # deviation bound (plans that do pause) must still be below the optimum
    dev = deviation_bound(cmap, res.last, pauses=())
    assert len(walls[0]) * weights.c_pause <= dev <= cost + 1e-9
    # and a wrong pause pattern (the first pause one step early) bounds the rest
    wrong = tuple(k - 1 for k in opt.pauses[:1]) + tuple(opt.pauses[1:])
    assert deviation_bound(cmap, res.last, pauses=wrong) <= cost + 1e-9


def test_the_envelope_is_below_the_grey_term_and_touches_it():
    rng = np.random.default_rng(5)
    cmap, _ = random_map(11, n_angles=36, n_locations=30, dt=0.2)
    checked = 0
    for j in range(1, 30):
        lo = rng.uniform(-7.0, 7.0)
        hi = lo + rng.uniform(0.0, 2.5)
        hull = grey_envelope(cmap, j, lo, hi)
        theta = np.linspace(lo, hi, 4001)
        inr = cmap.inrange(theta, j)
        if hull is None:
            assert not inr.any()
            continue
        hx, hy = hull
        assert np.all(np.diff(hx) > 0) and np.all(np.diff(np.diff(hy) / np.diff(hx)) >= -1e-9)  # convex
        grey = 1.0 - cmap.lookup(theta[inr], j)
        env = np.interp(theta[inr], hx, hy)
        assert np.all(env <= grey + 1e-12)
        # tight: its vertices in range are points of the grey term, and its least value is the grey term's
        on = cmap.inrange(hx, j)
        assert np.allclose(hy[on], 1.0 - cmap.lookup(hx[on], j), atol=1e-12)
        assert hy.min() <= grey.min() + 1e-12
        checked += inr.sum()
    assert checked > 10000


def test_the_dual_figure_is_a_bound_for_any_multipliers():
    """Weak duality: the Lagrangian dual function at any y is <= the QP's optimum; at
    the solver's multipliers it is within rounding of it."""
    cmap, theta0 = random_map(100, n_angles=36, n_locations=40, dt=0.2)
    weights = CostWeights(c_pause=5.0)
    opt = plan_optimal(cmap, theta0, 0.0, weights=weights, policy_start=False)
    res = _corridor(cmap, theta0, opt, weights)
    iv = live_intervals(res.last, theta0, cmap.dt, opt.pauses)
    qp = _build_qp(cmap, iv, opt.pauses, TableLimits(), weights)
    primal, y, x, ok = solve_envelope_qp(qp, weights)
    assert ok
    at_y = max(dual_value(qp, y, weights), dual_value(qp, -y, weights))
    assert primal - 1e-5 * abs(primal) <= at_y <= primal + 1e-9
    rng = np.random.default_rng(0)
    for scale in (1e-3, 1e-1, 10.0):
        assert dual_value(qp, y + scale * rng.standard_normal(y.size), weights) <= primal + 1e-9
    # the QP's solution is a motion obeying Eq. 3-4: its own cost (real grey term) is >= the QP's
    n = qp["n"]
    motion = np.ones(n - 1, dtype=bool)
    motion[list(opt.pauses)] = False
    assert np.allclose(np.diff(x[n:2 * n])[motion], cmap.dt * x[2 * n:][motion], atol=1e-7)


def test_corridor_kernel_windows_match_a_plain_evaluation():
    """The corridor kernel's padded-row window minima (and its plain fallback) against
    a direct evaluation, on random arcs: wrapping, full circles, gaps narrower than a
    window, widths 1-6."""
    from scancell.planning.lower_bound import _box_qp_min, _relax_rows

    rng = np.random.default_rng(3)
    for trial in range(40):
        S, N = int(rng.integers(2, 6)), int(rng.integers(8, 30))
        src_n = rng.integers(0, N + 1, S)
        src_n[rng.random(S) < 0.3] = N
        narrow = rng.random(S) < 0.3  # a gap of 1-3 bins: narrower than some windows
        src_n[narrow] = N - rng.integers(1, 4, int(narrow.sum()))
        dst_n = rng.integers(0, N + 1, S)
        src_s, dst_s = rng.integers(0, N, S), rng.integers(0, N, S)
        src_off = np.r_[0, np.cumsum(src_n)[:-1]].astype(np.int64)
        dst_off = np.r_[0, np.cumsum(dst_n)[:-1]].astype(np.int64)
        src = rng.uniform(0, 10, int(src_n.sum()))
        src[rng.random(src.size) < 0.2] = np.inf
        lo = rng.integers(-4, 4, (S, S))
        hi = lo + rng.integers(0, 6, (S, S))
        allowed = rng.random((S, S)) < 0.8
        edges = np.linspace(-1.0, 1.0, S + 1)
        lo_w, hi_w = edges[:-1].copy(), edges[1:].copy()
        mu_x, mu_y = rng.normal(size=S), rng.normal(size=S)
        z, inf = np.zeros(S), np.full(S, -np.inf)
        for backward in (False, True):
            dst = np.empty(int(dst_n.sum()))
            _relax_rows(src, src_off, src_s.astype(np.int64), src_n.astype(np.int64), dst, dst_off,
                        dst_s.astype(np.int64), dst_n.astype(np.int64), N, allowed, lo, hi, lo_w, hi_w, 2.0, 0.5,
                        mu_x, mu_y, z, z, inf, inf, np.inf, backward)
            for b2 in range(S):
                for k2 in range(dst_n[b2]):
                    i2 = (dst_s[b2] + k2) % N
                    want = np.inf
                    for b in range(S):
                        if not allowed[b, b2] or src_n[b] == 0:
                            continue
                        if backward:
                            c = _box_qp_min(lo_w[b2], hi_w[b2], lo_w[b], hi_w[b], 2.0, 0.5, mu_y[b], -mu_x[b2])
                        else:
                            c = _box_qp_min(lo_w[b], hi_w[b], lo_w[b2], hi_w[b2], 2.0, 0.5, mu_y[b2], -mu_x[b])
                        c -= 1e-12 * (1.0 + abs(c))
                        for q in range(hi[b, b2] - lo[b, b2] + 1):
                            i = (i2 - hi[b, b2] + q) % N
                            pos = (i - src_s[b]) % N
                            if pos < src_n[b]:
                                want = min(want, src[src_off[b] + pos] + c)
                    assert dst[dst_off[b2] + k2] == want, (trial, backward, b2, k2)


def test_pause_counts_and_the_pattern_tree_bound_plans_with_other_pauses():
    """The counted relaxation bounds the plans with at least m pauses; the tree over
    pause patterns stays below the optimum when the incumbent pauses elsewhere, and is
    at least the corridor's own bound."""
    from scancell.planning.envelope_bound import _count_bounds, _follow
    from scancell.planning.table_trajectory import TableTrajectory

    cmap = _walls((180,), (10,))
    limits, weights = TableLimits(), CostWeights()
    opt = plan_optimal(cmap, 0.0, 0.0)
    cost = path_cost(opt, cmap, weights).c_path
    assert len(opt.pauses) == 1
    # the same plan with a second pause after the wall, at rest and landing where it is: + c_pause
    k2 = 40
    assert abs(opt.omega[k2]) < 1e-12 and abs(opt.omega[k2 + 1]) < 1e-12
    lands = {int(k): float(opt.theta[k + 1]) for k in opt.pauses}
    lands[k2] = float(opt.theta[k2 + 1])
    two = TableTrajectory.integrate(opt.theta[0], opt.omega[0], opt.accel, cmap.dt, lands)
    c_two = path_cost(two, cmap, weights)
    assert c_two.n_black == 0 and abs(c_two.c_path - (cost + weights.c_pause)) < 1e-6
    res = _corridor(cmap, 0.0, opt, weights, upper=c_two.c_path + 1.0, speed_bins=10)
    c, first = _count_bounds(cmap, res.last, 3, np.inf)
    assert np.all(np.diff(c) >= 0)  # at least m + 1 pauses is a subset of at least m
    assert c[0] == c[1] <= cost + 1e-9  # every plan pauses at the wall
    assert weights.c_pause <= c[1] and c[2] <= c_two.c_path + 1e-9
    # its first-pause sets are those of the pause-free pattern's pass, and cover the optimum's pause
    follow = _follow(cmap, res.last, set(), 0, None, np.inf)
    assert [(t, v) for t, v, _ in first] == [(t, v) for t, v, _ in follow]
    at = {t: v for t, v, _ in first}
    assert at[int(opt.pauses[0])] <= cost + 1e-9
    # an incumbent whose pause is elsewhere (three steps early): the tree still bounds the optimum
    early = {int(k) - 3: float(opt.theta[k + 1]) for k in opt.pauses}
    inc = TableTrajectory.integrate(opt.theta[0], opt.omega[0], opt.accel, cmap.dt, early)
    c_inc = path_cost(inc, cmap, weights)
    assert c_inc.n_black == 0 and c_inc.c_path >= cost - 1e-9 and tuple(inc.pauses) != tuple(opt.pauses)
    res = _corridor(cmap, 0.0, inc, weights, speed_bins=10)
    e = envelope_bound(cmap, 0.0, 0.0, res, inc, limits, weights, time_budget=2.0, improve=False)
    assert res.levels[-1]["bound"] - 1e-9 <= e["value"] <= cost + 1e-9
    assert e["patterns"] >= 2  # the incumbent's pattern and at least one other


def test_pattern_sets_beyond_the_memory_room_are_priced_not_opened(monkeypatch):
    """With no room for the pattern sets' start values, nothing is opened but the
    bound stays a bound (and the corridor's, at least)."""
    import scancell.planning.envelope_bound as eb

    cmap = _walls((180,), (10,))
    weights = CostWeights()
    opt = plan_optimal(cmap, 0.0, 0.0)
    cost = path_cost(opt, cmap, weights).c_path
    res = _corridor(cmap, 0.0, opt, weights, speed_bins=10)
    full = envelope_bound(cmap, 0.0, 0.0, res, opt, time_budget=2.0, improve=False)
    monkeypatch.setattr(eb, "ARRIVAL_BYTES", 0.0)
    none = envelope_bound(cmap, 0.0, 0.0, res, opt, time_budget=2.0, improve=False)
    assert none["patterns"] == 2 < full["patterns"]  # the incumbent's pattern and the pause-free root only
    assert res.levels[-1]["bound"] - 1e-9 <= none["value"] <= full["value"] <= cost + 1e-9


def test_the_tree_gets_its_time_after_the_roots_work(monkeypatch):
    """The tree's time budget starts after the root's work (the incumbent's pattern QP
    and the pause counts): on a large last level that work can take the whole budget,
    and the sets opened just after it often lift the bound.  Under a clock that ticks
    once per reading, a pause count that takes 128 s changes nothing."""
    import time

    import scancell.planning.envelope_bound as eb
    from scancell.planning.table_trajectory import TableTrajectory

    cmap = _walls((180,), (10,))
    limits, weights = TableLimits(), CostWeights()
    opt = plan_optimal(cmap, 0.0, 0.0)
    cost = path_cost(opt, cmap, weights).c_path
    # an incumbent whose pause is three steps early: the tree must open other patterns
    early = {int(k) - 3: float(opt.theta[k + 1]) for k in opt.pauses}
    inc = TableTrajectory.integrate(opt.theta[0], opt.omega[0], opt.accel, cmap.dt, early)
    res = _corridor(cmap, 0.0, inc, weights, speed_bins=10)
    clock = [0.0]

    def tick():  # binary fractions: exact sums, so both runs read the same intervals
        clock[0] += 2.0 ** -10
        return clock[0]

    monkeypatch.setattr(time, "perf_counter", tick)
    counts = eb._count_bounds
    runs = []
    for delay in (0.0, 128.0):
        def slow_counts(*a, delay=delay, **kw):
            clock[0] += delay
            return counts(*a, **kw)

        monkeypatch.setattr(eb, "_count_bounds", slow_counts)
        runs.append(envelope_bound(cmap, 0.0, 0.0, res, inc, limits, weights, time_budget=0.125, improve=False))
    quick, slow = runs
    assert quick["patterns"] > 2  # the tree opened patterns beyond the incumbent's and the pause-free one
    assert (slow["value"], slow["patterns"], slow["nodes"]) == (quick["value"], quick["patterns"], quick["nodes"])
    assert res.levels[-1]["bound"] - 1e-9 <= slow["value"] <= cost + 1e-9

"""The branch-and-bound lower bound (``corridor_lower_bound``): a real bound on the
continuous problem whatever its incumbent and potential, and tighter than the plain
cell relaxation."""

import numpy as np
import pytest

from scancell.planning.cost import path_cost
from scancell.planning.lower_bound import (continuous_lower_bound, corridor_lower_bound, plan_lower_bound,
                                           speed_potential)
from scancell.planning.optimal import plan_optimal
from scancell.planning.random_maps import random_map
from scancell.planning.ray_shooting import plan_ray_shooting
from scancell.planning.table_trajectory import CostWeights, TableLimits, TableTrajectory
from tests.test_planners_core import _walls


def _perturbed_plans(traj, cmap, limits, rng, n=60, scale=0.05):
    """Feasible continuous plans near ``traj`` (smooth random accelerations added,
    clipped to the limits, pauses kept); those that leave range are dropped."""
    out = []
    for _ in range(n):
        kick = np.convolve(rng.standard_normal(traj.n + 8), np.ones(9) / 3.0, mode="valid")[: traj.n - 1]
        a = np.clip(traj.accel + scale * limits.accel_max * kick, -limits.accel_max, limits.accel_max)
        a[list(traj.pauses)] = 0.0
        landing = {k: float(traj.theta[k + 1]) for k in traj.pauses}
        cand = TableTrajectory.integrate(traj.theta[0], traj.omega[0], a, traj.dt, landing)
        om_x, a_x = cand.limit_excess(limits)
        if om_x <= 1 and a_x <= 1 and cmap.inrange(cand.theta, np.arange(cand.n)).all():
            out.append(cand)
    return out


@pytest.mark.parametrize("seed,c_turn", [(100, 0.0), (101, 1.0)])
def test_corridor_bound_is_below_every_plan_whatever_the_incumbent_and_potential(seed, c_turn):
    cmap, theta0 = random_map(seed, n_angles=36, n_locations=40, dt=0.2)
    limits, weights = TableLimits(), CostWeights(c_pause=5.0, c_turn=c_turn)
    opt = plan_optimal(cmap, theta0, 0.0, limits, weights, policy_start=False)
    rs = plan_ray_shooting(cmap, theta0, 0.0, limits=limits, weights=weights)
    rng = np.random.default_rng(seed)
    plans = [opt, opt.info["lattice_trajectory"], rs] + _perturbed_plans(opt, cmap, limits, rng)
    assert len(plans) > 12
    costs = [path_cost(p, cmap, weights).c_path for p in plans]
    best = min(costs)
    # the refined optimum as incumbent; then a loose incumbent (prunes little), a
    # potential from another plan and a random one: every result is below every plan
    cases = [dict(upper=2 * best, potential=speed_potential(rs, weights)),
             dict(upper=1.2 * best, potential=rng.normal(0.0, 30.0, cmap.n_locations), potential_from=0),
             # the slope faded away from a speed profile (the incumbent's or a random one)
             dict(upper=best, potential=speed_potential(opt, weights), potential_speed=opt.omega,
                  potential_band=0.1),
             dict(upper=1.5 * best, potential=rng.normal(0.0, 30.0, cmap.n_locations), potential_from=1,
                  potential_speed=rng.uniform(-0.5, 0.5, cmap.n_locations), potential_band=0.05)]
    for kw in cases:
        res = corridor_lower_bound(cmap, theta0, 0.0, limits=limits, weights=weights, speed_bins=16, max_levels=3,
                                   **kw)
        assert np.isfinite(res.value) and res.value <= best + 1e-9, kw
        assert len(res.levels) >= 2
        if "potential_from" not in kw:  # a random potential may take the bound below 0; a plan's may not
            assert res.value > 0
    # the comparison's bound: the refined optimum as incumbent and potential source
    assert plan_lower_bound(cmap, theta0, 0.0, opt, limits, weights, plain_speed_bins=32, speed_bins=16,
                            max_levels=3).value <= best + 1e-9
    if c_turn:
        return
    # pruning drops no cell a plan cheaper than the incumbent could use: the last level
    # (64 bins) in the corridor equals the same level on every cell (no incumbent),
    # which is at least the plain relaxation (the speed cost minimized jointly)
    pruned = corridor_lower_bound(cmap, theta0, 0.0, upper=best, limits=limits, weights=weights, speed_bins=16,
                                  max_levels=3)
    full = corridor_lower_bound(cmap, theta0, 0.0, upper=np.inf, limits=limits, weights=weights, speed_bins=16,
                                max_levels=3)
    assert pruned.levels[-1]["bound"] == pytest.approx(full.levels[-1]["bound"], rel=1e-9)
    assert pruned.levels[-1]["cells"] < 0.5 * full.levels[-1]["cells"]
    plain = continuous_lower_bound(cmap, theta0, 0.0, limits, weights, speed_bins=64,
                                   angle_bins=pruned.levels[-1]["angle_bins"], single=False)
    assert plain <= pruned.levels[-1]["bound"] <= best + 1e-9


def test_corridor_level_zero_is_the_cell_relaxation_at_least_and_pauses_count():
    cmap, theta0 = random_map(7, n_angles=36, n_locations=40, dt=0.2)
    res = corridor_lower_bound(cmap, theta0, 0.0, upper=np.inf, speed_bins=20, max_levels=1)
    plain = continuous_lower_bound(cmap, theta0, 0.0, speed_bins=20, angle_bins=res.levels[0]["angle_bins"],
                                   single=False)
    assert plain <= res.levels[0]["bound"] <= 1.05 * plain  # the same cells, the speed cost minimized jointly
    walls = _walls((180, 0, 180), (10, 25, 40))
    opt = plan_optimal(walls, 0.0, 0.0)
    assert len(opt.pauses) == 3
    lb = plan_lower_bound(walls, 0.0, 0.0, opt, plain_speed_bins=20, speed_bins=10, max_levels=3)
    assert 3 * 50.0 <= lb.value <= path_cost(opt, walls).c_path + 1e-9
    assert lb.value >= lb.levels[-1]["bound"]  # never below the plain relaxation


def test_a_level_that_does_not_fit_split_both_ways_is_split_in_speed_only():
    cmap, theta0 = random_map(7, n_angles=36, n_locations=40, dt=0.2)
    opt = plan_optimal(cmap, theta0, 0.0, policy_start=False)
    best = path_cost(opt, cmap).c_path
    free = corridor_lower_bound(cmap, theta0, 0.0, upper=best, speed_bins=16, max_levels=2)
    both = free.levels[1]["cells"]  # level 0's survivors split in angle and speed
    assert free.levels[0]["next_split"] == "both"
    assert free.levels[1]["angle_bins"] == 2 * free.levels[0]["angle_bins"]
    # room for half of those cells: the next level is split in speed only (half the cells)
    tight = corridor_lower_bound(cmap, theta0, 0.0, upper=best, speed_bins=16, max_levels=3, max_cells=0.75 * both)
    assert tight.levels[0]["next_split"] == "speed"
    assert tight.levels[1]["speed_bins"] == 32 and tight.levels[1]["angle_bins"] == tight.levels[0]["angle_bins"]
    assert tight.levels[1]["cells"] == pytest.approx(both / 2, rel=0.01)  # (the start cells are set anew)
    assert tight.levels[0]["bound"] <= tight.levels[1]["bound"] <= best + 1e-9
    # without the fallback it stops there
    stopped = corridor_lower_bound(cmap, theta0, 0.0, upper=best, speed_bins=16, max_levels=3,
                                   max_cells=0.75 * both, speed_only_fallback=False)
    assert len(stopped.levels) == 1 and stopped.levels[-1]["stop"] == "cells"
    assert tight.levels[-1]["stop"] == free.levels[-1]["stop"] == "levels"
    # no time for a level: it says so
    assert corridor_lower_bound(cmap, theta0, 0.0, upper=best, speed_bins=16, max_levels=3,
                                time_budget=0.0).levels[-1]["stop"] == "time"
    with pytest.raises(ValueError, match="angle_bin_ratio must be a positive number"):
        corridor_lower_bound(cmap, theta0, 0.0, upper=best, angle_bin_ratio=float("nan"))


def test_corridor_bound_rejects_a_bad_potential():
    cmap, theta0 = random_map(7, n_angles=36, n_locations=40, dt=0.2)
    with pytest.raises(ValueError, match="potential must be 40 finite numbers"):
        corridor_lower_bound(cmap, theta0, 0.0, upper=10.0, potential=np.zeros(39))
    with pytest.raises(ValueError, match="speed_bins must be >= 1"):
        corridor_lower_bound(cmap, theta0, 0.0, upper=10.0, speed_bins=0)
    with pytest.raises(ValueError, match="potential_speed must be 40 finite speeds"):
        corridor_lower_bound(cmap, theta0, 0.0, upper=10.0, potential_speed=np.full(40, np.nan))
    for band in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="potential_band must be a positive speed"):
            corridor_lower_bound(cmap, theta0, 0.0, upper=10.0, potential_band=band)


def test_compare_reports_the_corridor_bound_below_every_planner():
    from scancell.planning.compare import compare, summarize

    cmap, theta0 = random_map(3, n_angles=72, n_locations=50)
    rows = compare([("small", cmap, theta0)], log=None, lower_bound=True)
    lb = next(r for r in rows if r["planner"] == "lower_bound")
    assert lb["levels"] and lb["levels"][-1].get("plain")
    costs = [r["c_path"] for r in rows if r["planner"] != "lower_bound" and "c_path" in r]
    assert len(costs) >= 6 and 0 < lb["c_path"] <= min(costs) + 1e-9
    text, _ = summarize(rows)
    assert "gap to the certified lower bound: refined optimum median 1." in text


def test_compare_in_two_processes_gives_the_rows_of_one():
    from scancell.planning.compare import compare, summarize

    suite = [(f"m{k}", *random_map(20 + k, n_angles=36, n_locations=30, dt=0.2)) for k in range(3)]
    one, two = {}, {}
    rows1 = compare(suite, log=None, lower_bound=False, optima=one)
    rows2 = compare(suite, log=None, lower_bound=False, optima=two, jobs=2)
    assert [(r["map"], r["planner"]) for r in rows1] == [(r["map"], r["planner"]) for r in rows2]
    for a, b in zip(rows1, rows2):
        assert ("error" in a) == ("error" in b)
        if "c_path" in a:
            assert b["c_path"] == pytest.approx(a["c_path"], rel=1e-12), (a["map"], a["planner"])
    assert sorted(one) == sorted(two) == ["m0", "m1", "m2"]
    # no bound asked: the summary says so (it printed "median nan")
    text, _ = summarize(rows2)
    assert "gap to the certified lower bound: not computed" in text and "nan" not in text.split("gap to")[1][:80]
    assert np.array_equal(one["m1"].theta, two["m1"].theta)
    with pytest.raises(ValueError, match="jobs must be a whole number >= 1"):
        compare(suite, log=None, jobs=0)


def test_the_potential_band_fades_the_slope_between_none_and_the_whole_potential():
    cmap, theta0 = random_map(102, n_angles=36, n_locations=40, dt=0.2)
    limits, weights = TableLimits(), CostWeights()
    opt = plan_optimal(cmap, theta0, 0.0, limits, weights, policy_start=False)
    best = path_cost(opt, cmap, weights).c_path
    pot, speed = speed_potential(opt, weights), opt.omega + 1e-3  # off every bin centre
    kw = dict(upper=best, limits=limits, weights=weights, speed_bins=16, max_levels=3, potential_from=1)

    def bounds(**more):
        return [lv["bound"] for lv in corridor_lower_bound(cmap, theta0, 0.0, **kw, **more).levels]

    plain, whole = bounds(), bounds(potential=pot)
    assert whole != plain  # the potential changes the relaxation here
    # a band narrower than any bin centre's distance: no slope anywhere, the plain corridor
    assert bounds(potential=pot, potential_speed=speed, potential_band=1e-6) == pytest.approx(plain, rel=1e-12)
    # a band far wider than every speed gap: weights within 1e-6 of 1, the whole potential
    wide = bounds(potential=pot, potential_speed=speed, potential_band=1e6)
    assert wide == pytest.approx(whole, rel=1e-4)
    mid = bounds(potential=pot, potential_speed=speed, potential_band=0.1)
    assert mid != pytest.approx(plain, rel=1e-9) and mid != pytest.approx(whole, rel=1e-9)
    assert max(mid) <= best + 1e-9


def test_a_level_that_fits_only_below_the_incumbent_is_pruned_at_a_target_and_stays_a_bound():
    cmap, theta0 = random_map(103, n_angles=36, n_locations=40, dt=0.2)
    limits, weights = TableLimits(), CostWeights(c_pause=5.0)
    opt = plan_optimal(cmap, theta0, 0.0, limits, weights, policy_start=False)
    rng = np.random.default_rng(103)
    plans = [opt, opt.info["lattice_trajectory"]] + _perturbed_plans(opt, cmap, limits, rng)
    best = min(path_cost(p, cmap, weights).c_path for p in plans)
    kw = dict(upper=best, limits=limits, weights=weights, speed_bins=16, max_levels=6, speed_only_fallback=False)
    free = corridor_lower_bound(cmap, theta0, 0.0, **kw)
    # room for 80 % of level 2's cells: without targets the search stops after level 1
    room = 0.8 * free.levels[2]["cells"]
    stopped = corridor_lower_bound(cmap, theta0, 0.0, max_cells=room, **kw)
    assert len(stopped.levels) == 2 and stopped.levels[-1]["stop"] == "cells"
    assert stopped.cap == best
    # with targets the cells at the highest target whose split fits go on: fewer cells, a bound
    # capped at the target, never below the search that stopped, never above any plan
    cut = corridor_lower_bound(cmap, theta0, 0.0, max_cells=room, prune_targets=(0.25, 0.5, 0.75), **kw)
    hit = [lv for lv in cut.levels if "target" in lv]
    assert hit and len(cut.levels) > 2
    assert all(lv["cells"] <= room for lv in cut.levels[2:])
    assert cut.levels[1]["bound"] < hit[0]["target"] < best
    assert stopped.value <= cut.value <= cut.cap == min(lv["target"] for lv in hit) <= best
    assert cut.value <= best + 1e-9
    assert cut.levels[-1]["stop"] == "target"  # here the last level reached it: the bound is the target
    assert cut.value == cut.cap <= cut.levels[-1]["bound"]
    # the comparison's bound with the envelope on top respects the target too
    lb = plan_lower_bound(cmap, theta0, 0.0, opt, limits, weights, plain_speed_bins=32, speed_bins=16,
                          max_levels=6, max_cells=room, speed_only_fallback=False, prune_targets=(0.5,))
    env = next(lv for lv in lb.levels if lv.get("envelope"))
    assert any("target" in lv for lv in lb.levels)
    assert env["bound"] <= min(lv["target"] for lv in lb.levels if "target" in lv) + 1e-9
    assert lb.value <= best + 1e-9
    for bad in ((0.0,), (1.0,), (float("nan"),), (-0.5, 0.5)):
        with pytest.raises(ValueError, match="prune_targets must be fractions strictly between 0 and 1"):
            corridor_lower_bound(cmap, theta0, 0.0, upper=best, prune_targets=bad)


def test_a_target_reached_early_is_retried_higher_and_every_result_stays_a_bound(monkeypatch):
    # a clock that ticks once per reading makes the time budget's decisions the same on every
    # machine (a level takes one tick), and a pessimistic growth per level makes the first
    # choice take a low target, which the next level then reaches: the retry's case
    import itertools
    import time

    from scancell.planning import lower_bound

    cmap, theta0 = random_map(103, n_angles=36, n_locations=40, dt=0.2)
    limits, weights = TableLimits(), CostWeights(c_pause=5.0)
    opt = plan_optimal(cmap, theta0, 0.0, limits, weights, policy_start=False)
    best = path_cost(opt, cmap, weights).c_path
    ticks = itertools.count()
    monkeypatch.setattr(time, "perf_counter", lambda: float(next(ticks)))
    monkeypatch.setitem(lower_bound.LEVEL_CELL_GROWTH, "both", 30.0)
    monkeypatch.setitem(lower_bound.LEVEL_CELL_GROWTH, "speed", 60.0)
    # a loose incumbent: a wrong cap (the incumbent's cost where a target was in force) would
    # show as a bound above the optimum's cost
    kw = dict(upper=1.3 * best, limits=limits, weights=weights, speed_bins=16, max_levels=8)
    retried, gained = 0, 0
    for budget in range(10, 90, 5):
        plain = corridor_lower_bound(cmap, theta0, 0.0, time_budget=budget, **kw)
        cut = corridor_lower_bound(cmap, theta0, 0.0, time_budget=budget, prune_targets=(0.25, 0.5, 0.75), **kw)
        assert plain.value - 1e-9 <= cut.value <= min(cut.cap, best + 1e-9), budget
        gained += cut.value > plain.value + 1e-6
        for lv in cut.levels:
            if "retry_target" in lv:  # the level reached its target; the retry prunes higher
                retried += 1
                assert lv["stop"] == "target"
    assert retried > 0 and gained > 0

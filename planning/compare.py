"""The planner comparison (``scancell compare``): every planner on a suite of maps,
scored by the one ``path_cost`` against the optimum, with a certified lower bound of
the continuous problem per map, a table per planner (median / p90 / worst ratio to
the optimum, pauses, peak |a|, time per step), the paper's findings checked, and
PNG figures.  The optimum scored is ``plan_optimal``'s refined plan, or, when the
lower bound's envelope QP finds a cheaper one on the way (``plan_lower_bound``), that
plan (``info['refined_from'] == 'envelope_qp'``; its time includes the bound's).

Suites: ``unseen`` (``suite_maps.unseen_suite``: three sizes, 10-40 % forbidden,
maps that need pauses, reversal corridors; a generator the planners were not tuned
on) and ``random`` (the predefined patterns on the default cell, ``pattern_maps``,
the one place the real map builder is plugged in, plus seeded ``random_maps``).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from scancell.limits import BOUND_SECONDS
from scancell.planning.baselines import plan_local_maxima, plan_still
from scancell.planning.cost import path_cost
from scancell.planning.lower_bound import continuous_lower_bound, plan_lower_bound
from scancell.planning.optimal import plan_optimal
from scancell.planning.optimal_policy import OptimalPolicyStepper, plan_policy
from scancell.planning.random_maps import random_map
from scancell.planning.ray_shooting import VALUE_PARAMS, RayShootingParams, plan_ray_shooting
from scancell.planning.smoothing import smooth
from scancell.planning.table_trajectory import CostWeights, TableLimits
from scancell.units import deg_to_rad, rad_to_deg

# The paper's evalpath rule for a ray that hits black: a constant C_big.
RS_PAPER_PENALTY = RayShootingParams(growing_penalty=False)
PLANNER_NAMES = ("optimum_refined", "optimum_lattice", "policy", "ray_shooting", "ray_shooting+value",
                 "ray_shooting_paper_penalty", "ray_shooting+smoothed", "local_maxima", "still")
ONLINE = {"policy", "ray_shooting", "ray_shooting+value", "ray_shooting_paper_penalty", "still"}


def pattern_maps(n_angles: int = 120, progress: bool = False):
    """Maps of every predefined pattern on the default cell, each on the workpiece it
    suits: [(name, cmap, theta0)].  THE plug-in point of the real map builder:
    returns [] with a note if it is unavailable."""
    try:
        from scancell.models.cell import WORKPIECES
        from scancell.planning.configuration_map import build_configuration_map
        from scancell.planning.scan_paths import DEFAULT_PATTERN, PATTERNS, predefined_path
    except ImportError as err:
        print(f"compare: pattern maps unavailable ({err}); random maps only")
        return []
    out = []
    for pattern in PATTERNS:
        wp = next((n for n, w in WORKPIECES.items() if DEFAULT_PATTERN.get(w.kind) == pattern), "cylinder")
        try:
            cmap = build_configuration_map(predefined_path(wp, pattern), n_angles=n_angles, progress=progress)
        except ValueError as err:
            print(f"compare: pattern {pattern} on {wp}: {err}")
            continue
        out.append((f"{pattern}/{wp}", cmap, cmap.brightest_angle()))
    return out


def build_suite(kind: str = "unseen", n_random: int = 20, seed: int = 0, patterns: bool = True,
                n_angles: int = 120, random_shape=(180, 300), per_size: int = 12):
    """[(name, cmap, theta0)] of the ``unseen`` or ``random`` suite (module docstring)."""
    if kind == "unseen":
        from scancell.planning.suite_maps import unseen_suite

        return unseen_suite(seed=9000 + seed, per_size=per_size)
    if kind != "random":
        raise ValueError(f"unknown suite {kind!r}: choose 'unseen' or 'random'")
    suite = pattern_maps(n_angles) if patterns else []
    for i in range(n_random):
        cmap, theta0 = random_map(seed + i, n_angles=random_shape[0], n_locations=random_shape[1])
        suite.append((f"random/{seed + i}", cmap, theta0))
    return suite


def run_planners(cmap, theta0, limits, weights, record_rays=()):
    """{name: trajectory or the ValueError it raised} for every planner."""
    out = {}
    calls = (("optimum_refined", plan_optimal, {}),
             ("policy", plan_policy, {}),
             ("ray_shooting", plan_ray_shooting, dict(record_rays=record_rays)),
             ("ray_shooting+value", plan_ray_shooting, dict(params=VALUE_PARAMS)),
             ("ray_shooting_paper_penalty", plan_ray_shooting, dict(params=RS_PAPER_PENALTY)),
             ("local_maxima", plan_local_maxima, {}),
             ("still", plan_still, {}))
    for name, fn, kw in calls:
        try:
            out[name] = fn(cmap, theta0, 0.0, limits=limits, weights=weights, **kw)
        except ValueError as err:
            out[name] = err
    opt = out["optimum_refined"]
    if not isinstance(opt, Exception):
        lat = opt.info["lattice_trajectory"]
        lat.info = dict(time=opt.info["lattice_time"])
        out["optimum_lattice"] = lat
    rs = out["ray_shooting"]
    if not isinstance(rs, Exception):
        t0 = time.perf_counter()
        sm = smooth(rs, cmap, limits, weights)
        sm.info["time"] = rs.info["time"] + time.perf_counter() - t0
        out["ray_shooting+smoothed"] = sm
    return out


def score(traj, cmap, limits, weights) -> dict:
    c = path_cost(traj, cmap, weights)
    om_x, a_x = traj.limit_excess(limits)
    a = np.delete(traj.accel, list(traj.pauses)) if traj.pauses else traj.accel
    elapsed = float(traj.info.get("time", np.nan))
    return dict(c_path=c.c_path, c_acc=c.c_acc, c_gray=c.c_gray, pauses=len(traj.pauses), min_f=c.min_value,
                n_black=c.n_black, peak_a_deg=float(rad_to_deg(np.max(np.abs(a), initial=0.0))),
                peak_jerk_deg=float(rad_to_deg(traj.jerk_peak())), omega_excess=om_x, accel_excess=a_x,
                time=elapsed, time_per_step=elapsed / max(traj.n - 1, 1))


def _check_jobs(jobs):
    if not (isinstance(jobs, (int, np.integer)) and jobs >= 1):
        raise ValueError(f"jobs must be a whole number >= 1, got {jobs!r}")


def compare(suite, limits=None, weights=None, plot_dir=None, n_plots: int = 3, lower_bound: bool = True, log=print,
            optima: dict | None = None, bound_seconds: float = BOUND_SECONDS, jobs: int = 1, plot_names=None):
    """Every planner on every map of ``suite`` (rows for ``summarize``); ``optima``,
    if given, is filled with the optimum plan of each map (by name); ``bound_seconds``:
    the lower bound's time budget per map location (deeper levels, tighter bound);
    ``jobs``: the maps split over that many processes (round robin), the rows in the
    suite's order whatever finishes first.  The bound's budget is wall-clock time, so
    its figures depend on the load: on 2 cores, 2 jobs take about half the time and
    give each map about half the CPU; the processes log with ``print`` (or not at all
    when ``log`` is None).  The first ``n_plots`` maps are drawn (or those
    named in ``plot_names``)."""
    limits, weights = limits or TableLimits(), weights or CostWeights()
    _check_jobs(jobs)
    if plot_names is None:
        plot_names = {name for name, *_ in suite[:n_plots]}
    if jobs > 1 and len(suite) > 1:
        return _compare_in_processes(suite, int(jobs), optima, dict(
            limits=limits, weights=weights, plot_dir=plot_dir, lower_bound=lower_bound, log=print if log else None,
            bound_seconds=bound_seconds, plot_names=set(plot_names)))
    rows = []
    for i, (name, cmap, theta0) in enumerate(suite):
        n = cmap.n_locations
        want_plot = plot_dir is not None and name in plot_names
        rays_at = [n // 5, n // 2, (4 * n) // 5] if want_plot else ()
        trajs = run_planners(cmap, theta0, limits, weights, record_rays=rays_at)
        opt = trajs["optimum_refined"]
        opt_cost = None if isinstance(opt, Exception) else path_cost(opt, cmap, weights).c_path
        if optima is not None and opt_cost is not None:
            optima[name] = opt
        lb = None
        if lower_bound:
            t0 = time.perf_counter()
            if opt_cost is None:  # no incumbent: the plain cell relaxation
                lb, levels = continuous_lower_bound(cmap, theta0, 0.0, limits, weights), []
            else:  # branch-and-bound over corridors, the refined optimum as incumbent
                res = plan_lower_bound(cmap, theta0, 0.0, opt, limits, weights,
                                       time_budget=bound_seconds * cmap.n_locations)
                lb, levels = res.value, res.levels
                if res.plan is not None:  # the bound's envelope QP found a cheaper plan: it is the optimum now
                    better = res.plan
                    better.info = dict(better.info, time=opt.info["time"] + time.perf_counter() - t0,
                                       lattice_trajectory=opt.info.get("lattice_trajectory"),
                                       lattice_time=opt.info.get("lattice_time"), previous_cost=opt_cost)
                    trajs["optimum_refined"] = opt = better
                    opt_cost = path_cost(opt, cmap, weights).c_path
                    if optima is not None:
                        optima[name] = opt
            rows.append(dict(map=name, planner="lower_bound", c_path=lb, time=time.perf_counter() - t0,
                             shape=list(cmap.values.shape), levels=levels))
        for planner in PLANNER_NAMES:
            tr = trajs.get(planner)
            row = dict(map=name, planner=planner, shape=list(cmap.values.shape))
            if tr is None:
                continue  # smoothing of a plan that failed
            if isinstance(tr, Exception):
                row["error"] = str(tr)
            else:
                row.update(score(tr, cmap, limits, weights))
                row["ratio"] = row["c_path"] / opt_cost if opt_cost else np.nan
                if lb:
                    row["over_lower_bound"] = row["c_path"] / lb
            rows.append(row)
        if log:
            got = {r["planner"]: r for r in rows if r["map"] == name}
            lb_txt = f"  lower bound {lb:8.2f} (gap {opt_cost / lb:.4f})" if lb and opt_cost else ""
            log(f"  {name:32s} optimum " + ("infeasible" if opt_cost is None else
                                            f"{opt_cost:8.2f} ({opt.info['time']:.1f} s)") + lb_txt
                + "  ratio RS {:.3f}  RS+V {:.3f}  policy {:.3f}".format(
                    *(got.get(p, {}).get("ratio", np.nan) for p in ("ray_shooting", "ray_shooting+value", "policy"))))
        if want_plot:
            _plots(plot_dir, name, cmap, trajs)
    return rows


def _compare_chunk(chunk, want_optima, kw, threads=None):
    """One process's share of ``compare`` (a module-level function, so it pickles), its
    numba kernels on ``threads`` threads (None: numba's default, one per core)."""
    if threads is not None:
        import numba

        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    optima = {} if want_optima else None
    return compare(chunk, optima=optima, **kw), optima


def _compare_in_processes(suite, jobs, optima, kw):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    chunks = [suite[k::jobs] for k in range(min(jobs, len(suite)))]
    # the cores shared out: each process's parallel kernels on its share, not one thread per core
    # each.  Faster on a fixed corridor run, but the full comparison's levels ran median 1.24x as
    # long as with one thread per core (docs/planners.md): to go before the next comparison
    threads = max(1, (os.cpu_count() or 1) // len(chunks))
    # spawn, not fork: numba's worker threads may already run in this process
    with ProcessPoolExecutor(len(chunks), mp_context=multiprocessing.get_context("spawn")) as pool:
        done = list(pool.map(_compare_chunk, chunks, [optima is not None] * len(chunks), [kw] * len(chunks),
                             [threads] * len(chunks)))
    by_map = {}
    for rows, got in done:
        for r in rows:
            by_map.setdefault(r["map"], []).append(r)
        if optima is not None:
            optima.update(got)
    return [r for name, *_ in suite for r in by_map.get(name, [])]


def _plots(out, name, cmap, trajs):
    from scancell.planning.plots import plot_map, plot_motion, plot_rays

    stem = name.replace("/", "_")
    ok = {k: v for k, v in trajs.items() if not isinstance(v, Exception)
          and k in ("optimum_refined", "policy", "ray_shooting", "ray_shooting+value", "local_maxima")}
    plot_map(cmap, ok, file=Path(out) / f"{stem}_map.png", title=f"{name}: planned table paths")
    motion = {k: ok[k] for k in ("optimum_refined", "ray_shooting", "local_maxima") if k in ok}
    plot_motion(motion, Path(out) / f"{stem}_motion.png", title=f"{name}: table motion (Fig. 7)")
    if "ray_shooting" in ok and ok["ray_shooting"].info.get("rays"):
        plot_rays(cmap, ok["ray_shooting"], Path(out) / f"{stem}_rays.png", title=name)


def _stats(values):
    v = np.asarray([x for x in values if np.isfinite(x)])
    if not v.size:
        return np.nan, np.nan, np.nan
    return float(np.median(v)), float(np.percentile(v, 90)), float(v.max())


def summarize(rows) -> tuple[str, dict]:
    """The per-planner table and the findings (dict)."""
    lines = [f"{'planner':28s} {'maps':>4s} {'C_path / optimum':>24s} {'pauses':>6s} {'peak|a|':>8s} "
             f"{'min f_R':>7s} {'ms/step':>8s} {'total s':>8s}",
             f"{'':28s} {'':>4s} {'median     p90   worst':>24s} {'total':>6s} {'deg/s2':>8s} "
             f"{'min':>7s} {'median':>8s} {'median':>8s}"]
    by = {p: [r for r in rows if r["planner"] == p and "c_path" in r] for p in PLANNER_NAMES}
    for p, rs in by.items():
        if not rs:
            continue
        med, p90, worst = _stats([r["ratio"] for r in rs])
        lines.append(f"{p:28s} {len(rs):4d} {med:8.3f} {p90:7.3f} {worst:7.3f} "
                     f"{sum(r['pauses'] for r in rs):6d} {max(r['peak_a_deg'] for r in rs):8.1f} "
                     f"{min(r['min_f'] for r in rs):7.3f} "
                     f"{1000 * float(np.median([r['time_per_step'] for r in rs])):8.3f} "
                     f"{float(np.median([r['time'] for r in rs])):8.3f}")
    errors = [r for r in rows if "error" in r]
    for r in errors:
        lines.append(f"  {r['planner']} on {r['map']}: {r['error']}")

    def pair(a, b, key):
        va = {r["map"]: r[key] for r in by[a]}
        vb = {r["map"]: r[key] for r in by[b]}
        return [(va[m], vb[m]) for m in va if m in vb]

    others = [r for r in rows if "ratio" in r and r["planner"] not in ("optimum_refined",) and np.isfinite(r["ratio"])]
    acc = pair("local_maxima", "ray_shooting", "c_acc")
    jerk = pair("ray_shooting", "ray_shooting+smoothed", "peak_jerk_deg")
    lm = by["local_maxima"]
    gap = [r["over_lower_bound"] for r in by["optimum_refined"] if "over_lower_bound" in r]
    gap_lat = [r["over_lower_bound"] for r in by["optimum_lattice"] if "over_lower_bound" in r]
    rs_planned = {r["map"] for r in by["ray_shooting"]}
    findings = dict(
        maps=len({r["map"] for r in rows}),
        optimum_infeasible=[r["map"] for r in rows if r["planner"] == "optimum_refined" and "error" in r],
        optimum_raised_where_ray_shooting_planned=[r["map"] for r in rows if r["planner"] == "optimum_refined"
                                                   and "error" in r and r["map"] in rs_planned],
        optimum_beaten=[(r["map"], r["planner"], r["ratio"]) for r in others if r["ratio"] < 1.0 - 1e-9],
        min_ratio_others=min((r["ratio"] for r in others), default=np.nan),
        ratio={p: dict(zip(("median", "p90", "worst"), _stats([r["ratio"] for r in by[p]]))) for p in by if by[p]},
        refined_over_lower_bound=dict(zip(("median", "p90", "worst"), _stats(gap))),
        lattice_over_lower_bound=dict(zip(("median", "p90", "worst"), _stats(gap_lat))),
        pauses={p: sum(r["pauses"] for r in by[p]) for p in by if by[p]},
        local_maxima_cacc_over_ray_shooting_median=float(np.median([a / max(b, 1e-12) for a, b in acc])) if acc else np.nan,
        local_maxima_excess_speed_max=max((r["omega_excess"] for r in lm), default=np.nan),
        local_maxima_excess_accel_max=max((r["accel_excess"] for r in lm), default=np.nan),
        smoothing_peak_jerk_before_after_median=(float(np.median([a for a, _ in jerk])),
                                                 float(np.median([b for _, b in jerk]))) if jerk else None,
    )
    lines.append("")
    lines.append(f"findings over {findings['maps']} maps:")
    for p in ("ray_shooting", "ray_shooting+value", "ray_shooting_paper_penalty", "policy"):
        if p in findings["ratio"]:
            s = findings["ratio"][p]
            lines.append(f"  {p} / optimum: median {s['median']:.3f}, p90 {s['p90']:.3f}, worst {s['worst']:.3f}")
    g, gl = findings["refined_over_lower_bound"], findings["lattice_over_lower_bound"]
    if np.isfinite(g["median"]):
        lines.append(f"  gap to the certified lower bound: refined optimum median {g['median']:.4f}, worst "
                     f"{g['worst']:.4f}; lattice optimum median {gl['median']:.4f}, worst {gl['worst']:.4f}")
    else:
        lines.append("  gap to the certified lower bound: not computed (no map with both a refined optimum and a "
                     "bound, e.g. --no-lower-bound)")
    lines.append(f"  no optimum on: {findings['optimum_infeasible'] or 'none'}; raised where Ray Shooting planned: "
                 f"{findings['optimum_raised_where_ray_shooting_planned'] or 'never'}")
    lines.append(f"  optimum <= every other planner: {'yes' if not findings['optimum_beaten'] else 'NO'}; "
                 f"smallest other/optimum ratio {findings['min_ratio_others']:.4f}")
    for m, p, r in findings["optimum_beaten"]:
        lines.append(f"    beaten on {m} by {p}: ratio {r:.4f}")
    lines.append(f"  local maxima C_acc / Ray Shooting C_acc: median "
                 f"{findings['local_maxima_cacc_over_ray_shooting_median']:.3g}; local maxima breaks the limits "
                 f"by up to {findings['local_maxima_excess_speed_max']:.1f}x speed, "
                 f"{findings['local_maxima_excess_accel_max']:.1f}x acceleration")
    if jerk:
        b, a = findings["smoothing_peak_jerk_before_after_median"]
        lines.append(f"  smoothing Ray Shooting: peak |da| median {b:.2f} -> {a:.2f} deg/s^2")
    return "\n".join(lines), findings


ROBUST_KINDS = ("clean", "start", "pushed", "measured", "pushed_v_only", "measured_v_only")


def policy_robustness(suite, limits=None, weights=None, noise_deg_s: float = 0.5, start_deg: float = 1.0,
                      seed: int = 0, optima: dict | None = None, log=print) -> list[dict]:
    """The closed-loop policy run offline from a disturbed start (angle + up to
    ``start_deg``, speed 1 deg/s) with speed noise of ``noise_deg_s`` (rms, each step)
    on the table's true speed ("pushed") or on its measurement only ("measured"),
    against the offline optimum from the undisturbed start.  The policy follows that
    optimum (``reference``) and filters the speed; "start" is the disturbed start
    with no noise (what the start alone costs), "clean" the undisturbed run, and
    the ``*_v_only`` kinds the policy on V alone with no filter (as before the
    reference and the estimator), with the same noise sequences.  ``optima``: the
    optimum plans by map name, if already computed."""
    import dataclasses

    from scancell.planning.optimal_policy import OptimalPolicyParams

    limits, weights = limits or TableLimits(), weights or CostWeights()
    rows = []
    for name, cmap, theta0 in suite:
        opt_traj = (optima or {}).get(name) or plan_optimal(cmap, theta0, 0.0, limits, weights)
        opt = path_cost(opt_traj, cmap, weights).c_path
        stepper = OptimalPolicyStepper(cmap, limits, weights, reference=opt_traj)
        v_only = stepper.with_options(reference=None,
                                      params=dataclasses.replace(OptimalPolicyParams(), speed_noise=0.0))
        rng = np.random.default_rng([seed, len(rows)])
        th0 = theta0
        for _ in range(20):  # a disturbed start that is still allowed
            cand = theta0 + deg_to_rad(rng.uniform(-start_deg, start_deg))
            if cmap.inrange(cand, 0):
                th0 = cand
                break
        om0 = deg_to_rad(1.0)
        kicks = deg_to_rad(noise_deg_s) * rng.standard_normal(cmap.n_locations)  # one sequence for every kind
        noise = lambda k, th, om: (th, om + kicks[k])  # noqa: E731
        row = dict(map=name, optimum=opt, tables_s=stepper.table_time, table_mb=stepper.table_bytes / 1e6)
        runs = dict(clean=(stepper, theta0, 0.0, {}), start=(stepper, th0, om0, {}),
                    pushed=(stepper, th0, om0, dict(disturb=noise)), measured=(stepper, th0, om0, dict(measure=noise)),
                    pushed_v_only=(v_only, th0, om0, dict(disturb=noise)),
                    measured_v_only=(v_only, th0, om0, dict(measure=noise)))
        for kind, (st, a, b, kw) in runs.items():
            tr = plan_policy(cmap, a, b, limits, weights, stepper=st, **kw)
            c = path_cost(tr, cmap, weights)
            row[kind] = c.c_path / opt
            row[f"{kind}_black"] = c.n_black
            row[f"{kind}_ms_per_step"] = 1000 * tr.info["time_per_step"]
        rows.append(row)
        if log:
            log(f"  {name:32s} policy/optimum clean {row['clean']:.3f}  start {row['start']:.3f}  "
                f"pushed {row['pushed']:.3f} (V only {row['pushed_v_only']:.3f})  measured {row['measured']:.3f} "
                f"(V only {row['measured_v_only']:.3f})  tables {row['tables_s']:.2f} s {row['table_mb']:.0f} MB")
    return rows


def run_compare(out, suite: str = "unseen", n_maps: int = 20, seed: int = 0, patterns: bool = True,
                n_angles: int = 120, n_plots: int = 3, per_size: int = 12, lower_bound: bool = True,
                robustness: bool = True, log=print, bound_seconds: float = BOUND_SECONDS, jobs: int = 1) -> dict:
    """The whole ``scancell compare``: build the suite, run every planner, write
    compare.txt, compare.json and the PNG figures into ``out`` (a fresh run folder,
    swapped in whole); returns the findings."""
    from scancell.atomic import run_folder

    if not (np.isfinite(bound_seconds) and bound_seconds > 0):
        raise ValueError(f"the lower bound's time per location must be a positive number of seconds, got {bound_seconds!r}")
    _check_jobs(jobs)
    if n_maps < 0 or n_angles < 2 or per_size < 1:
        raise ValueError(f"the number of random maps must be >= 0 (got {n_maps}), of angles >= 2 (got {n_angles}) "
                         f"and of maps per size >= 1 (got {per_size})")
    log(f"building the {suite} suite ...")
    maps = build_suite(suite, n_maps, seed, patterns=patterns, n_angles=n_angles, per_size=per_size)
    if not maps:
        raise ValueError("empty suite: ask for at least one random map or the pattern maps")
    n_pattern = sum(not name.startswith(("random", "unseen")) for name, *_ in maps)
    with run_folder(out, replace_note=log) as run:
        log(f"planning on {len(maps)} maps ...")
        optima = {}
        rows = compare(maps, plot_dir=run.staging, n_plots=n_pattern + n_plots, lower_bound=lower_bound, log=log,
                       optima=optima, bound_seconds=bound_seconds, jobs=jobs)
        table, findings = summarize(rows)
        robust = []
        if robustness:
            log("closed-loop policy from a disturbed start with speed noise ...")
            robust = policy_robustness(maps, optima=optima, log=log)
            for kind in ROBUST_KINDS:
                v = [r[kind] for r in robust]
                findings[f"policy_{kind}_over_optimum"] = dict(zip(("median", "p90", "worst"), _stats(v)))
                findings[f"policy_{kind}_on_black"] = int(sum(r[f"{kind}_black"] for r in robust))
            findings["policy_tables_s"] = _stats([r["tables_s"] for r in robust])
            findings["policy_ms_per_step_worst"] = max(r["pushed_ms_per_step"] for r in robust)
            table += ("\n  closed-loop policy (offline, disturbed start, 0.5 deg/s speed noise) / optimum (it follows"
                      " the optimum and filters the speed; *_v_only: V alone, unfiltered):")
            for kind in ROBUST_KINDS:
                s = findings[f"policy_{kind}_over_optimum"]
                table += (f"\n    {kind:15s} median {s['median']:.4f}, p90 {s['p90']:.3f}, worst {s['worst']:.3f}, "
                          f"on black {findings[f'policy_{kind}_on_black']}")
            table += (f"\n    tables median {findings['policy_tables_s'][0]:.2f} s (worst "
                      f"{findings['policy_tables_s'][2]:.2f} s); per-step decision worst "
                      f"{findings['policy_ms_per_step_worst']:.3f} ms (median over a run)")
        log("\n" + table)
        (run.path("compare.txt")).write_text(table + "\n")
        (run.path("compare.json")).write_text(json.dumps(dict(rows=rows, robustness=robust, findings=findings),
                                                          indent=1, default=float))
    log(f"\nwrote {out}/compare.txt, compare.json and PNG figures")
    return findings

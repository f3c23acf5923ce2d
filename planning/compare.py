"""The planner comparison (``scancell compare``): every planner on a suite of maps,
scored by the one ``path_cost``, a table per planner, the paper's findings checked,
and PNG figures (map with paths, Fig. 7 motion, Fig. 8 rays).

The suite is the predefined patterns on the default cell (``pattern_maps``, the one
place the real map builder is plugged in) plus seeded random maps.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from scancell.planning.baselines import plan_local_maxima, plan_still
from scancell.planning.cost import path_cost
from scancell.planning.optimal import plan_optimal
from scancell.planning.random_maps import random_map
from scancell.planning.ray_shooting import plan_ray_shooting
from scancell.planning.smoothing import smooth
from scancell.planning.table_trajectory import CostWeights, TableLimits
from scancell.units import rad_to_deg

PLANNER_NAMES = ("optimal", "ray_shooting", "ray_shooting+smoothed", "local_maxima", "still")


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


def build_suite(n_random: int = 20, seed: int = 0, patterns: bool = True, n_angles: int = 120,
                random_shape=(180, 300)):
    suite = pattern_maps(n_angles) if patterns else []
    for i in range(n_random):
        cmap, theta0 = random_map(seed + i, n_angles=random_shape[0], n_locations=random_shape[1])
        suite.append((f"random/{seed + i}", cmap, theta0))
    return suite


def run_planners(cmap, theta0, limits, weights, record_rays=()):
    """{name: trajectory or the ValueError it raised} for every planner."""
    out = {}
    for name, fn in (("optimal", plan_optimal), ("ray_shooting", plan_ray_shooting),
                     ("local_maxima", plan_local_maxima), ("still", plan_still)):
        kw = dict(record_rays=record_rays) if name == "ray_shooting" else {}
        try:
            out[name] = fn(cmap, theta0, 0.0, limits=limits, weights=weights, **kw)
        except ValueError as err:
            out[name] = err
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
    return dict(c_path=c.c_path, c_acc=c.c_acc, c_gray=c.c_gray, pauses=len(traj.pauses), min_f=c.min_value,
                n_black=c.n_black, peak_a_deg=float(rad_to_deg(np.max(np.abs(traj.accel), initial=0.0))),
                peak_jerk_deg=float(rad_to_deg(traj.jerk_peak())), omega_excess=om_x, accel_excess=a_x,
                time=float(traj.info.get("time", np.nan)))


def compare(suite, limits=None, weights=None, plot_dir=None, n_plots: int = 3, log=print):
    limits, weights = limits or TableLimits(), weights or CostWeights()
    rows = []
    for i, (name, cmap, theta0) in enumerate(suite):
        n = cmap.n_locations
        want_plot = plot_dir is not None and i < n_plots
        rays_at = [n // 5, n // 2, (4 * n) // 5] if want_plot else ()
        trajs = run_planners(cmap, theta0, limits, weights, record_rays=rays_at)
        opt = trajs["optimal"]
        opt_cost = None if isinstance(opt, Exception) else path_cost(opt, cmap, weights).c_path
        for planner in PLANNER_NAMES:
            tr = trajs.get(planner)
            row = dict(map=name, planner=planner)
            if tr is None:
                continue  # smoothing of a plan that failed
            if isinstance(tr, Exception):
                row["error"] = str(tr)
            else:
                row.update(score(tr, cmap, limits, weights))
                row["ratio"] = row["c_path"] / opt_cost if opt_cost else np.nan
            rows.append(row)
        if log:
            rs = next(r for r in rows[-len(PLANNER_NAMES):] if r["planner"] == "ray_shooting")
            log(f"  {name:16s} {cmap.n_angles}x{n}  optimum "
                + ("infeasible" if opt_cost is None else f"{opt_cost:8.2f} ({opt.info['time']:.2f} s)")
                + f"  ray shooting {rs.get('c_path', np.nan):8.2f} pauses {rs.get('pauses', '-')}")
        if want_plot:
            _plots(plot_dir, name, cmap, trajs)
    return rows


def _plots(out, name, cmap, trajs):
    from scancell.planning.plots import plot_map, plot_motion, plot_rays

    stem = name.replace("/", "_")
    ok = {k: v for k, v in trajs.items() if not isinstance(v, Exception) and k != "ray_shooting+smoothed"}
    plot_map(cmap, ok, file=Path(out) / f"{stem}_map.png", title=f"{name}: planned table paths")
    motion = {k: ok[k] for k in ("optimal", "ray_shooting") if k in ok}
    if "ray_shooting+smoothed" in trajs:
        motion["ray_shooting+smoothed"] = trajs["ray_shooting+smoothed"]
    plot_motion(motion, Path(out) / f"{stem}_motion.png", title=f"{name}: table motion (Fig. 7)")
    if "ray_shooting" in ok and ok["ray_shooting"].info.get("rays"):
        plot_rays(cmap, ok["ray_shooting"], Path(out) / f"{stem}_rays.png", title=name)


def summarize(rows) -> tuple[str, dict]:
    """The per-planner table and the paper's findings (dict)."""
    lines = [f"{'planner':24s} {'maps':>4s} {'C_path/opt':>17s} {'C_acc':>10s} {'C_gray':>9s} {'pauses':>6s} "
             f"{'min f_R':>7s} {'peak|a|':>9s} {'peak|da|':>9s} {'time ms':>8s}",
             f"{'':24s} {'':>4s} {'median   worst':>17s} {'median':>10s} {'median':>9s} {'total':>6s} "
             f"{'min':>7s} {'deg/s2':>9s} {'deg/s2':>9s} {'median':>8s}"]
    by = {p: [r for r in rows if r["planner"] == p and "c_path" in r] for p in PLANNER_NAMES}
    for p, rs in by.items():
        if not rs:
            continue
        ratio = np.array([r["ratio"] for r in rs])
        ratio = ratio[np.isfinite(ratio)]
        med = lambda k: float(np.median([r[k] for r in rs]))  # noqa: E731
        lines.append(f"{p:24s} {len(rs):4d} {np.median(ratio) if ratio.size else np.nan:8.3f} "
                     f"{ratio.max() if ratio.size else np.nan:8.3f} {med('c_acc'):10.3g} {med('c_gray'):9.2f} "
                     f"{sum(r['pauses'] for r in rs):6d} {min(r['min_f'] for r in rs):7.3f} "
                     f"{max(r['peak_a_deg'] for r in rs):9.1f} {max(r['peak_jerk_deg'] for r in rs):9.1f} "
                     f"{1000 * med('time'):8.1f}")
    errors = [r for r in rows if "error" in r]
    for r in errors:
        lines.append(f"  {r['planner']} on {r['map']}: {r['error']}")

    def pair(a, b, key):
        va = {r["map"]: r[key] for r in by[a]}
        vb = {r["map"]: r[key] for r in by[b]}
        return [(va[m], vb[m]) for m in va if m in vb]

    others = [r for r in rows if "ratio" in r and r["planner"] != "optimal" and np.isfinite(r["ratio"])]
    rs_ratio = [r["ratio"] for r in by["ray_shooting"] if np.isfinite(r.get("ratio", np.nan))]
    acc = pair("local_maxima", "ray_shooting", "c_acc")
    jerk = pair("ray_shooting", "ray_shooting+smoothed", "peak_jerk_deg")
    lm = by["local_maxima"]
    findings = dict(
        maps=len({r["map"] for r in rows}),
        optimum_infeasible=[r["map"] for r in rows if r["planner"] == "optimal" and "error" in r],
        optimum_beaten=[(r["map"], r["planner"], r["ratio"]) for r in others if r["ratio"] < 1.0 - 1e-9],
        min_ratio_others=min((r["ratio"] for r in others), default=np.nan),
        ray_shooting_ratio_median=float(np.median(rs_ratio)) if rs_ratio else np.nan,
        ray_shooting_ratio_worst=float(np.max(rs_ratio)) if rs_ratio else np.nan,
        ray_shooting_pauses=sum(r["pauses"] for r in by["ray_shooting"]),
        still_pauses=sum(r["pauses"] for r in by["still"]),
        local_maxima_cacc_over_ray_shooting_median=float(np.median([a / max(b, 1e-12) for a, b in acc])) if acc else np.nan,
        local_maxima_excess_speed_max=max((r["omega_excess"] for r in lm), default=np.nan),
        local_maxima_excess_accel_max=max((r["accel_excess"] for r in lm), default=np.nan),
        smoothing_peak_jerk_before_after_median=(float(np.median([a for a, _ in jerk])),
                                                 float(np.median([b for _, b in jerk]))) if jerk else None,
        smoothing_lowered_peak_jerk_on=sum(b < a for a, b in jerk),
    )
    lines.append("")
    lines.append(f"findings over {findings['maps']} maps:")
    lines.append(f"  Ray Shooting / optimum: median {findings['ray_shooting_ratio_median']:.3f}, worst "
                 f"{findings['ray_shooting_ratio_worst']:.3f}; pauses {findings['ray_shooting_pauses']} "
                 f"(Algorithm 1 alone: {findings['still_pauses']})")
    lines.append(f"  no optimum (all-black column, or no pause-free lattice path) on: "
                 f"{findings['optimum_infeasible'] or 'none'}")
    lines.append(f"  optimum <= every other planner: {'yes' if not findings['optimum_beaten'] else 'NO'}; "
                 f"smallest other/optimum ratio {findings['min_ratio_others']:.4f}")
    for m, p, r in findings["optimum_beaten"]:
        lines.append(f"    beaten on {m} by {p}: ratio {r:.4f} (lattice discretization)")
    lines.append(f"  local maxima C_acc / Ray Shooting C_acc: median "
                 f"{findings['local_maxima_cacc_over_ray_shooting_median']:.3g}; local maxima breaks the limits "
                 f"by up to {findings['local_maxima_excess_speed_max']:.1f}x speed, "
                 f"{findings['local_maxima_excess_accel_max']:.1f}x acceleration")
    if jerk:
        b, a = findings["smoothing_peak_jerk_before_after_median"]
        lines.append(f"  smoothing: peak |da| median {b:.2f} -> {a:.2f} deg/s^2, lower on "
                     f"{findings['smoothing_lowered_peak_jerk_on']}/{len(jerk)} maps")
    return "\n".join(lines), findings


def run_compare(out, n_maps: int = 20, seed: int = 0, patterns: bool = True, n_angles: int = 120,
                n_plots: int = 3, log=print) -> dict:
    """The whole ``scancell compare``: build the suite, run every planner, write
    compare.txt, compare.json and the PNG figures into ``out``; returns the findings."""
    if n_maps < 0 or n_angles < 2:
        raise ValueError(f"the number of random maps must be >= 0 (got {n_maps}) and of angles >= 2 (got {n_angles})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log("building the suite ...")
    suite = build_suite(n_maps, seed, patterns=patterns, n_angles=n_angles)
    if not suite:
        raise ValueError("empty suite: ask for at least one random map or the pattern maps")
    n_pattern = sum(not name.startswith("random") for name, *_ in suite)
    log(f"planning on {len(suite)} maps ...")
    rows = compare(suite, plot_dir=out, n_plots=n_pattern + n_plots, log=log)
    table, findings = summarize(rows)
    log("\n" + table)
    (out / "compare.txt").write_text(table + "\n")
    (out / "compare.json").write_text(json.dumps(dict(rows=rows, findings=findings), indent=1, default=float))
    log(f"\nwrote {out}/compare.txt, compare.json and PNG figures")
    return findings


"""A third generator, for robustness rather than ratios: random *cells* (a map and
the table and cost settings it is planned with), none of which the planners were
tuned on.

Maps: smoothed Gaussian noise over the (angle, time) cylinder (wrapping in angle),
thresholded at a random forbidden fraction in [0, 60 %], the rest scaled to (0.05, 1];
in a third of them one to three full walls with a narrow gap (a pause, or a precise
pass); every location keeps a free angle.  Sizes 36-720 angles x 5-400 locations,
dt in {0.05, 0.1, 0.2, 0.25, 0.5} s.  Settings: omega_max 5-90 deg/s, accel_max
10-300 deg/s^2 (so a table can be fast for its acceleration), k_a 0-30, k_w 0-5,
c_pause 0-200, c_turn 0 or 0-20 per rad; the start a free cell of location 0, off
its centre, at rest or (a third) moving at up to 0.8 omega_max.  ``bench/planner_sweep.py`` runs every planner on them and checks the
invariants (docs/planners.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from scancell.planning.configuration_map import ConfigurationMap
from scancell.planning.table_trajectory import CostWeights, TableLimits


@dataclass
class RandomCell:
    name: str
    cmap: ConfigurationMap
    theta0: float
    limits: TableLimits
    weights: CostWeights
    omega0: float = 0.0


def random_cell(seed: int, max_angles: int = 720, max_locations: int = 400) -> RandomCell:
    """One random cell (module docstring); ``max_*`` cap the size (for quick tests)."""
    rng = np.random.default_rng([seed, 104729])
    sizes = [n for n in (36, 72, 90, 180, 360, 720) if n <= max_angles] or [max_angles]
    na = int(rng.choice(sizes))
    nl = int(rng.integers(5, max(6, max_locations)))
    dt = float(rng.choice([0.05, 0.1, 0.2, 0.25, 0.5]))
    noise = rng.normal(size=(na, nl))
    f = ndimage.gaussian_filter(noise, (rng.uniform(1, na / 8), rng.uniform(1, max(1.5, nl / 6))),
                                mode=("wrap", "nearest"))
    f = (f - f.min()) / (np.ptp(f) + 1e-12)
    thr = np.quantile(f, rng.uniform(0.0, 0.6))
    v = np.where(f >= thr, 0.05 + 0.95 * (f - thr) / (1 - thr + 1e-12), 0.0)
    if rng.uniform() < 1 / 3:  # full walls with one narrow gap
        for _ in range(int(rng.integers(1, 4))):
            j, g = int(rng.integers(0, nl)), int(rng.integers(0, na))
            w = int(rng.integers(1, max(2, na // 20)))
            col = np.zeros(na)
            col[[(g + k) % na for k in range(w)]] = 0.5
            v[:, j] = col
    for j in np.flatnonzero((v > 0).sum(axis=0) == 0):
        v[rng.integers(na), j] = 0.3
    cmap = ConfigurationMap.from_array(v, dt, meta=dict(kind="random_cell", seed=int(seed)))
    limits = TableLimits(omega_max=math.radians(rng.uniform(5, 90)), accel_max=math.radians(rng.uniform(10, 300)))
    weights = CostWeights(k_a=rng.uniform(0, 30), k_w=rng.uniform(0, 5), c_pause=rng.uniform(0, 200),
                          c_turn=float(rng.choice([0.0, rng.uniform(0, 20)])))
    free = np.flatnonzero(v[:, 0] > 0)
    theta0 = float(((free[rng.integers(free.size)] + rng.uniform(-0.4, 0.4)) * cmap.d_theta) % math.tau)
    # a third of the cells start moving (a re-plan mid-scan), at a speed off any grid
    omega0 = float(rng.uniform(-0.8, 0.8) * limits.omega_max) if rng.uniform() < 1 / 3 else 0.0
    return RandomCell(name=f"cell/{seed}/{na}x{nl}/dt{dt:g}", cmap=cmap, theta0=theta0, limits=limits,
                      weights=weights, omega0=omega0)


PLANNERS = ("ray_shooting", "ray_shooting+value", "optimum", "policy")


def check_cell(cell: RandomCell, bound_bins: int = 30) -> dict:
    """Every planner on one cell, and the invariants: every plan obeys the limits and
    Eq. 3-4 and stays off black; the optimum exists wherever another planner plans
    and is <= each of them; the plain cell-relaxation bound is <= the optimum; a
    planner that refuses says why with a ValueError.  Returns costs, errors, problems."""
    import time

    from scancell.planning.cost import path_cost
    from scancell.planning.lower_bound import continuous_lower_bound
    from scancell.planning.optimal import plan_optimal
    from scancell.planning.optimal_policy import plan_policy
    from scancell.planning.ray_shooting import VALUE_PARAMS, plan_ray_shooting

    c, th0, w0, lim, w = cell.cmap, cell.theta0, cell.omega0, cell.limits, cell.weights
    calls = {"ray_shooting": lambda: plan_ray_shooting(c, th0, w0, lim, w),
             "ray_shooting+value": lambda: plan_ray_shooting(c, th0, w0, lim, w, VALUE_PARAMS),
             "optimum": lambda: plan_optimal(c, th0, w0, lim, w),
             "policy": lambda: plan_policy(c, th0, w0, lim, w)}
    costs, errors, problems, times = {}, {}, [], {}
    tol = 1e-6
    for name in PLANNERS:
        t0 = time.perf_counter()
        try:
            tr = calls[name]()
        except ValueError as err:
            errors[name] = str(err)
            continue
        except Exception as err:  # noqa: BLE001 - anything but a clear refusal is a problem
            problems.append(f"{name} crashed: {type(err).__name__}: {err}")
            continue
        finally:
            times[name] = time.perf_counter() - t0
        pc = path_cost(tr, c, w)
        om, ac = np.asarray(tr.omega), np.asarray(tr.accel)
        if pc.n_black:
            problems.append(f"{name}: {pc.n_black} locations on black")
        if np.abs(om).max() > lim.omega_max * (1 + tol):
            problems.append(f"{name}: |omega| {np.abs(om).max():.6g} above omega_max {lim.omega_max:.6g}")
        if ac.size and np.abs(ac).max() > lim.accel_max * (1 + tol):
            problems.append(f"{name}: |a| {np.abs(ac).max():.6g} above accel_max {lim.accel_max:.6g}")
        if len(om) and max(tr.motion_errors(), default=0.0) > 1e-6:
            problems.append(f"{name}: Eq. 3-4 residual {max(tr.motion_errors()):.3g}")
        if not np.isfinite(pc.c_path):
            problems.append(f"{name}: cost {pc.c_path}")
        costs[name] = float(pc.c_path)
    if "optimum" in costs:
        for name, v in costs.items():
            if v < costs["optimum"] * (1 - 1e-9) - 1e-12:
                problems.append(f"{name} {v:.9g} below the optimum {costs['optimum']:.9g}")
        try:
            lb = continuous_lower_bound(c, th0, w0, lim, w, speed_bins=bound_bins)
            costs["lower_bound"] = float(lb)
            if lb > costs["optimum"] * (1 + 1e-9) + 1e-12:
                problems.append(f"lower bound {lb:.9g} above the optimum {costs['optimum']:.9g}")
        except ValueError as err:
            errors["lower_bound"] = str(err)
    elif costs:
        problems.append(f"the optimum refused ({errors.get('optimum')}) where {sorted(costs)} planned")
    return dict(costs=costs, errors=errors, problems=problems, times=times)

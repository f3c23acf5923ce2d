"""Planner benchmarks, one run, both sides and the ratio printed.

- exact optimum (our layered DP) at the paper's 100 angles x 100 steps x 100 speeds,
  and at 360 x 1000 x 65 speeds with a +-10-step speed-change neighbourhood
  (21 accelerations), time and peak memory;
- scipy.sparse.csgraph.dijkstra on the same explicit graphs (graph build not
  counted), at 100^3 and at the largest 360-angle graph that fits in ~4 GB;
- Ray Shooting on 1000 locations (numba; first call = compile or cache load).

The graph sizes are the benchmark: the limits are chosen so the lattice has exactly
those sizes (d_omega = 2*d_theta/dt, omega_max = K*d_omega, a_max = 10*d_omega/dt).
Run: .venv/bin/python bench/planners.py
"""

from __future__ import annotations

import resource
import time
import tracemalloc

import numpy as np

from scancell.planning.cost import path_cost
from scancell.planning.optimal import dijkstra_optimum, lattice_graph, make_lattice, plan_optimal
from scancell.planning.random_maps import random_map
from scancell.planning.ray_shooting import plan_ray_shooting
from scancell.planning.table_trajectory import TableLimits

DT = 0.1


def lattice_limits(n_theta: int, half_speeds: int, m: int) -> TableLimits:
    d_omega = 2 * (2 * np.pi / n_theta) / DT
    return TableLimits(omega_max=half_speeds * d_omega * (1 + 1e-9), accel_max=m * d_omega / DT * (1 + 1e-9))


def ours(cmap, theta0, limits, n_theta, repeat=1):
    times = []
    for i in range(repeat):
        if i == 0:
            tracemalloc.start()
        t = time.perf_counter()
        traj = plan_optimal(cmap, theta0, 0.0, limits, n_theta=n_theta, refine=False)
        times.append(time.perf_counter() - t)
        if i == 0:
            _, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
    return traj, min(times), peak


def scipy_side(cmap, theta0, lat):
    t = time.perf_counter()
    graph = lattice_graph(cmap, theta0, lat)
    build = time.perf_counter() - t
    t = time.perf_counter()
    cost = dijkstra_optimum(cmap, theta0, lat, graph=graph)
    solve = time.perf_counter() - t
    return cost, build, solve, graph[0].nnz


def case(label, n_angles, n_loc, half_speeds, m, with_scipy=True, ours_only_check=None):
    cmap, theta0 = random_map(1, n_angles=n_angles, n_locations=n_loc, dt=DT)
    limits = lattice_limits(n_angles, half_speeds, m)
    traj, t_ours, peak = ours(cmap, theta0, limits, n_angles, repeat=3 if n_loc * n_angles <= 1e5 else 1)
    lat = traj.info["lattice"]
    print(f"{label}: {lat.n_theta} angles x {n_loc} steps x {lat.n_speeds} speeds = {lat.n_nodes(n_loc):,} nodes, "
          f"{2 * lat.m_max + 1} accelerations")
    print(f"  ours   layered DP     {t_ours:8.3f} s   peak traced memory {peak / 1e6:7.1f} MB   "
          f"cost {path_cost(traj, cmap).c_path:.6f}")
    if with_scipy:
        cost, build, solve, nnz = scipy_side(cmap, theta0, lat)
        print(f"  scipy  dijkstra       {solve:8.3f} s   ({nnz:,} edges; graph build {build:.1f} s not counted)   "
              f"cost {cost:.6f}")
        print(f"  ratio  scipy / ours   {solve / t_ours:8.1f} x   same optimum: "
              f"{abs(cost - path_cost(traj, cmap).c_path) < 1e-6 * cost}")
    return t_ours, peak


def main():
    print("== exact optimum")
    from scancell.planning.configuration_map import ConfigurationMap

    warm = ConfigurationMap.from_array(np.full((36, 10), 0.5), DT)
    t = time.perf_counter()
    plan_optimal(warm, 0.0, 0.0, refine=False)
    print(f"first call (numba compile or cache load of the DP kernel): {time.perf_counter() - t:.2f} s")
    case("paper's resolution", 100, 100, 50, 10)
    t, peak = case("large", 360, 1000, 32, 10, with_scipy=False)
    print(f"  targets: <= 3 s ({'ok' if t <= 3 else 'MISSED'}), peak <= 1 GB ({'ok' if peak <= 1e9 else 'MISSED'})")
    # The explicit graph is ~ 40 bytes per edge while built; 150 layers of the large
    # lattice (72M edges) is the largest that fits in ~4 GB.
    case("large, first 150 steps (largest explicit graph in ~4 GB)", 360, 150, 32, 10)
    print(f"  process max RSS so far {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6:.2f} GB")

    print("== Ray Shooting, 1000 locations, default limits and settings")
    cmap, theta0 = random_map(2, n_angles=360, n_locations=1000, dt=DT)
    t = time.perf_counter()
    plan_ray_shooting(cmap, theta0, 0.0)
    first = time.perf_counter() - t
    runs = []
    for _ in range(5):
        tr = plan_ray_shooting(cmap, theta0, 0.0)
        runs.append(tr.info["time"])
    print(f"  numba  {min(runs) * 1000:7.1f} ms total (best of 5; median {np.median(runs) * 1000:.1f} ms), "
          f"{len(tr.pauses)} pauses; first call {first * 1000:.0f} ms (numba compile or cache load)")
    from scancell.planning.ray_shooting import RayShootingParams

    tr_np = plan_ray_shooting(cmap, theta0, 0.0, params=RayShootingParams(use_numba=False))
    print(f"  numpy  {tr_np.info['time'] * 1000:7.1f} ms total   ratio numpy / numba "
          f"{tr_np.info['time'] / min(runs):.1f} x   target <= 50 ms: {'ok' if min(runs) <= 0.05 else 'MISSED'}")
    try:
        opt = plan_optimal(cmap, theta0, 0.0)
        print(f"  (default lattice optimum on the same map: {opt.info['time']:.2f} s, "
              f"Ray Shooting / optimum cost {path_cost(tr, cmap).c_path / path_cost(opt, cmap).c_path:.3f})")
    except ValueError as err:
        print(f"  (default lattice optimum on the same map: {err})")


if __name__ == "__main__":
    main()

"""Planner benchmarks, one run, both sides and the ratio printed.  Every case states
its limits.

- the optimum (layered DP with pause edges; 4-bit decisions, two layers of float32 above
  20 M nodes; numba threads over a layer's speed rows)
  at the table's real limits (30 deg/s, 60 deg/s^2) with dt = 0.1 and 0.2 s, on
  360 x 480 (the default scan's size) and 360 x 5000 (a long scan): time and peak
  memory (each large case in its own process, its max RSS reported);
- scipy.sparse.csgraph.dijkstra on the same explicit graph (pause edges included;
  graph build not counted) where it fits in memory: the first 40 steps of the
  360-angle case at the real limits, and the paper's 100 angles x 100 steps x 101
  speeds (limits chosen to give exactly that lattice: its top speed is ~3600 deg/s);
- the closed-loop policy: cost-to-go tables (time, memory) and the per-step decision
  (following the refined optimum); under speed pushes beside re-planning the optimum
  from the true state at every step;
- Ray Shooting (paper defaults and the +value option), time per step.

Run: .venv/bin/python bench/planners.py   (figures on a shared machine are pessimistic)
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time

import numpy as np

from scancell.planning.cost import path_cost
from scancell.planning.optimal import dijkstra_optimum, lattice_graph, make_lattice, plan_optimal
from scancell.planning.random_maps import random_map
from scancell.planning.table_trajectory import TableLimits
from scancell.units import rad_to_deg

REAL = TableLimits()  # 30 deg/s, 60 deg/s^2


def limits_text(limits: TableLimits, dt: float) -> str:
    return (f"omega_max {rad_to_deg(limits.omega_max):.4g} deg/s, accel_max {rad_to_deg(limits.accel_max):.4g} deg/s^2, "
            f"dt {dt:g} s")


def _optimum_case(n_angles: int, n_loc: int, dt: float) -> dict:
    """Run in a child process: the optimum's DP on one map, time and max RSS; the
    fastest of 3 runs (2 above 1000 locations: one run of the long scan was at the mercy
    of the shared machine's other jobs)."""
    cmap, theta0 = random_map(1, n_angles=n_angles, n_locations=n_loc, dt=dt)
    warm = random_map(2, n_angles=36, n_locations=10, dt=dt)[0]
    plan_optimal(warm, 0.0, 0.0, refine=False)  # numba cache load
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    times, cpu = [], []
    for _ in range(3 if n_loc <= 1000 else 2):
        t, c = time.perf_counter(), time.process_time()
        traj = plan_optimal(cmap, theta0, 0.0, REAL, refine=False)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    lat = traj.info["lattice"]
    import numba

    return dict(threads=numba.get_num_threads(), decision_mb=traj.info["decision_bytes"] / 1e6,
                time=min(times), cpu=min(cpu), dtype=traj.info["layer_dtype"], rss_gb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, rss0_gb=rss0 / 1e6,
                nodes=lat.n_nodes(n_loc), n_theta=lat.n_theta, speeds=lat.n_speeds, accels=2 * lat.m_max + 1,
                cost=path_cost(traj, cmap).c_path, pauses=len(traj.pauses))


def optimum_case(n_angles, n_loc, dt, target_s=None):
    import os

    from scancell import limits

    env = dict(os.environ)
    cells = n_loc * 31 * round(2 * 360 / (2 * dt))  # speeds x angles x locations of the default lattice
    if cells > limits.limit("MAX_LATTICE_CELLS", limits.MAX_LATTICE_CELLS):
        env["SCANCELL_MAX_LATTICE_CELLS"] = str(int(1.1 * cells))
        print(f"  (lattice of {cells:,} cells: above MAX_LATTICE_CELLS, raised for this case with "
              f"$SCANCELL_MAX_LATTICE_CELLS)")
    out = subprocess.run([sys.executable, __file__, "--case", str(n_angles), str(n_loc), str(dt)],
                         capture_output=True, text=True, check=True, env=env)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"  {n_angles} x {n_loc}, {limits_text(REAL, dt)}: lattice {r['n_theta']} angles x {r['speeds']} speeds x "
          f"{r['accels']} accelerations = {r['nodes']:,} nodes")
    verdict = "" if target_s is None else (f"   target <= {target_s:g} s: wall {'ok' if r['time'] <= target_s else 'MISSED'}"
                                           f", CPU {'ok' if r['cpu'] <= target_s else 'MISSED'}")
    print(f"    optimum (DP, pauses included) {r['time']:7.3f} s wall, {r['cpu']:.3f} s CPU ({r['dtype']} layers, "
          f"{r['threads']} threads, decisions {r['decision_mb']:.0f} MB)"
          f"   process max RSS {r['rss_gb']:.2f} GB "
          f"(before the DP {r['rss0_gb']:.2f} GB)   {r['pauses']} pauses{verdict}")
    return r


def versus_scipy(label, cmap, theta0, limits, n_theta=None):
    plan_optimal(cmap, theta0, 0.0, limits, n_theta=n_theta, refine=False)
    t = time.perf_counter()
    traj = plan_optimal(cmap, theta0, 0.0, limits, n_theta=n_theta, refine=False)
    ours = time.perf_counter() - t
    lat = traj.info["lattice"]
    t = time.perf_counter()
    graph = lattice_graph(cmap, theta0, lat)
    build = time.perf_counter() - t
    t = time.perf_counter()
    ref = dijkstra_optimum(cmap, theta0, lat, graph=graph)
    solve = time.perf_counter() - t
    print(f"  {label}: {limits_text(limits, cmap.dt)}; {lat.n_theta} angles x {cmap.n_locations} steps x "
          f"{lat.n_speeds} speeds = {lat.n_nodes(cmap.n_locations):,} nodes, {2 * lat.m_max + 1} accelerations")
    print(f"    ours   layered DP       {ours:8.3f} s   cost {traj.info['lattice_cost']:.6f}")
    print(f"    scipy  dijkstra         {solve:8.3f} s   ({graph[0].nnz:,} edges incl. pause edges; build {build:.1f} s "
          f"not counted)   cost {ref:.6f}")
    same = abs(ref - traj.info["lattice_cost"]) <= 1e-9 * ref
    print(f"    ratio  scipy / ours     {solve / ours:8.1f} x   same optimum: {same}   target >= 20x: "
          f"{'ok' if solve / ours >= 20 else 'MISSED'}")


REPEATS = 5  # decisions per step in policy_case


def policy_case(n_angles, n_loc, dt):
    from scancell.planning.optimal_policy import OptimalPolicyStepper, plan_policy

    cmap, theta0 = random_map(1, n_angles=n_angles, n_locations=n_loc, dt=dt)
    OptimalPolicyStepper(random_map(2, n_angles=36, n_locations=10, dt=dt)[0])  # numba cache load
    c0 = time.process_time()
    st = OptimalPolicyStepper(cmap)
    cpu = time.process_time() - c0
    t0 = time.perf_counter()
    ref = plan_optimal(cmap, theta0, 0.0)
    ref_time = time.perf_counter() - t0
    st = st.with_options(reference=ref)
    tr = plan_policy(cmap, theta0, 0.0, stepper=st)
    states = []
    th, om = theta0 + 0.01, 0.02  # off the reference: the rejoin candidates are scored in full
    for k in range(0, n_loc - 1):
        states.append((th, om))
        s = st.step(k, th, om)
        th, om = s.theta_next, s.omega_next
    # Every step decided REPEATS times from the same state: a step's smallest time is
    # the decision's own cost; the single shots add what the OS does meanwhile (on a
    # shared 2-core machine, preemptions of 0.2-0.4 ms at random steps).
    per = np.empty((REPEATS, len(states)))
    for r in range(REPEATS):
        for k, (th, om) in enumerate(states):
            t = time.perf_counter()
            st.step(k, th, om)
            per[r, k] = time.perf_counter() - t
    per *= 1000
    own = per.min(axis=0)
    lat = st.tables.lattice
    print(f"  {n_angles} x {n_loc}, {limits_text(REAL, dt)}: tables {st.table_time:.3f} s wall, {cpu:.3f} s CPU "
          f"(target <= 0.5 s: wall {'ok' if st.table_time <= 0.5 else 'MISSED'}, CPU {'ok' if cpu <= 0.5 else 'MISSED'}),"
          f" {st.table_bytes / 1e6:.0f} MB float32 "
          f"({lat.n_theta} angles x {lat.n_speeds} speeds x {n_loc} locations); the refined optimum it follows "
          f"{ref_time:.2f} s wall (offline, once per map)")
    print(f"    decision per step (following the optimum), each step's own cost (fastest of {REPEATS}): median "
          f"{np.median(own):.3f} ms, worst step {own.max():.3f} ms (target <= 0.2 ms: "
          f"{'ok' if own.max() <= 0.2 else 'MISSED'}); single shots with the OS's preemptions: p99 "
          f"{np.percentile(per, 99):.3f} ms ({'ok' if np.percentile(per, 99) <= 0.2 else 'MISSED'}), "
          f"p99.9 {np.percentile(per, 99.9):.3f} ms, worst {per.max():.3f} ms; {len(tr.pauses)} pauses; "
          f"policy / optimum undisturbed {path_cost(tr, cmap).c_path / path_cost(ref, cmap).c_path:.4f}")


def pushes_case(seed: int = 60003, n_angles: int = 180, n_loc: int = 120, noise_deg_s: float = 0.5):
    """What 0.5 deg/s pushes on the table's true speed cost, both sides in one run: the
    policy (following the refined optimum, speed filter) against re-planning the
    refined optimum from the true state at *every* step (offline, ~0.3 s a step: no
    online planner can afford it), on one unseen-style map outside the compare suite."""
    from scancell.planning.configuration_map import ConfigurationMap
    from scancell.planning.optimal_policy import OptimalPolicyStepper, plan_policy
    from scancell.planning.suite_maps import unseen_map
    from scancell.planning.table_trajectory import TableTrajectory, step
    from scancell.units import deg_to_rad

    cmap, theta0 = unseen_map(seed, n_angles, n_loc, kind="field")
    opt = plan_optimal(cmap, theta0, 0.0)
    c_opt = path_cost(opt, cmap).c_path
    kicks = deg_to_rad(noise_deg_s) * np.random.default_rng(seed).standard_normal(cmap.n_locations)
    stepper = OptimalPolicyStepper(cmap, reference=opt)
    ours = plan_policy(cmap, theta0, 0.0, stepper=stepper, disturb=lambda k, th, om: (th, om + kicks[k]))
    t0 = time.perf_counter()
    n, th, om = cmap.n_locations, theta0, 0.0
    thetas, omegas, acc, pauses = [th], [om], [], []
    plan, i = None, 0
    for k in range(n - 1):
        sub = ConfigurationMap.from_array(cmap.values[:, k:], cmap.dt)
        try:
            plan, i = plan_optimal(sub, th, om, policy_start=False), 0
        except ValueError:  # no lattice path from this state (its speed is off the grid: no pause edges)
            i += 1  # keep to the last plan, open loop
        if i in plan.pauses:
            pauses.append(k)
            th, om, a = th + (plan.theta[i + 1] - plan.theta[i]), 0.0, 0.0
        else:
            a = plan.accel[i]
            th, om = step(th, om, a, cmap.dt)
            om = min(max(om + kicks[k], -REAL.omega_max), REAL.omega_max)
        thetas.append(th)
        omegas.append(om)
        acc.append(a)
    replan = TableTrajectory(theta=np.array(thetas), omega=np.array(omegas), accel=np.array(acc), dt=cmap.dt,
                             pauses=tuple(pauses))
    elapsed = time.perf_counter() - t0
    c_ours, c_re = path_cost(ours, cmap), path_cost(replan, cmap)
    print(f"  {n_angles} x {n_loc} unseen-style map (seed {seed}), pushes {noise_deg_s} deg/s rms each step "
          f"({limits_text(REAL, cmap.dt)}): executed / optimum  policy {c_ours.c_path / c_opt:.4f} "
          f"(on black {c_ours.n_black}), re-planning the optimum every step {c_re.c_path / c_opt:.4f} "
          f"(on black {c_re.n_black}; {elapsed / (n - 1):.2f} s a step); ratio policy / re-planning "
          f"{c_ours.c_path / c_re.c_path:.4f}")


def ray_shooting_case():
    from scancell.planning.ray_shooting import RayShootingParams, plan_ray_shooting

    cmap, theta0 = random_map(2, n_angles=360, n_locations=1000, dt=0.1)
    for label, params in (("paper defaults (p = 45, 21 rays)", RayShootingParams()),
                          ("+value option (p = 15, V at 10 speed steps)", RayShootingParams(terminal_value=True,
                                                                                           lookahead=15)),
                          ("numpy form of the defaults", RayShootingParams(use_numba=False))):
        plan_ray_shooting(cmap, theta0, 0.0, params=params)
        runs = []
        for _ in range(3):
            tr = plan_ray_shooting(cmap, theta0, 0.0, params=params)
            runs.append(tr.info["time"])
        print(f"  {label}: {min(runs) * 1000:7.1f} ms for 999 steps = {min(runs) / 999 * 1000:.3f} ms/step "
              f"({limits_text(REAL, 0.1)}; 360 x 1000){' (tables included)' if params.terminal_value else ''}")


def main():
    print("== the optimum at the table's real limits (each case in its own process)")
    optimum_case(360, 480, 0.2, target_s=0.3)
    optimum_case(360, 480, 0.1, target_s=0.3)
    r = optimum_case(360, 5000, 0.2, target_s=3.0)
    print(f"    memory target <= 1 GB: {'ok' if r['rss_gb'] <= 1.0 else 'MISSED'}")
    r = optimum_case(360, 5000, 0.1, target_s=3.0)
    print(f"    memory target <= 1 GB: {'ok' if r['rss_gb'] <= 1.0 else 'MISSED'}")
    print("== beside scipy's Dijkstra on the same graph (where the explicit graph fits)")
    cmap, theta0 = random_map(1, n_angles=360, n_locations=40, dt=0.2)
    versus_scipy("360 angles x first 40 steps at the real limits", cmap, theta0, REAL)
    cmap, theta0 = random_map(1, n_angles=100, n_locations=100, dt=0.1)
    d_omega = 2 * (2 * np.pi / 100) / 0.1
    paper = TableLimits(omega_max=50 * d_omega, accel_max=10 * d_omega / 0.1)  # make_lattice rounds with 1e-9 slack
    versus_scipy("the paper's 100 x 100 x 101 (a different problem: limits set to give that lattice)",
                 cmap, theta0, paper, n_theta=100)
    print("== closed-loop policy")
    policy_case(360, 480, 0.2)
    policy_case(360, 480, 0.1)
    pushes_case()
    print("== Ray Shooting")
    ray_shooting_case()


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--case":
        print(json.dumps(_optimum_case(int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]))))
    else:
        main()

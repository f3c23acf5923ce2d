"""Layout study on Dask distributed: throughput with 1 and 2 workers, engine overhead,
and a projection to a catalogue-sized study.  One run measures every side.

- the same tasks (8 setups x 3 scans: the cylinder's helix and top, each cut to its
  first 120 locations, the whole mold cavity scan; 72-angle maps, optimum + Ray Shooting) on
  a LocalCluster of 1 and of 2 worker processes (one thread each), workers warmed
  first (imports, numba caches), cluster start-up timed apart;
- per-task engine overhead: wall time per task on 1 worker minus the task's own time
  measured inside it, and the round trip of an empty task on the same cluster;
- the plant cache: building a cell's CollisionChecker vs a task;
- full-size tasks (whole paths) timed in this process, and from them the projected
  wall time of 10^4 setups x 20 scans on N workers at the measured 2-worker
  efficiency.

The machine is shared (2 cores, other jobs running): figures are pessimistic.
Run: .venv/bin/python bench/layout.py [--quick]
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from scancell.planning import layout_engine as E
from scancell.planning import layout_study as L


def warm(_=None):
    """Imports and the numba caches, on a worker."""
    from scancell.planning import layout_engine as E  # noqa: F401
    from scancell.planning.value import CollisionChecker  # noqa: F401

    E.run_task(L.Task(L.Setup(), "mold", "mold"), L.StudyConfig(n_angles=16, max_locations=3))
    return os.getpid()


def noop(i):
    return i


def on_cluster(n_workers, tasks, config, folder):
    from distributed import Client, LocalCluster, as_completed

    t0 = time.perf_counter()
    with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        t_start = time.perf_counter() - t0
        t0 = time.perf_counter()
        client.run(warm)
        t_warm = time.perf_counter() - t0
        t0 = time.perf_counter()
        futs = [client.submit(noop, i, pure=False) for i in range(200)]
        for f in as_completed(futs):
            f.result()
        t_noop = (time.perf_counter() - t0) / 200
        run = E.run_study(tasks, config, Path(folder) / f"w{n_workers}.jsonl", scheduler=cluster.scheduler_address,
                          progress=False)
    assert run.complete and run.n_computed == len(tasks)
    return dict(start=t_start, warm=t_warm, noop=t_noop, wall=run.wall_s, records=run.records)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer, smaller tasks (a smoke run)")
    args = ap.parse_args()
    config = L.StudyConfig(n_angles=72, max_locations=40 if args.quick else 120)
    xs = [0.35, 0.55] if args.quick else [0.35, 0.42, 0.49, 0.56]
    setups = L.grid_setups(xs, [-0.08, 0.08], [0.10])
    tasks = L.make_tasks(setups, [("cylinder", "cylinder"), ("cylinder", "planar"), ("mold", "mold")])
    print(f"{len(tasks)} tasks: {len(setups)} setups x 3 scans (cylinder helix and top, first {config.max_locations} "
          f"locations; mold cavity 59), maps {config.n_angles} angles, optimum + Ray Shooting")
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (shared machine)")
    with tempfile.TemporaryDirectory() as folder:
        res = {w: on_cluster(w, tasks, config, folder) for w in (1, 2)}
    same = ([L.dumps(L.scores_only(r)) for r in res[1]["records"]]
            == [L.dumps(L.scores_only(r)) for r in res[2]["records"]])
    task_t = np.array([r["time_task_s"] for r in res[1]["records"]])
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    print(f"\n{'workers':>7} {'start s':>8} {'warm s':>7} {'wall s':>7} {'tasks/s':>8} {'noop ms':>8}")
    for w, r in res.items():
        print(f"{w:>7} {r['start']:8.2f} {r['warm']:7.2f} {r['wall']:7.2f} {len(tasks) / r['wall']:8.3f} "
              f"{r['noop'] * 1e3:8.2f}")
    speedup = res[1]["wall"] / res[2]["wall"]
    share = {w: sum(x["cpu_task_s"] for x in r["records"]) / sum(x["time_task_s"] for x in r["records"])
             for w, r in res.items()}
    print(f"CPU share a worker got while running a task (CPU / wall inside it): 1 worker {share[1]:.0%}, "
          f"2 workers {share[2]:.0%} each (100% = a core of its own; less = the machine's other jobs)")
    print(f"speed-up 2 workers / 1 worker: {speedup:.2f}x (target >= 1.7x: {'met' if speedup >= 1.7 else 'NOT met'}); "
          f"scores identical on 1 and 2 workers: {same}")
    print(f"  (an estimate, not the target figure: at equal CPU share per worker the speed-up would be "
          f"{speedup * share[1] / share[2]:.2f}x; the two differ only when other jobs take the cores)")
    per_task_wall = res[1]["wall"] / len(tasks)
    overhead = per_task_wall - task_t.mean()
    print(f"task own time (inside the worker): median {np.median(task_t):.3f} s, worst {task_t.max():.3f} s; "
          f"engine overhead per task on 1 worker {overhead * 1e3:.1f} ms "
          f"({overhead / task_t.mean():.1%} of the mean task); empty-task round trip {res[1]['noop'] * 1e3:.2f} ms")

    # The plant cache: what a worker saves when the patterns of a cell share its plant.
    from scancell.planning.value import CollisionChecker

    tb = []
    for s in setups[:4]:
        t0 = time.perf_counter()
        CollisionChecker("cylinder", s.layout())
        tb.append(time.perf_counter() - t0)
    print(f"CollisionChecker build (generated URDF -> plant + SceneGraph): median {np.median(tb) * 1e3:.1f} ms, "
          f"worst {max(tb) * 1e3:.1f} ms per cell")
    for w, r in res.items():
        n = sum(bool(x["checker_reused"]) for x in r["records"])
        print(f"plants reused from the worker cache, {w} worker(s): {n} of {len(tasks)} tasks "
              f"(the cylinder's 2 scans share a cell when they land on one worker)")

    # Full-size tasks in this process, for the projection.
    full_cfg = L.StudyConfig(n_angles=72)
    full = []
    for w, p in (("cylinder", "cylinder"), ("mold", "mold"), ("block", "planar")):
        checker, _ = E.worker_checker(L.Setup().layout(), w)
        t0 = time.perf_counter()
        rec = L.evaluate_task(L.Task(L.Setup(), w, p), full_cfg, checker)
        full.append((w, p, rec["n_locations"], time.perf_counter() - t0))
    for w, p, n, t in full:
        print(f"full-size task {w}/{p}: {n} locations, {t:.2f} s")
    t_full = float(np.mean([t for *_, t in full]))
    eff = speedup / 2
    n_tasks = 10_000 * 20
    print(f"\nprojection: 10^4 setups x 20 scans = {n_tasks:,} tasks at the mean full-size task "
          f"{t_full:.2f} s + {max(overhead, 0) * 1e3:.0f} ms overhead, parallel efficiency {eff:.0%} (measured at 2):")
    for n in (2, 16, 64, 256, 1024):
        hours = n_tasks * (t_full + max(overhead, 0)) / (n * eff) / 3600
        print(f"  {n:>5} workers: {hours:8.1f} h")
    print(f"(the scheduler must then hand out {256 / t_full:.0f} tasks/s at 256 workers; measured here, on this "
          f"loaded machine, it handled {1 / res[2]['noop']:.0f} empty tasks/s with its client and 2 workers)")


if __name__ == "__main__":
    main()

"""Dask distributed vs Ray on this machine: cluster start-up, the round trip of an
empty task, and 20 CPU-bound 100 ms tasks on 1 and 2 workers.  The measurement
behind the choice of Dask for ``scancell layout`` (docs/layout.md).

Ray is not a dependency of the project; to measure it too, install it beside dask:
    python3 -m venv /tmp/engines && /tmp/engines/bin/pip install ray "dask[distributed]" numpy
    /tmp/engines/bin/python bench/engines.py
Without ray only the Dask side is measured.
"""
import sys
import time

import numpy as np

def busy(ms):
    """ms of CPU time."""
    t = time.process_time()
    x = 0.0
    while time.process_time() - t < ms / 1000:
        x += np.sin(x)
    return x

def noop(i):
    return i

def dask_bench():
    from distributed import LocalCluster, Client, as_completed
    out = {}
    for w in (1, 2):
        t0 = time.perf_counter()
        with LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=":0") as cl, Client(cl) as c:
            out[f"start_{w}"] = time.perf_counter() - t0
            c.submit(noop, -1).result()
            t = time.perf_counter(); fs = [c.submit(noop, i, pure=False) for i in range(500)]
            for f in as_completed(fs): f.result()
            out[f"noop_ms_{w}"] = (time.perf_counter() - t) / 500 * 1e3
            t = time.perf_counter(); fs = [c.submit(busy, 100, pure=False) for i in range(20)]
            for f in as_completed(fs): f.result()
            out[f"busy_s_{w}"] = time.perf_counter() - t
    return out

def ray_bench():
    import ray
    out = {}
    for w in (1, 2):
        t0 = time.perf_counter()
        ray.init(num_cpus=w, include_dashboard=False, log_to_driver=False)
        rb, rn = ray.remote(busy), ray.remote(noop)
        ray.get(rn.remote(-1))
        out[f"start_{w}"] = time.perf_counter() - t0
        t = time.perf_counter(); refs = [rn.remote(i) for i in range(500)]
        while refs:
            done, refs = ray.wait(refs); ray.get(done)
        out[f"noop_ms_{w}"] = (time.perf_counter() - t) / 500 * 1e3
        t = time.perf_counter(); refs = [rb.remote(100) for i in range(20)]
        ray.get(refs)
        out[f"busy_s_{w}"] = time.perf_counter() - t
        ray.shutdown()
    return out

def main():
    import os

    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (shared machine: pessimistic)")
    rows = {"dask": dask_bench()}
    try:
        import ray  # noqa: F401
    except ImportError:
        print("ray is not installed: Dask only (see the module docstring)")
    else:
        rows["ray"] = ray_bench()
    print(f"{'engine':>6} {'workers':>7} {'start s':>8} {'empty task ms':>14} {'20 x 100 ms s':>14}")
    for name, r in rows.items():
        for w in (1, 2):
            print(f"{name:>6} {w:>7} {r[f'start_{w}']:8.2f} {r[f'noop_ms_{w}']:14.2f} {r[f'busy_s_{w}']:14.2f}")
        print(f"{name:>6} speed-up 2/1 workers on the CPU-bound tasks: {r['busy_s_1'] / r['busy_s_2']:.2f}x")
    if "ray" in rows:
        print(f"start-up ray / dask: {rows['ray']['start_2'] / rows['dask']['start_2']:.1f}x; "
              f"empty-task round trip dask / ray: {rows['dask']['noop_ms_2'] / rows['ray']['noop_ms_2']:.1f}x")


if __name__ == "__main__":
    sys.exit(main())

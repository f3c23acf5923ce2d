"""Point-cloud evaluation speed: distance to the rendered mesh + coverage, for a cloud
of >= 1 M points, the library path (libigl AABB tree, scipy KD-tree) beside the
hand-written exact grid search it replaced, on the same cloud; ratio printed.

The cloud: area-uniform points on the workpiece's rendered surface (all but the
bottom), moved along the face normal by the probe's noise (sigma 20 um), 1 % of them
scattered by 1 mm (outliers: far points are the slow case of a grid search), in
Morton (z-curve) order: spatially coherent, as a scan delivers its points profile by
profile (a shuffled cloud runs the tree ~1.5x slower).  The library path's time is
split into its parts (mesh + tree, distance query, coverage tree, coverage query),
wall and CPU, with a verdict (aim: <= 3 s).

    .venv/bin/python bench/scan_eval.py [--workpiece cylinder] [--points 1000000] [--no-reference]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.spatial import cKDTree

from scancell import units
from scancell.scanning.evaluation import COVERAGE_RADIUS, SURFACE_SAMPLE_SPACING
from scancell.scanning.point_cloud import SurfaceMesh, coverage, grid_search_distances


def make_cloud(mesh: SurfaceMesh, n: int, sigma: float = 20e-6, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    area = mesh.areas()[mesh.labels != "bottom"].sum()
    pts, nrm, _ = mesh.sample(np.sqrt(area / n), seed=seed)
    pts = pts[:n] + rng.normal(0.0, sigma, (min(n, len(pts)), 1)) * nrm[:n]
    out = rng.random(len(pts)) < 0.01
    pts[out] += rng.normal(0.0, 1e-3, (int(out.sum()), 3))
    return pts[np.argsort(morton_key(pts))]


def morton_key(p) -> np.ndarray:
    """z-curve index of points on a 1024^3 grid over their bounding box."""
    k = np.floor((p - p.min(axis=0)) / max(np.ptp(p, axis=0).max(), 1e-12) * 1023).astype(np.uint64)

    def spread(x):  # 10 bits -> every third bit
        x = x & 0x3FF
        x = (x | (x << 16)) & 0x30000FF
        x = (x | (x << 8)) & 0x300F00F
        x = (x | (x << 4)) & 0x30C30C3
        return (x | (x << 2)) & 0x9249249

    return spread(k[:, 0]) | (spread(k[:, 1]) << 1) | (spread(k[:, 2]) << 2)


class Clock:
    """Wall and CPU (all threads) time since the last lap."""

    def __init__(self):
        self.t, self.c = time.perf_counter(), time.process_time()

    def lap(self) -> tuple:
        t, c = time.perf_counter(), time.process_time()
        out = (t - self.t, c - self.c)
        self.t, self.c = time.perf_counter(), time.process_time()
        return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workpiece", default="cylinder")
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--no-reference", action="store_true", help="skip the (slow) hand-written reference")
    args = ap.parse_args()
    mesh = SurfaceMesh.of_workpiece(args.workpiece)
    cloud = make_cloud(mesh, args.points)
    samples, _, _ = mesh.sample(SURFACE_SAMPLE_SPACING)
    print(f"{args.workpiece}: {len(cloud):,} cloud points, {len(mesh.triangles)} triangles, "
          f"{len(samples):,} coverage samples (radius {units.m_to_mm(COVERAGE_RADIUS):g} mm)")

    clock = Clock()
    fresh = SurfaceMesh.of_workpiece(args.workpiece).build_tree()  # the mesh made and its tree built
    t_load = clock.lap()
    d = fresh.distances(cloud)
    t_query = clock.lap()
    tree = cKDTree(cloud, balanced_tree=False, compact_nodes=False)  # as scanning.point_cloud.coverage builds it
    t_cov_build = clock.lap()
    d_cov, _ = tree.query(samples, k=1, distance_upper_bound=COVERAGE_RADIUS, workers=-1)
    t_cov_query = clock.lap()
    cov, covered = coverage(cloud, samples, COVERAGE_RADIUS)  # the function itself, checked against the parts
    assert np.array_equal(np.isfinite(d_cov), covered)
    t_dist, t_cov = t_load[0] + t_query[0], t_cov_build[0] + t_cov_query[0]
    total, cpu = t_dist + t_cov, t_load[1] + t_query[1] + t_cov_build[1] + t_cov_query[1]
    print(f"library  : distance {t_dist:6.2f} s + coverage {t_cov:5.2f} s = {total:6.2f} s "
          f"({len(cloud) / total / 1e6:.2f} M points/s)  RMS {units.m_to_mm(np.sqrt(np.mean(d**2))) * 1e3:.2f} um, "
          f"coverage {cov:.2%}; CPU time {cpu:.2f} s (all threads; on a loaded machine wall > CPU / cores)")
    for name, (wall, c) in (("mesh + AABB tree", t_load), ("libigl distance query", t_query),
                            ("coverage KD-tree build", t_cov_build), ("coverage query", t_cov_query)):
        print(f"  {name:<22}: {wall:6.3f} s wall, {c:6.3f} s CPU ({wall / total:4.0%} of the total)")
    load = os.getloadavg()[0]
    print(f"verdict: {total:.2f} s <= 3 s for {len(cloud):,} points: {'PASS' if total <= 3.0 else 'FAIL'} "
          f"(load average {load:.2f} on {os.cpu_count()} cores)")
    if args.no_reference:
        return
    t0, c0 = time.perf_counter(), time.process_time()
    d_ref = grid_search_distances(mesh.triangles, cloud)
    t_ref, cpu_ref = time.perf_counter() - t0, time.process_time() - c0
    t0 = time.perf_counter()
    d_cov, _ = cKDTree(cloud).query(samples, k=1, distance_upper_bound=COVERAGE_RADIUS)  # the former coverage
    t_cov_ref = time.perf_counter() - t0
    assert np.array_equal(np.isfinite(d_cov), covered), "coverage differs from the former code"
    print(f"reference: distance {t_ref:6.2f} s (hand-written grid search, exact) + coverage {t_cov_ref:5.2f} s "
          f"(balanced KD-tree, one thread) = {t_ref + t_cov_ref:6.2f} s (distance CPU {cpu_ref:.1f} s)")
    print(f"largest difference library vs reference: {np.abs(d - d_ref).max() * 1e9:.3f} nm, coverage identical; "
          f"speed-up (distance + coverage) {(t_ref + t_cov_ref) / total:.1f}x, distance alone {t_ref / t_dist:.1f}x")


if __name__ == "__main__":
    main()

"""Configuration-map build time: scancell's batched builder vs the plain way.

One run on the default scan (cylinder workpiece, helix pattern):
- ours: one batched IK call for all cells, SceneGraph distance queries only where the
  kinematic factors are > 0, over worker processes;
- kinematic factors alone (no collision);
- the plain way: a Python loop over every cell, one IK call and (where the arm has a
  solution) one SceneGraph query per cell, in one process.
The two full builds must give the same map.

    .venv/bin/python bench/configuration_map.py [--angles 360]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from scancell.planning import kinematics as K
from scancell.planning import value as V
from scancell.planning.configuration_map import build_configuration_map
from scancell.planning.scan_paths import predefined_path


def plain_map(path, n_angles, params):
    checker = V.CollisionChecker(path.workpiece)
    branch = K.ConfigFlags.parse(params.flags).branch
    theta = np.arange(n_angles) * 2 * np.pi / n_angles
    X_PF = K.invert_transform(K.X_FP())
    values = np.zeros((n_angles, len(path)))
    for i, th in enumerate(theta):
        X_WT = K.X_WT(th)
        for j in range(len(path)):
            q, valid = K.ik(X_WT @ path.X_TP[j] @ X_PF)
            if not valid[branch]:
                continue
            f = V.kinematic_value(q[branch], True, params)
            if f > 0:
                d = checker.min_distance(q[branch], th, params.clearance_margin)[0]
                f *= V.clearance_factor(d, params.clearance_margin)
            values[i, j] = f
    return values


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--angles", type=int, default=360)
    args = ap.parse_args()
    path = predefined_path("cylinder")
    params = V.ValueParams()
    print(f"default scan: {len(path)} locations x {args.angles} table angles = {len(path) * args.angles} cells")

    t0 = time.perf_counter()
    kin_first = build_configuration_map(path, n_angles=args.angles, params=V.ValueParams(collision=False), progress=False)
    t_kin_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    build_configuration_map(path, n_angles=args.angles, params=V.ValueParams(collision=False), progress=False)
    t_kin = time.perf_counter() - t0
    print(f"kinematic factors alone: {t_kin:.3f} s (first call in the process, numba cache load: {t_kin_first:.3f} s)")

    t0 = time.perf_counter()
    ours = build_configuration_map(path, n_angles=args.angles, params=params, progress=False)
    t_ours = time.perf_counter() - t0
    print(f"ours, with collision: {t_ours:.2f} s ({ours.meta['n_collision_queries']} SceneGraph queries, "
          f"collision part {ours.meta['time_collision_s']:.2f} s); free fraction {ours.free_fraction():.1%}")

    t0 = time.perf_counter()
    plain = plain_map(path, args.angles, params)
    t_plain = time.perf_counter() - t0
    print(f"plain way (per-cell IK + one SceneGraph query per cell, one process): {t_plain:.2f} s")
    print(f"ratio plain / ours: {t_plain / t_ours:.1f}x")
    diff = np.abs(plain - ours.values).max()
    print(f"max |f_R(plain) - f_R(ours)| = {diff:.2e} (the same map)")
    assert diff < 1e-9, "the two builds disagree"


if __name__ == "__main__":
    main()

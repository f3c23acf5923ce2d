"""IK benchmark: scancell's closed-form IK vs Drake's numerical InverseKinematics.

One run, same poses for both sides:
- batched throughput (poses/s, all 8 branches) and single-pose latency of ours;
- Drake's InverseKinematics per pose (time, success rate, pose error), the time ratio;
- coverage: every pose Drake solves must be solved by ours too.

    .venv/bin/python bench/ik.py [--drake-poses 200]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from scancell import units
from scancell.models import cell as C
from scancell.planning import kinematics as K


def drake_ik(poses, q_seed):
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.multibody.inverse_kinematics import InverseKinematics
    from pydrake.solvers import Solve

    from scancell.models.loader import make_cell_plant

    plant, _, diagram, _ = make_cell_plant(workpiece=None)
    ctx = plant.CreateDefaultContext()
    flange, world = plant.GetFrameByName("flange"), plant.world_frame()
    arm_idx = [plant.GetJointByName(n).position_start() for n in C.JOINT_NAMES]
    times, ok, err, sols = [], [], [], []
    for X, q0 in zip(poses, q_seed):
        t0 = time.perf_counter()
        ik = InverseKinematics(plant, ctx)
        p = X[:3, 3]
        ik.AddPositionConstraint(flange, np.zeros(3), world, p - 1e-7, p + 1e-7)
        ik.AddOrientationConstraint(world, RotationMatrix(X[:3, :3]), flange, RotationMatrix(), 1e-7)
        guess = np.zeros(plant.num_positions())
        guess[arm_idx] = q0
        ik.prog().SetInitialGuess(ik.q(), guess)
        result = Solve(ik.prog())
        times.append(time.perf_counter() - t0)
        q = result.GetSolution(ik.q())[arm_idx]
        e = np.abs(K.fk(q) - X).max()
        success = result.is_success() and e < 1e-5
        ok.append(success)
        err.append(e)
        sols.append(q)
    return np.array(times), np.array(ok), np.array(err), np.array(sols)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=200_000)
    ap.add_argument("--drake-poses", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(0)

    # Poses: flange poses of random joint vectors within limits (all reachable), plus
    # random poses in a box around the arm (some unreachable).
    q_true = rng.uniform(C.JOINT_LOWER, C.JOINT_UPPER, size=(args.batch, 6))
    X = K.fk(q_true)
    K.ik(X[:10])  # numba compile / cache load and thread pool start, not timed
    K.ik(X[:5000])
    t0 = time.perf_counter()
    K.ik(X, check=False)
    t_batch = time.perf_counter() - t0
    t0 = time.perf_counter()
    K.ik(X)
    t_batch_checked = time.perf_counter() - t0

    single = []
    for k in range(2000):
        t0 = time.perf_counter()
        K.ik(X[k])
        single.append(time.perf_counter() - t0)
    single = np.array(single) * 1e6

    print(f"ours, batched: {args.batch} poses, all 8 branches: {args.batch / t_batch:,.0f} poses/s "
          f"({args.batch / t_batch_checked:,.0f} poses/s with input validation)")
    print(f"ours, single pose (K.ik with validation): median {np.median(single):.1f} us, p99 {np.percentile(single, 99):.1f} us")

    n = args.drake_poses
    Xb = np.tile(np.eye(4), (n // 2, 1, 1))
    Xb[:, :3, :3] = K.zyz_to_rotation(rng.uniform(-np.pi, np.pi, n // 2), rng.uniform(0, np.pi, n // 2),
                                      rng.uniform(-np.pi, np.pi, n // 2))
    Xb[:, :3, 3] = rng.uniform([-0.7, -0.7, -0.2], [0.7, 0.7, 1.0], size=(n // 2, 3))
    poses = np.concatenate([X[: n - n // 2], Xb])
    seed = np.tile(units.deg_to_rad([0, -90, 180, 0, 45, 0]), (n, 1))
    t_d, ok_d, err_d, _ = drake_ik(poses, seed)
    t0 = time.perf_counter()
    _, valid = K.ik(poses)
    t_ours = (time.perf_counter() - t0) / n
    ours_any = valid.any(axis=1)
    missed = int(np.sum(ok_d & ~ours_any))
    print(f"drake InverseKinematics on {n} poses ({n - n // 2} reachable by construction, {n // 2} random in a box):")
    print(f"  per pose: median {np.median(t_d) * 1e3:.2f} ms, success {ok_d.mean():.1%}, "
          f"max pose error of successes {err_d[ok_d].max() if ok_d.any() else float('nan'):.2e}")
    print(f"  ours on the same poses: {t_ours * 1e6:.2f} us/pose (all 8 branches), a pose found {ours_any.mean():.1%}")
    print(f"  ratio drake/ours time per pose: {np.median(t_d) / t_ours:,.0f}x")
    print(f"  poses drake solved that ours missed: {missed}  (target 0)")
    print(f"  poses ours solved that drake missed: {int(np.sum(~ok_d & ours_any))}")


if __name__ == "__main__":
    main()

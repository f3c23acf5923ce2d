"""The value of a table angle, f_R(theta_R, location) in [0, 1] (docs/system.md).

f_R is a product of factors, each in [0, 1] (defaults in ``ValueParams``):

- **IK**: 0 where the arm has no solution with the scan's configuration flags.
- **joint range** (Eq. 1-2): prod_j sin(pi (q_j - lo_j) / (hi_j - lo_j)) ** e, 0
  outside the limits; a small exponent e gives a flat top that falls steeply only
  near the limits (default e = 0.2, per joint: 0.58 at 2 % of its range from a
  limit, 0.79 at 10 %, 0.93 at 25 %, 1 at mid-range).
- **wrist singularity**: with b the angle between the axes of joints 4 and 6 (|q5|,
  the distance from either alignment, 0 or 180 deg): 0 for b <= 5 deg, rising
  smoothly (smoothstep) to 1 at b >= 20 deg.
- **collision / proximity**: from the model's collision geometry through Drake's
  SceneGraph, d = the smallest signed distance over every unfiltered pair (arm links,
  probe, table, workpiece, arm base): 0 at contact (d <= 0), smoothstep to 1 at
  d >= the clearance margin (default 20 mm).  A scan's map (``ValueParams.required``)
  also has required clearances (``scancell.limits.PROBE_CLEARANCE``, ``ARM_CLEARANCE``):
  the factor is then 0 where the probe body or an arm link is closer than its floor to
  anything, smoothstep from the floor to 1 at the margin (the smaller of the two
  groups' factors).

Pure numpy except ``CollisionChecker``, which owns a Drake plant.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass

import numpy as np

from scancell import units
from scancell.models import cell as C
from scancell.models.cell import DEFAULT_LAYOUT, CellLayout
from scancell.planning.kinematics import DEFAULT_FLAGS, wrist_bend


@dataclass(frozen=True)
class ValueParams:
    """Parameters of f_R (module docstring).  ``flags``: the arm's configuration flags
    for the scan, e.g. "RIGHTY ABOVE NOFLIP", or "best" to choose the branch with the
    most kinematically free cells."""

    joint_exponent: float = 0.2
    wrist_zero_deg: float = 5.0
    wrist_full_deg: float = 20.0
    clearance_margin: float = 0.020
    collision: bool = True
    flags: str = DEFAULT_FLAGS
    # Required clearances (m): black where the probe body / an arm link comes closer
    # (0: only contact is black).  ``required`` sets them to the cell's.
    probe_clearance: float = 0.0
    arm_clearance: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.joint_exponent) and self.joint_exponent > 0):
            raise ValueError(f"joint_exponent must be > 0, got {self.joint_exponent!r}")
        if not (0 <= self.wrist_zero_deg < self.wrist_full_deg <= 90):
            raise ValueError("wrist thresholds need 0 <= wrist_zero_deg < wrist_full_deg <= 90")
        if not (np.isfinite(self.clearance_margin) and self.clearance_margin > 0):
            raise ValueError(f"clearance_margin must be > 0 m, got {self.clearance_margin!r}")
        for name in ("probe_clearance", "arm_clearance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and 0 <= v < self.clearance_margin):
                raise ValueError(f"{name} must be >= 0 m and below clearance_margin "
                                 f"({self.clearance_margin!r} m), got {v!r}")

    @classmethod
    def required(cls, flags: str = DEFAULT_FLAGS, **kw) -> "ValueParams":
        """The parameters of a scan's map: the cell's required clearances
        (``scancell.limits.PROBE_CLEARANCE``, ``ARM_CLEARANCE``), which the trajectory
        check of the run holds, each with ``PLAN_CLEARANCE_ALLOWANCE`` for the motion
        between the map's locations."""
        from scancell import limits

        extra = limits.PLAN_CLEARANCE_ALLOWANCE
        return cls(flags=flags, probe_clearance=limits.PROBE_CLEARANCE + extra,
                   arm_clearance=limits.ARM_CLEARANCE + extra, **kw)

    @property
    def floors(self) -> tuple:
        """(probe body, arm links) required clearances, in ``BODY_GROUPS``' order."""
        return (self.probe_clearance, self.arm_clearance)

    def to_dict(self) -> dict:
        return asdict(self)


def smoothstep(x):
    """0 for x <= 0, 1 for x >= 1, C1-smooth in between."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def joint_range_factor(q, exponent: float, lower=C.JOINT_LOWER, upper=C.JOINT_UPPER) -> np.ndarray:
    """Eq. 1-2: (..., 6) joint angles -> (...) product of per-joint factors."""
    q = np.asarray(q, dtype=float)
    s = (q - lower) / (upper - lower)
    inside = (s > 0.0) & (s < 1.0)
    f = np.where(inside, np.sin(np.pi * np.clip(s, 0.0, 1.0)), 0.0) ** exponent
    return np.prod(f, axis=-1)


def wrist_factor(q, zero_deg: float, full_deg: float) -> np.ndarray:
    """0 when the axes of joints 4 and 6 are within zero_deg of alignment, 1 beyond full_deg."""
    b = wrist_bend(q, check=False)
    z, f = units.deg_to_rad(zero_deg), units.deg_to_rad(full_deg)
    return smoothstep((b - z) / (f - z))


def clearance_factor(distance, margin: float, floor=0.0) -> np.ndarray:
    """0 in contact or closer than ``floor`` (d <= floor), 1 at d >= margin.  With
    ``distance`` (N, G) per body group and ``floor`` (G,): the smallest of the groups'."""
    d = np.asarray(distance, dtype=float)
    if np.ndim(floor) == 0 and floor == 0.0:
        return smoothstep(d / margin)
    floor = np.asarray(floor, dtype=float)
    return smoothstep(((d - floor) / (margin - floor)).min(axis=-1) if d.ndim > 1 else (d - floor) / (margin - floor))


# The body groups of the clearances: the probe body's pairs (with anything, the arm
# included), then the arm's links' (with anything else).
PROBE_BODIES = frozenset({"probe_body"})
ARM_BODIES = frozenset({"base_link", *(f"link{i}" for i in range(1, 7))})
BODY_GROUPS = (PROBE_BODIES, ARM_BODIES)


def kinematic_value(q, valid, params: ValueParams) -> np.ndarray:
    """The IK x joint range x wrist factors for joint vectors (..., 6) and validity (...)."""
    f = joint_range_factor(q, params.joint_exponent) * wrist_factor(q, params.wrist_zero_deg, params.wrist_full_deg)
    return np.where(valid, f, 0.0)


# -- collision through SceneGraph ---------------------------------------------------------
class CollisionChecker:
    """Smallest signed distance between the cell's collision geometries, per
    configuration, from Drake's SceneGraph (one plant, queries in sequence)."""

    def __init__(self, workpiece: str | None = "cylinder", layout: CellLayout = DEFAULT_LAYOUT):
        from scancell.models.loader import make_cell_plant

        self.workpiece, self.layout = workpiece, layout
        self.plant, self.scene_graph, self.diagram, _ = make_cell_plant(workpiece, layout)
        self._ctx = self.diagram.CreateDefaultContext()
        self._pc = self.plant.GetMyContextFromRoot(self._ctx)
        self._sc = self.scene_graph.GetMyContextFromRoot(self._ctx)
        self._port = self.scene_graph.get_query_output_port()
        self._arm_idx = np.array([self.plant.GetJointByName(n).position_start() for n in C.JOINT_NAMES])
        self._table_idx = self.plant.GetJointByName("table_joint").position_start()
        self._x = np.zeros(self.plant.num_positions())

    def positions(self, q, theta) -> np.ndarray:
        """Plant position vector for arm joints q (6,) and table angle theta."""
        x = self._x.copy()
        x[self._arm_idx] = q
        x[self._table_idx] = theta
        return x

    def min_distance(self, q, theta, max_distance: float, groups=None) -> np.ndarray:
        """(N,) smallest signed distance, capped at max_distance, for q (N, 6), theta (N,).

        ``groups``: a sequence of body-name sets; then (N, len(groups)), the smallest
        distance per group, a pair counting in the first group that holds one of its
        bodies (pairs in no group are left out)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        theta = np.broadcast_to(np.asarray(theta, dtype=float), q.shape[:1])
        out = np.full((q.shape[0], len(groups) if groups else 1), float(max_distance))
        group_of = {}
        x = self._x.copy()
        for k in range(q.shape[0]):
            x[self._arm_idx] = q[k]
            x[self._table_idx] = theta[k]
            self.plant.SetPositions(self._pc, x)
            qo = self._port.Eval(self._sc)
            for p in qo.ComputeSignedDistancePairwiseClosestPoints(max_distance):
                g = 0
                if groups:
                    key = (p.id_A, p.id_B)
                    if key not in group_of:
                        insp = qo.inspector()
                        names = {self.plant.GetBodyFromFrameId(insp.GetFrameId(i)).name() for i in key}
                        group_of[key] = next((n for n, s in enumerate(groups) if names & set(s)), None)
                    g = group_of[key]
                    if g is None:
                        continue
                if p.distance < out[k, g]:
                    out[k, g] = p.distance
        return out if groups else out[:, 0]

    def closest_pair(self, q, theta, max_distance: float, group=None):
        """(distance, body A, body B) of the closest pair at one configuration, among
        the pairs with a body in ``group`` (a set of body names; None: all); None if
        no such pair is within max_distance."""
        self.plant.SetPositions(self._pc, self.positions(q, theta))
        qo = self._port.Eval(self._sc)
        insp = qo.inspector()
        best = None
        for p in qo.ComputeSignedDistancePairwiseClosestPoints(max_distance):
            a, b = (self.plant.GetBodyFromFrameId(insp.GetFrameId(i)).name() for i in (p.id_A, p.id_B))
            if (group is None or {a, b} & set(group)) and (best is None or p.distance < best[0]):
                best = (float(p.distance), a, b)
        return best

    def penetrating_pairs(self, q, theta) -> list:
        """Names of the bodies in contact at one configuration (for messages and checks)."""
        self.plant.SetPositions(self._pc, self.positions(q, theta))
        qo = self._port.Eval(self._sc)
        insp = qo.inspector()
        names = []
        for p in qo.ComputePointPairPenetration():
            a = self.plant.GetBodyFromFrameId(insp.GetFrameId(p.id_A)).name()
            b = self.plant.GetBodyFromFrameId(insp.GetFrameId(p.id_B)).name()
            names.append((a, b))
        return names


# One checker per worker process, made by the pool's initializer.
_WORKER: CollisionChecker | None = None


def _worker_init(workpiece, layout):
    global _WORKER
    _WORKER = CollisionChecker(workpiece, layout)


def _worker_run(args):
    q, theta, max_distance, groups = args
    return _WORKER.min_distance(q, theta, max_distance, groups)


def min_distances(q, theta, max_distance: float, workpiece: str | None = "cylinder",
                  layout: CellLayout = DEFAULT_LAYOUT, workers: int | None = None, progress: bool = False,
                  checker: CollisionChecker | None = None, groups=None) -> np.ndarray:
    """Signed distances for many configurations, split over worker processes (each
    with its own plant), capped at max_distance.  ``workers=1`` runs in-process.
    ``groups``: per body group (``CollisionChecker.min_distance``), shape (N, groups)."""
    q = np.asarray(q, dtype=float).reshape(-1, 6)
    theta = np.broadcast_to(np.asarray(theta, dtype=float), q.shape[:1])
    n = q.shape[0]
    if workers is None:
        workers = min(os.cpu_count() or 1, 4) if n >= 4000 else 1
    chunks = np.array_split(np.arange(n), max(1, min(n, 10 * workers if progress else workers)))
    chunks = [c for c in chunks if len(c)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, desc="collision", unit="cfg", leave=False)
    out = np.empty((n, len(groups)) if groups else n)
    if workers <= 1:
        checker = checker or CollisionChecker(workpiece, layout)
        for c in chunks:
            out[c] = checker.min_distance(q[c], theta[c], max_distance, groups)
            if bar:
                bar.update(len(c))
    else:
        import multiprocessing as mp

        # fork: the workers need no re-import and start in ~ms; they only call Drake.
        ctx = mp.get_context("fork")
        with ctx.Pool(workers, initializer=_worker_init, initargs=(workpiece, layout)) as pool:
            results = pool.imap(_worker_run, [(q[c], theta[c], max_distance, groups) for c in chunks])
            for c, r in zip(chunks, results):
                out[c] = r
                if bar:
                    bar.update(len(c))
    if bar:
        bar.close()
    return out

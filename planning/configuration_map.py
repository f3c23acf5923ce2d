"""The configuration map: f_R on a grid of table angles x scan locations.

``values[i, j]`` is the value f_R(theta_i, location j) in [0, 1] of table angle
``theta_i = i * d_theta`` (``d_theta = 2*pi / n_angles``, uniform over [0, 2*pi),
the axis wraps: the map is a cylinder) at location ``j`` (one per time step ``dt``).
0 is black (forbidden), 1 is white (violates nothing).

Continuous angles, one convention for every planner and scorer:

- a continuous theta belongs to the cell nearest to it (``cell_index``);
- ``inrange(theta, j)`` is true when that cell is not black;
- ``lookup(theta, j)`` interpolates linearly between the two neighbouring cells
  (wrapping), and is 0 wherever ``inrange`` is false, so ``lookup > 0 <=> inrange``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from scancell.atomic import atomic_path
from scancell.npz import load_npz


@numba.njit(cache=True, inline="always")
def map_value(values, d_theta, theta, j):
    """THE map lookup with the black-cell rule, for one continuous angle: f(theta, j)
    interpolated linearly between the two neighbouring angle cells (wrapping), and 0
    when the cell nearest to theta is black.  So ``map_value > 0 <=> in range``
    (with the nearest cell v0 > 0 and weight w <= 1/2, the interpolant is >= v0/2).
    The numba planners call it per sample; ``ConfigurationMap.lookup`` and
    ``inrange`` are it over arrays."""
    return map_value_at(values, map_stencil(values.shape[0], d_theta, theta), j)


@numba.njit(cache=True, inline="always")
def map_stencil(n_ang, d_theta, theta):
    """Where ``map_value`` reads for angle theta, whatever the location: (the nearest
    cell, the two interpolated cells i0 and i1, the weight w of i1).  A caller that
    looks up the same angle at many locations computes it once."""
    u = theta / d_theta
    fl = np.floor(u)
    i0 = int(fl) % n_ang
    return int(np.rint(u)) % n_ang, i0, (i0 + 1) % n_ang, u - fl


@numba.njit(cache=True, inline="always")
def map_value_at(values, stencil, j):
    """``map_value`` at location j from the angle's ``map_stencil``."""
    if values[stencil[0], j] <= 0.0:
        return 0.0
    return _interpolate(values, stencil, j)


@numba.njit(cache=True, inline="always")
def _interpolate(values, stencil, j):
    _, i0, i1, w = stencil
    return (1.0 - w) * values[i0, j] + w * values[i1, j]


@numba.njit(cache=True, inline="always")
def map_interpolant(values, d_theta, theta, j):
    """The linear interpolation of ``map_value`` alone, without its black-cell rule:
    the value f takes on approaching theta from an in-range cell (a bound at the edge
    of the range needs it there, where ``map_value`` is already 0)."""
    return _interpolate(values, map_stencil(values.shape[0], d_theta, theta), j)


@numba.njit(cache=True)
def _map_values(values, d_theta, theta, j, out, black_rule):
    for k in range(theta.shape[0]):
        if black_rule:
            out[k] = map_value(values, d_theta, theta[k], j[k])
        else:
            out[k] = map_interpolant(values, d_theta, theta[k], j[k])


def map_values(values, d_theta, theta, j, black_rule: bool = True) -> np.ndarray:
    """``map_value`` over broadcast arrays theta and j (any shapes);
    ``black_rule=False``: ``map_interpolant`` instead."""
    theta, j = np.broadcast_arrays(np.asarray(theta, dtype=float), np.asarray(j, dtype=np.int64))
    out = np.empty(theta.shape)
    _map_values(np.ascontiguousarray(values), float(d_theta), np.ascontiguousarray(theta).reshape(-1),
                np.ascontiguousarray(j).reshape(-1), out.reshape(-1), bool(black_rule))
    return out


@dataclass
class ConfigurationMap:
    """f_R sampled on (n_angles, n_locations); see the module docstring."""

    values: np.ndarray
    dt: float
    # Free-form description of how the map was made (parameters, path name, ...);
    # saved with the map.
    meta: dict = field(default_factory=dict)
    # The scan path the map was built from (a ScanPath), when there is one.
    path: object = None

    def __post_init__(self):
        v = np.ascontiguousarray(self.values, dtype=float)
        if v.ndim != 2 or v.shape[0] < 2 or v.shape[1] < 1:
            raise ValueError(f"configuration map values must be (n_angles>=2, n_locations>=1), got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("configuration map values contain NaN or inf")
        if v.min() < 0.0 or v.max() > 1.0:
            raise ValueError(f"configuration map values must lie in [0, 1], got [{v.min():g}, {v.max():g}]")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"configuration map time step dt must be > 0, got {self.dt!r}")
        self.values = v
        self.dt = float(self.dt)

    @classmethod
    def from_array(cls, values, dt: float, meta: dict | None = None) -> "ConfigurationMap":
        """A map from any (n_angles, n_locations) array, angles uniform over [0, 2*pi)."""
        return cls(values=np.asarray(values, dtype=float), dt=dt, meta=dict(meta or {}))

    # -- grid ------------------------------------------------------------------------
    @property
    def n_angles(self) -> int:
        return self.values.shape[0]

    @property
    def n_locations(self) -> int:
        return self.values.shape[1]

    @property
    def d_theta(self) -> float:
        return math.tau / self.n_angles

    @property
    def angles(self) -> np.ndarray:
        return np.arange(self.n_angles) * self.d_theta

    @property
    def black(self) -> np.ndarray:
        """Boolean (n_angles, n_locations): forbidden cells."""
        return self.values <= 0.0

    def free_fraction(self) -> float:
        return float(np.mean(~self.black))

    # -- continuous lookups (vectorized; theta and j broadcast) -----------------------
    def cell_index(self, theta) -> np.ndarray:
        """Index of the angle cell nearest to theta (wrapping)."""
        return np.rint(np.asarray(theta, dtype=float) / self.d_theta).astype(np.int64) % self.n_angles

    def inrange(self, theta, j) -> np.ndarray:
        """True where the cell nearest to theta at location j is not black."""
        return self.lookup(theta, j) > 0.0

    def lookup(self, theta, j) -> np.ndarray:
        """f(theta, j): linear interpolation in theta (wrapping), 0 off range
        (``map_value`` over arrays)."""
        out = map_values(self.values, self.d_theta, theta, j)
        return out if out.ndim else out[()]

    def brightest_angle(self, j: int = 0) -> float:
        """The angle of the lightest cell of location j (the first if tied): the
        default start angle of a scan."""
        return float(int(np.argmax(self.values[:, j])) * self.d_theta)

    # -- files -----------------------------------------------------------------------
    def save(self, file) -> Path:
        """Write the map (values, dt, meta and the scan path if any) as NPZ."""
        file = Path(file)
        extra = {}
        if self.path is not None and hasattr(self.path, "to_arrays"):
            extra = {f"path_{k}": v for k, v in self.path.to_arrays().items()}
        with atomic_path(file) as tmp:  # no half-written output
            np.savez_compressed(tmp, values=self.values, dt=self.dt, meta=json.dumps(self.meta), **extra)
        return file

    @classmethod
    def load(cls, file) -> "ConfigurationMap":
        file = Path(file)
        with load_npz(file, "configuration map NPZ") as data:  # an NPZ, array sizes within limits
            for key in ("values", "dt"):
                if key not in data:
                    raise ValueError(f"{file}: not a configuration map NPZ (missing '{key}')")
            try:
                meta = json.loads(str(data["meta"])) if "meta" in data else {}
            except json.JSONDecodeError as err:
                raise ValueError(f"{file}: 'meta' is not JSON ({err})") from None
            try:
                cmap = cls(values=data["values"], dt=float(data["dt"]), meta=meta)
            except (ValueError, TypeError) as err:
                raise ValueError(f"{file}: {err}") from None
            path_keys = {k[len("path_"):]: data[k] for k in data.files if k.startswith("path_")}
        if path_keys:
            from scancell.planning.scan_paths import ScanPath

            try:
                cmap.path = ScanPath.from_arrays(path_keys)
            except (ValueError, KeyError, TypeError) as err:
                raise ValueError(f"{file}: its scan path: {err}") from None
        return cmap


# -- building a map from the cell ------------------------------------------------------
def build_configuration_map(path, workpiece: str | None = None, layout=None, params=None,
                            n_angles: int = 360, workers: int | None = None, progress: bool = True,
                            q4_prev: float = 0.0, checker=None) -> ConfigurationMap:
    """f_R of every (table angle, location) cell of a scan path on the cell.

    Batched: one IK call for all cells; SceneGraph distance queries only where the
    kinematic factors are > 0, spread over worker processes (or all on ``checker``,
    an existing ``value.CollisionChecker`` of this workpiece and layout, reused by
    callers that build many maps on one cell).  ``meta`` records the
    parameters, the flags used, the cell counts and the build times.
    """
    import time

    from scancell.models.cell import DEFAULT_LAYOUT
    from scancell.planning import kinematics as K
    from scancell.planning import value as V

    layout = layout or DEFAULT_LAYOUT
    params = params or V.ValueParams()
    workpiece = workpiece or path.workpiece or "cylinder"
    if not (isinstance(n_angles, (int, np.integer)) and n_angles >= 2):
        raise ValueError(f"n_angles must be an integer >= 2, got {n_angles!r}")
    t0 = time.perf_counter()
    theta = np.arange(n_angles) * (math.tau / n_angles)
    X_WF = K.flange_target(path.X_TP[None, :, :, :], theta[:, None], layout)
    q_all, valid_all = K.ik(X_WF, q4_prev=q4_prev, check=False)
    if str(params.flags).strip().lower() == "best":
        f_all = V.kinematic_value(q_all, valid_all, params)  # (A, n, 8)
        branch = int(np.argmax((f_all > 0).sum(axis=(0, 1))))
        f_kin = f_all[..., branch]
    else:
        branch = K.ConfigFlags.parse(params.flags).branch
        f_kin = V.kinematic_value(q_all[..., branch, :], valid_all[..., branch], params)
    q = q_all[..., branch, :]
    t_kin = time.perf_counter() - t0

    values = f_kin
    n_queries = 0
    t_col = 0.0
    if params.collision:
        t1 = time.perf_counter()
        ii, jj = np.nonzero(f_kin > 0)
        n_queries = len(ii)
        if n_queries:
            # With required clearances, per body group (probe body, arm links), each
            # against its floor; without, the smallest distance over every pair.
            floors = params.floors if any(params.floors) else 0.0
            d = V.min_distances(q[ii, jj], theta[ii], params.clearance_margin, workpiece=workpiece,
                                layout=layout, workers=1 if checker is not None else workers,
                                progress=progress, checker=checker,
                                groups=V.BODY_GROUPS if any(params.floors) else None)
            values = f_kin.copy()
            values[ii, jj] *= V.clearance_factor(d, params.clearance_margin, floors)
        t_col = time.perf_counter() - t1
    meta = {
        "workpiece": workpiece,
        "path": path.name,
        "flags": str(K.ConfigFlags.from_branch(branch)),
        "params": params.to_dict(),
        "layout": {k: (list(v) if isinstance(v, tuple) else v) for k, v in layout.__dict__.items()},
        "n_collision_queries": int(n_queries),
        "time_kinematic_s": t_kin,
        "time_collision_s": t_col,
    }
    return ConfigurationMap(values=np.clip(values, 0.0, 1.0), dt=path.dt, meta=meta, path=path)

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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TWO_PI = 2.0 * np.pi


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
        v = np.asarray(self.values, dtype=float)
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
        return TWO_PI / self.n_angles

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
        return self.values[self.cell_index(theta), np.asarray(j)] > 0.0

    def lookup(self, theta, j) -> np.ndarray:
        """f(theta, j): linear interpolation in theta (wrapping), 0 off range."""
        j = np.asarray(j)
        u = np.asarray(theta, dtype=float) / self.d_theta
        i0 = np.floor(u)
        w = u - i0
        i0 = i0.astype(np.int64) % self.n_angles
        i1 = (i0 + 1) % self.n_angles
        f = (1.0 - w) * self.values[i0, j] + w * self.values[i1, j]
        return np.where(self.inrange(theta, j), f, 0.0)

    # -- files -----------------------------------------------------------------------
    def save(self, file) -> Path:
        """Write the map (values, dt, meta and the scan path if any) as NPZ."""
        file = Path(file)
        extra = {}
        if self.path is not None and hasattr(self.path, "to_arrays"):
            extra = {f"path_{k}": v for k, v in self.path.to_arrays().items()}
        tmp = file.with_name(file.name + ".tmp.npz")
        np.savez_compressed(tmp, values=self.values, dt=self.dt, meta=json.dumps(self.meta), **extra)
        tmp.replace(file)  # no half-written output
        return file

    @classmethod
    def load(cls, file) -> "ConfigurationMap":
        file = Path(file)
        try:
            data = np.load(file, allow_pickle=False)
        except Exception as err:  # zip / format errors
            raise ValueError(f"{file}: not a configuration map NPZ ({err})") from err
        with data:
            for key in ("values", "dt"):
                if key not in data:
                    raise ValueError(f"{file}: not a configuration map NPZ (missing '{key}')")
            meta = json.loads(str(data["meta"])) if "meta" in data else {}
            cmap = cls(values=data["values"], dt=float(data["dt"]), meta=meta)
            path_keys = {k[len("path_"):]: data[k] for k in data.files if k.startswith("path_")}
        if path_keys:
            from scancell.planning.scan_paths import ScanPath

            cmap.path = ScanPath.from_arrays(path_keys)
        return cmap

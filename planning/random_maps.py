"""Seeded synthetic configuration maps in the style of the paper's Fig. 5/6.

A smooth grey field (the joint-range factors of Eq. 1-2 vary slowly with the table
angle and along the path), black blobs (collisions, singular wrists) and drifting
black bands (a reach limit that moves with the location, so a still table runs
into it), darkened near every black region as f_R falls towards its boundary.
The angle axis wraps.  Used by tests, benchmarks and the comparison suite until
(and besides) maps built from the robot model.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from scancell.planning.configuration_map import ConfigurationMap
from scancell.planning.table_trajectory import TableLimits


def _wrapped_delta(a, b):
    return (a - b + np.pi) % (2 * np.pi) - np.pi


def random_map(seed: int, n_angles: int = 180, n_locations: int = 300, dt: float = 0.1,
               limits: TableLimits | None = None, n_blobs: int | None = None, n_bands: int | None = None,
               ) -> tuple[ConfigurationMap, float]:
    """A random map and a start angle theta0 on its lightest free cell at location 0."""
    limits = limits or TableLimits()
    rng = np.random.default_rng(seed)
    theta = np.arange(n_angles)[:, None] * (2 * np.pi / n_angles)
    t = np.arange(n_locations)[None, :] * dt
    cells_per_rad = n_angles / (2 * np.pi)

    noise = rng.standard_normal((n_angles, n_locations))
    sigma = (0.35 * cells_per_rad, max(2.0, 0.06 * n_locations))  # ~20 deg, ~6 % of the path
    grey = ndimage.gaussian_filter(noise, sigma, mode=("wrap", "nearest"))
    grey = (grey - grey.min()) / (np.ptp(grey) + 1e-12)
    value = 0.3 + 0.7 * grey

    black = np.zeros(value.shape, dtype=bool)
    duration = n_locations * dt
    n_blobs = rng.integers(2, 6) if n_blobs is None else n_blobs
    for _ in range(n_blobs):
        c_th, c_t = rng.uniform(0, 2 * np.pi), rng.uniform(0.1, 1.0) * duration
        r_th, r_t = rng.uniform(0.25, 0.9), rng.uniform(0.08, 0.25) * duration
        black |= (_wrapped_delta(theta, c_th) / r_th) ** 2 + ((t - c_t) / r_t) ** 2 < 1.0
    n_bands = rng.integers(1, 3) if n_bands is None else n_bands
    for _ in range(n_bands):
        # A band drifting at up to half the table's top speed, over part of the path.
        speed = rng.uniform(-0.5, 0.5) * limits.omega_max
        t0, t1 = np.sort(rng.uniform(0, duration, 2))
        t1 = max(t1, t0 + 0.3 * duration)
        centre = rng.uniform(0, 2 * np.pi) + speed * (t - t0)
        half_width = rng.uniform(0.2, 0.6)
        black |= (np.abs(_wrapped_delta(theta, centre)) < half_width) & (t >= t0) & (t <= t1)

    # Keep a wide free gap in every column, so the map is crossable in principle.
    for j in np.flatnonzero(black.mean(axis=0) > 0.75):
        free_centre = rng.integers(n_angles)
        idx = (free_centre + np.arange(-n_angles // 8, n_angles // 8)) % n_angles
        black[idx, j] = False

    near = ndimage.gaussian_filter(black.astype(float), (0.12 * cells_per_rad, 1.5), mode=("wrap", "nearest"))
    value = value * (1.0 - 0.85 * np.clip(near * 2.0, 0.0, 1.0))
    value = np.clip(value, 0.02, 1.0)
    value[black] = 0.0
    cmap = ConfigurationMap.from_array(value, dt, meta=dict(kind="random", seed=int(seed)))
    return cmap, cmap.brightest_angle()

"""Alignment: laser profiles -> points in the probe frame P -> one cloud in the
workpiece frame T, with the arm pose and table angle latched on the probe trigger.

Pure numpy + numba (no Drake).  Every profile maps into T through (docs/system.md, alignment)

    X_TP = inv(X_WT(theta_latched)) · X_WP(q_latched)

with ``kinematics.X_WT`` and ``kinematics.probe_pose`` (the one definition of both).

The laser line model (``LaserLine``): the probe's camera sits at the flange origin
looking along z_F = z_P; the laser plane is the image's centre row (y = 0), its
line along x_P.  A depth value d of pixel u is the distance along z from the flange,
so the point is (x, 0, d) in F with x = (u + 0.5 - c_x) d / f_x (the renderer's ray
goes through the pixel's centre, u + 0.5 in its pixel coordinates), and
(x, 0, d - standoff) in P.  Only depths inside the probe's 100-200 mm range count.

Noise model (``add_beam_noise``): each point moves along its own beam (the ray from
the camera through it) by a Gaussian error of standard deviation ``sigma`` (default
0.02 mm), independent per point; the generator is seeded per profile (seed, profile
index), so a scan is deterministic and its profiles do not depend on one another.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from scancell.models import cell as C
from scancell.models.cell import DEFAULT_LAYOUT, CellLayout
from scancell.planning import kinematics as K
from scancell.scanning.point_cloud import PointCloud


@dataclass(frozen=True)
class LaserLine:
    """The probe's measuring geometry and noise (metres, radians).

    - ``width_px`` pixels along the line, ``height_px`` rows (the laser plane is the
      centre row; the others are there to make a proper thin image);
    - ``line_length``: the line's length at the probe frame's stand-off;
    - ``depth_range``: measuring range from the flange (the probe's 100-200 mm);
    - ``sigma``: noise along the beam; ``seed``: noise seed.
    """

    width_px: int = 400
    height_px: int = 3
    line_length: float = 0.040
    depth_range: tuple = (0.100, 0.200)
    sigma: float = 0.02e-3
    seed: int = 0
    layout: CellLayout = DEFAULT_LAYOUT

    def __post_init__(self):
        if int(self.width_px) < 2 or int(self.height_px) < 1 or int(self.height_px) % 2 != 1:
            raise ValueError(f"laser line image must be >= 2 px wide and an odd number of rows high, "
                             f"got {self.width_px} x {self.height_px}")
        lo, hi = self.depth_range
        if not (0 < lo < hi):
            raise ValueError(f"laser depth range must be 0 < near < far, got {self.depth_range}")
        if not (0 < self.line_length < 2 * hi):
            raise ValueError(f"laser line length must be > 0 and sensible, got {self.line_length}")
        if not (np.isfinite(self.sigma) and self.sigma >= 0):
            raise ValueError(f"laser noise sigma must be >= 0, got {self.sigma!r}")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels: the line spans width_px at the stand-off."""
        return self.width_px * self.layout.probe_standoff / self.line_length

    # Pixel coordinates as Drake's renderer casts them: pixel u covers [u, u + 1), its
    # ray goes through its centre u + 0.5.  The principal point is the image centre:
    # the laser plane (y = 0) is the centre row's centre, the line's middle x = 0.
    @property
    def center_x(self) -> float:
        """Principal point x (pixel coordinates: pixel u's centre is at u + 0.5)."""
        return self.width_px / 2.0

    @property
    def center_y(self) -> float:
        """Principal point y: the centre row's centre (height_px is odd)."""
        return self.height_px / 2.0

    def pixel_x(self, u, depth):
        """x in the flange frame (m) of pixel ``u``'s ray at ``depth`` along z."""
        return pixel_x(np.asarray(u, dtype=float), depth, self.center_x, self.focal_px)


@dataclass
class Profile:
    """One acquisition: points in P (m, 3) with their pixel indices, the arm joint
    angles and table angle latched on its trigger, and the table angle read later
    (for the un-latched comparison; NaN if unknown)."""

    points_P: np.ndarray
    pixels: np.ndarray
    q_latched: np.ndarray
    theta_latched: float
    theta_read_later: float = np.nan
    time: float = np.nan
    index: int = 0
    # With a probe model (scanning.probe_model): per point the depth from the
    # emitter (m) and the incidence (rad), and the lit points lost, by reason.
    depth: np.ndarray | None = None
    incidence: np.ndarray | None = None
    lost: dict | None = None

    def __post_init__(self):
        self.points_P = np.asarray(self.points_P, dtype=float).reshape(-1, 3)
        self.pixels = np.asarray(self.pixels, dtype=np.int64).reshape(-1)
        if len(self.pixels) != len(self.points_P):
            raise ValueError(f"profile {self.index}: {len(self.points_P)} points but {len(self.pixels)} pixel indices")
        if not np.all(np.isfinite(self.points_P)):
            raise ValueError(f"profile {self.index}: points contain NaN or inf")
        self.q_latched = np.asarray(self.q_latched, dtype=float).reshape(-1)
        if self.q_latched.shape != (6,) or not np.all(np.isfinite(self.q_latched)):
            raise ValueError(f"profile {self.index}: latched arm pose must be 6 finite joint angles, got {self.q_latched}")
        if not np.isfinite(self.theta_latched):
            raise ValueError(f"profile {self.index}: latched table angle is {self.theta_latched} (must be finite)")


def depth_line_to_probe_points(depth_row, line: LaserLine):
    """Depth values (width_px,) of the laser row -> (points in P (m, 3), pixel
    indices (m,)) of the pixels inside the measuring range."""
    d = np.asarray(depth_row, dtype=float).reshape(-1)
    if d.shape != (line.width_px,):
        raise ValueError(f"laser depth row must have {line.width_px} values, got {d.shape}")
    lo, hi = line.depth_range
    p_P, u = np.empty((len(d), 3)), np.empty(len(d), dtype=np.int64)
    # In P: X_FP is a pure translation along z by the stand-off.
    m = _line_points(d, float(lo), float(hi), line.center_x, line.focal_px, float(line.layout.probe_standoff), p_P, u)
    return p_P[:m], u[:m]


@numba.vectorize(["float64(float64, float64, float64, float64)"], cache=True)
def pixel_x(u, depth, center_x, focal_px):
    """x in the flange frame (m) of pixel ``u``'s ray at ``depth`` along z
    (``LaserLine.pixel_x``; one formula for it and ``_line_points``)."""
    return (u + 0.5 - center_x) / focal_px * depth


@numba.njit(cache=True)
def _line_points(d, lo, hi, center_x, focal_px, standoff, p_P, u):
    """``depth_line_to_probe_points`` in one compiled pass: the pixels with a depth
    in [lo, hi], their points in P (x, 0, z - stand-off) into ``p_P`` and indices
    into ``u``; returns how many."""
    m = 0
    for i in range(d.shape[0]):
        z = d[i]
        if np.isfinite(z) and z >= lo and z <= hi:
            p_P[m, 0] = pixel_x(float(i), z, center_x, focal_px)
            p_P[m, 1] = 0.0
            p_P[m, 2] = z - standoff
            u[m] = i
            m += 1
    return m


def add_beam_noise(points_P, line: LaserLine, profile_index: int):
    """Points moved along their beams by N(0, sigma) (module docstring)."""
    p = np.asarray(points_P, dtype=float).reshape(-1, 3)
    if line.sigma == 0 or len(p) == 0:
        return p.copy()
    rng = np.random.default_rng([int(line.seed), int(profile_index)])
    p_F = p + K.X_FP(line.layout)[:3, 3]
    beam = p_F / np.linalg.norm(p_F, axis=1, keepdims=True)
    return p + rng.normal(0.0, line.sigma, len(p))[:, None] * beam


def profile_normals_P(points_P, pixels) -> np.ndarray:
    """Normals in P from one profile: in the laser plane, perpendicular to the
    profile's local tangent (neighbouring pixels), facing the probe (-z_P side).
    A single profile does not see the slope across the line; it is taken as 0.
    Points without a close neighbour get -z_P (facing the probe)."""
    p = np.asarray(points_P, dtype=float).reshape(-1, 3)
    # Neighbours: adjacent pixels and close in space (no tangent across a depth jump);
    # the in-plane normal of the tangent (tx, 0, tz) is (-tz, 0, tx), turned to face
    # the probe.  One profile is the batched form's single profile.
    return profiles_normals_P(p, pixels, [len(p)])


def profiles_normals_P(points_P, pixels, counts) -> np.ndarray:
    """``profile_normals_P`` of many profiles at once: their points (and pixels)
    concatenated, ``counts`` points per profile; the same normals, vectorized."""
    p = np.asarray(points_P, dtype=float).reshape(-1, 3)
    pix = np.asarray(pixels)
    counts = np.asarray(counts, dtype=np.int64)
    n = np.tile([0.0, 0.0, -1.0], (len(p), 1))
    if len(p) < 2:
        return n
    owner = np.repeat(np.arange(len(counts)), counts)
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    inside = owner[1:] == owner[:-1]  # a step between two points of one profile
    # Each profile's median step (np.median's: the mean of the two middle ones); the
    # steps come in profile order, so one sort on (profile + step scaled below 1).
    s_own, s_val = owner[1:][inside], step[inside]
    s_sorted = s_val[np.argsort(s_own + s_val / (1.0001 * s_val.max() + 1e-300), kind="stable")] if len(s_val) else s_val
    m = np.bincount(s_own, minlength=len(counts))
    start = np.concatenate([[0], np.cumsum(m)[:-1]])
    has_steps = m > 0
    spacing = np.zeros(len(counts))
    lo_i, hi_i = start + (m - 1) // 2, start + m // 2
    spacing[has_steps] = 0.5 * (s_sorted[lo_i[has_steps]] + s_sorted[hi_i[has_steps]])
    linked = inside & (np.diff(pix) == 1) & (step <= 4.0 * np.maximum(spacing[owner[1:]], 1e-6))
    prev_ok = np.concatenate([[False], linked])
    next_ok = np.concatenate([linked, [False]])
    i = np.arange(len(p))
    lo = np.where(prev_ok, i - 1, i)
    hi = np.where(next_ok, i + 1, i)
    t = p[hi] - p[lo]
    has = hi > lo
    nn = np.column_stack([-t[:, 2], np.zeros(len(p)), t[:, 0]])
    nn /= np.maximum(np.linalg.norm(nn, axis=1, keepdims=True), 1e-300)
    nn[nn[:, 2] > 0] *= -1.0
    n[has] = nn[has]
    return n


def probe_in_table(q, theta, layout: CellLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """X_TP = inv(X_WT(theta)) · X_WP(q), batched: q (..., 6), theta (...).  One pose
    (the probe's every profile) takes a compiled path with the same entries."""
    if np.ndim(theta) == 0 and np.shape(q) == (6,):
        th = K._check_q(q) + C.DH_THETA_OFFSET
        X = np.empty((4, 4))
        K.probe_in_table_kernel(np.cos(th), np.sin(th), _COS_ALPHA, _SIN_ALPHA, np.cos(theta), np.sin(theta),
                                np.asarray(layout.table_xy, dtype=float), float(layout.table_top_z),
                                float(layout.probe_standoff), X)
        return X
    return K.invert_transform(K.X_WT(theta, layout)) @ K.probe_pose(q, layout)


_COS_ALPHA, _SIN_ALPHA = np.cos(C.DH_ALPHA), np.sin(C.DH_ALPHA)  # as dh_transforms computes them


# Points this close to the table top (z_T = 0, the plane the workpiece stands on) or
# below it are the table, not the part: 25 sigma of the probe noise.
TABLE_TOLERANCE = 0.5e-3


# Profiles aligned per call of ``align_profiles``' progress callback (a whole-part
# scan's ~2600 profiles take seconds; every point depends on its own profile only).
ALIGN_CHUNK_PROFILES = 400


def align_profiles(profiles, theta: str = "latched", layout: CellLayout = DEFAULT_LAYOUT,
                   keep_table: bool = False, normals: bool = True, on_progress=None) -> PointCloud:
    """One cloud in T from profiles.  ``theta``: 'latched' (the table angle latched
    on the trigger) or 'read_later' (the angle read after it: the un-latched
    comparison).  Normals from ``profile_normals_P`` (none with ``normals=False``:
    a cloud only measured against the surface).  Points on or below the table
    top (within ``TABLE_TOLERANCE``) are dropped unless ``keep_table``: the probe sees
    the disc beside the part; ``meta['table_points']`` counts them.  ``on_progress``:
    called as (profiles done, total) after each ``ALIGN_CHUNK_PROFILES`` profiles,
    which are aligned a chunk at a time (the same cloud, bit for bit)."""
    profiles = list(profiles)
    if not profiles:
        raise ValueError("no profiles to align (the scan produced none)")
    if theta not in ("latched", "read_later"):
        raise ValueError(f"theta must be 'latched' or 'read_later', got {theta!r}")
    if sum(len(p.points_P) for p in profiles) == 0:
        raise ValueError(f"all {len(profiles)} profiles are empty: nothing was in the probe's range")
    step = len(profiles) if on_progress is None else ALIGN_CHUNK_PROFILES
    parts = []
    for k in range(0, len(profiles), step):
        parts.append(_align_chunk(profiles[k:k + step], theta, layout, keep_table, normals))
        if on_progress is not None:
            on_progress(min(k + step, len(profiles)), len(profiles))
    pts, nrm, index, n_table = (parts[0] if len(parts) == 1 else
                                (np.concatenate([c[0] for c in parts]),
                                 None if not normals else np.concatenate([c[1] for c in parts]),
                                 np.concatenate([c[2] for c in parts]), sum(c[3] for c in parts)))
    return PointCloud(pts, nrm, index, meta={"theta": theta, "n_profiles": len(profiles), "table_points": n_table})


def _align_chunk(profiles, theta, layout, keep_table, normals):
    """(points, normals or None, profile index, table points dropped) of ``profiles``."""
    q = np.array([p.q_latched for p in profiles])
    th = np.array([p.theta_latched if theta == "latched" else p.theta_read_later for p in profiles], dtype=float)
    if not np.all(np.isfinite(th)):
        bad = [p.index for p, t in zip(profiles, th) if not np.isfinite(t)][:5]
        raise ValueError(f"table angle '{theta}' is missing (NaN) for profiles {bad}")
    X = probe_in_table(q, th, layout)  # (n, 4, 4)
    counts = np.array([len(p.points_P) for p in profiles])
    pts_P = np.concatenate([p.points_P for p in profiles])
    owner = np.repeat(np.arange(len(profiles)), counts)
    R, t = X[owner, :3, :3], X[owner, :3, 3]
    pts = np.einsum("nij,nj->ni", R, pts_P) + t
    nrm = None
    if normals:
        nrm_P = profiles_normals_P(pts_P, np.concatenate([np.asarray(p.pixels) for p in profiles]), counts)
        nrm = np.einsum("nij,nj->ni", R, nrm_P)
    index = np.array([p.index for p in profiles])[owner]
    part = np.ones(len(pts), dtype=bool) if keep_table else pts[:, 2] > TABLE_TOLERANCE
    return pts[part], None if nrm is None else nrm[part], index[part], int((~part).sum())


def alignment_errors(profiles, theta_true, q_true=None, theta: str = "latched",
                     layout: CellLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """Per-point displacement (m) between the aligned point and where the same probe
    measurement truly lies (true table angle and arm pose at the acquisition): the
    alignment's own error, free of the probe noise and blind to no symmetry."""
    profiles = list(profiles)
    theta_true = np.asarray(theta_true, dtype=float).reshape(-1)
    if len(theta_true) != len(profiles):
        raise ValueError(f"need one true table angle per profile ({len(profiles)}), got {len(theta_true)}")
    q_lat = np.array([p.q_latched for p in profiles])
    q_true = q_lat if q_true is None else np.asarray(q_true, dtype=float)
    th = np.array([p.theta_latched if theta == "latched" else p.theta_read_later for p in profiles], dtype=float)
    X_err = probe_in_table(q_lat, th, layout) - probe_in_table(q_true, theta_true, layout)
    counts = [len(p.points_P) for p in profiles]
    owner = np.repeat(np.arange(len(profiles)), counts)
    pts_P = np.concatenate([p.points_P for p in profiles]) if profiles else np.zeros((0, 3))
    return np.linalg.norm(np.einsum("nij,nj->ni", X_err[owner, :3, :3], pts_P) + X_err[owner, :3, 3], axis=1)

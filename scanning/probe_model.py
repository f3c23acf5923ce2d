"""What a real laser-line triangulation probe returns of the points its laser lights.

Pure numpy + Embree (the ray test) + numba (the per-point judgement; no Drake).  The renderer gives the laser's own view: for every
pixel of the line, the first surface point along the laser's ray (so the laser's
line of sight is the render's).  ``measure`` then decides, per point, whether the
probe returns it and how noisy it is (docs/scanning.md gives the reasoning and the
sources of each figure):

- **camera line of sight** -- the camera sits ``baseline`` from the emitter along
  y_P (the triangulation baseline, across the laser plane); a point is measured
  only if the camera sees it too: the point faces the camera and the ray from the
  camera to it meets the part no earlier (libigl ray test on the rendered mesh);
- **incidence** -- the angle between the laser beam and the surface normal; past
  ``max_incidence_deg`` (65 deg) no return; from ``dropout_start_deg`` on, returns
  drop at random with a probability rising linearly to 1 at the maximum;
- **steep edges** -- a pixel whose neighbour along the line has no return (the
  part's silhouette, an occlusion boundary), a depth jump of more than
  ``edge_jump`` or a normal turned by more than ``edge_angle_deg`` (a crease: the
  spot straddles two faces) gives no peak: dropped;
- **noise** -- along the beam, Gaussian, sigma = sigma_ref (d / d_ref)^2 / cos(incidence)
  (triangulation: depth resolution ~ d^2 / (f b); the spot's footprint and its
  speckle grow ~ 1 / cos(incidence)).

Random draws (dropouts, noise) come from a generator seeded with (seed, profile
index): a scan is deterministic and its profiles independent of one another.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from scancell import units
from scancell.planning import kinematics as K


@dataclass(frozen=True)
class ProbeModel:
    """The probe's physics beyond the renderer (module docstring); metres, degrees."""

    baseline: float = 0.060
    max_incidence_deg: float = 65.0
    dropout_start_deg: float = 55.0
    edge_angle_deg: float = 30.0
    edge_jump: float = 0.5e-3
    sigma_ref: float = 0.02e-3
    depth_ref: float = 0.150
    # A camera ray may meet the part this much short of the point and still see it
    # (the render's float32 depth, the facets): far below any real occluder.
    los_tolerance: float = 0.1e-3

    def __post_init__(self):
        if not (0 < self.dropout_start_deg <= self.max_incidence_deg < 90):
            raise ValueError(f"probe model: need 0 < dropout_start_deg <= max_incidence_deg < 90, got "
                             f"{self.dropout_start_deg}, {self.max_incidence_deg}")
        for name in ("baseline", "sigma_ref", "depth_ref", "edge_jump", "los_tolerance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"probe model: {name} must be >= 0, got {v!r}")
        if not (0 < self.edge_angle_deg < 180):
            raise ValueError(f"probe model: edge_angle_deg must be in (0, 180), got {self.edge_angle_deg}")

    def sigma(self, depth, incidence) -> np.ndarray:
        """Noise along the beam (m) at a depth from the emitter (m) and an incidence (rad)."""
        return noise_sigma(self.sigma_ref, self.depth_ref, np.asarray(depth, dtype=float),
                           np.asarray(incidence, dtype=float))

    def camera_in_P(self, standoff: float) -> np.ndarray:
        """The camera's position in the probe frame P (the emitter is the flange origin,
        ``standoff`` behind P along z_P)."""
        return np.array([0.0, self.baseline, -standoff])


@dataclass
class Measurement:
    """One profile's returns: points in P (noisy), their pixel indices, and per
    returned point the depth from the emitter and the incidence (rad); ``lost``
    counts the points the laser lit but the probe did not return, by reason."""

    points_P: np.ndarray
    pixels: np.ndarray
    depth: np.ndarray
    incidence: np.ndarray
    lost: dict


def camera_sees(points_T, normals, camera_T, mesh, tol: float) -> np.ndarray:
    """(n,) True where the point faces the camera and the camera's ray to it meets
    the part no earlier than ``tol`` short of it.  ``camera_T``: one camera (3,) or
    one per point (n, 3)."""
    cams = np.broadcast_to(np.asarray(camera_T, dtype=float), np.shape(points_T))
    ray = points_T - cams
    dist = np.linalg.norm(ray, axis=1)
    ray /= dist[:, None]
    facing = np.einsum("ij,ij->i", ray, normals) < 0
    out = np.zeros(len(points_T), dtype=bool)
    idx = np.nonzero(facing)[0]
    if len(idx):
        _, t = mesh.first_hits(cams[idx], ray[idx])
        out[idx] = t >= dist[idx] - tol
    return out


@numba.vectorize(["float64(float64, float64, float64, float64)"], cache=True)
def noise_sigma(sigma_ref, depth_ref, depth, incidence):
    """The probe's noise along the beam (m): sigma_ref (depth / depth_ref)^2 /
    cos(incidence) (module docstring); one formula for ``ProbeModel.sigma`` and the
    compiled ``_judge``."""
    r = depth / depth_ref
    return sigma_ref * (r * r) / np.cos(incidence)


@numba.njit(cache=True)
def _judge(p, pix, R, tri, t_hit, dist, ray, normals, standoff, los_tol, edge_jump, cos_edge, a_max, a0,
           sigma_ref, depth_ref, u_drop, z_noise, noisy, depth, inc, keep, lost):
    """The per-point part of ``measure`` (its docstring), one pass: camera line of
    sight (the ray's first hit at the point, on a face turned to the camera),
    incidence, steep edges between consecutive seen points, dropouts from the uniform
    draws ``u_drop``, beam noise from the normal draws ``z_noise``.  Writes noisy
    points (n, 3), depth, incidence (pi/2 where not seen), keep, and lost =
    [camera, incidence, edge, dropout]."""
    n = p.shape[0]
    seen = np.zeros(n, dtype=np.bool_)
    edge = np.zeros(n, dtype=np.bool_)
    beam = np.empty((n, 3))
    nrm = np.empty((n, 3))
    for i in range(n):
        f = tri[i] if tri[i] >= 0 else 0
        nrm[i, 0], nrm[i, 1], nrm[i, 2] = normals[f, 0], normals[f, 1], normals[f, 2]
        facing = ray[i, 0] * nrm[i, 0] + ray[i, 1] * nrm[i, 1] + ray[i, 2] * nrm[i, 2] < 0
        seen[i] = tri[i] >= 0 and t_hit[i] >= dist[i] - los_tol and facing
        bx, by, bz = p[i, 0], p[i, 1], p[i, 2] + standoff  # from the emitter, in P
        depth[i] = bz
        b = np.sqrt(bx * bx + by * by + bz * bz)
        bx, by, bz = bx / b, by / b, bz / b
        beam[i, 0], beam[i, 1], beam[i, 2] = bx, by, bz
        if seen[i]:
            # The beam in T against the face normal.
            tx = R[0, 0] * bx + R[0, 1] * by + R[0, 2] * bz
            ty = R[1, 0] * bx + R[1, 1] * by + R[1, 2] * bz
            tz = R[2, 0] * bx + R[2, 1] * by + R[2, 2] * bz
            c = -(tx * nrm[i, 0] + ty * nrm[i, 1] + tz * nrm[i, 2])
            inc[i] = np.arccos(min(max(c, -1.0), 1.0))
        else:
            inc[i] = np.pi / 2  # unknown (not seen): no return anyway
    # Steep edges: between consecutive seen points, a pixel gap, a depth jump or a
    # crease; the first and last seen points are the line's ends.
    prev, first = -1, -1
    for i in range(n):
        if not seen[i]:
            continue
        if prev < 0:
            first = i
        else:
            gap = pix[i] - pix[prev] != 1
            jump = abs(depth[i] - depth[prev]) > edge_jump
            crease = (nrm[i, 0] * nrm[prev, 0] + nrm[i, 1] * nrm[prev, 1] + nrm[i, 2] * nrm[prev, 2]) < cos_edge
            if gap or jump or crease:
                edge[prev] = True
                edge[i] = True
        prev = i
    if first >= 0:
        edge[first] = True
        edge[prev] = True
    lost[:] = 0
    for i in range(n):
        steep = seen[i] and inc[i] > a_max
        p_drop = min(max((inc[i] - a0) / max(a_max - a0, 1e-12), 0.0), 1.0)
        dropped = u_drop[i] < p_drop
        keep[i] = seen[i] and not steep and not edge[i] and not dropped
        if not seen[i]:
            lost[0] += 1
        elif steep:
            lost[1] += 1
        elif edge[i]:
            lost[2] += 1
        elif dropped:
            lost[3] += 1
        sigma = noise_sigma(sigma_ref, depth_ref, depth[i], min(inc[i], a_max))
        for k in range(3):
            noisy[i, k] = p[i, k] + (z_noise[i] * sigma) * beam[i, k]


@numba.njit(cache=True)
def _camera_rays(p, R, t, camera_P, camera_T, ray, dist):
    """The camera in T (``camera_T`` = R camera_P + t) and, for each point p (n, 3)
    in P, the unit ray from the camera to the point in T and its length: the
    entries numpy's ``p @ R.T + t``, ``R @ camera_P + t`` and ``np.linalg.norm``
    give, one compiled pass (products as ``kinematics.dot3_as_blas``)."""
    for j in range(3):
        camera_T[j] = K.dot3_as_blas(R[j, 0], R[j, 1], R[j, 2], camera_P[0], camera_P[1], camera_P[2]) + t[j]
    for i in range(p.shape[0]):
        r0 = K.dot3_as_blas(p[i, 0], p[i, 1], p[i, 2], R[0, 0], R[0, 1], R[0, 2]) + t[0] - camera_T[0]
        r1 = K.dot3_as_blas(p[i, 0], p[i, 1], p[i, 2], R[1, 0], R[1, 1], R[1, 2]) + t[1] - camera_T[1]
        r2 = K.dot3_as_blas(p[i, 0], p[i, 1], p[i, 2], R[2, 0], R[2, 1], R[2, 2]) + t[2] - camera_T[2]
        d = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        dist[i] = d
        ray[i, 0], ray[i, 1], ray[i, 2] = r0 / d, r1 / d, r2 / d


def measure(points_P, pixels, X_TP, mesh, model: ProbeModel, standoff: float, seed: int, index: int) -> Measurement:
    """The returns of one profile (module docstring).  ``points_P`` (n, 3): the lit
    surface points in P, exact (from the render), ordered by ``pixels``; ``X_TP``:
    the probe pose in the workpiece frame at the acquisition; ``mesh``: the part's
    rendered surface in that frame (``SurfaceMesh``).

    One ray per point, from the camera toward it: where it first meets the part at
    the point (the camera sees it), the triangle it meets gives the normal for the
    incidence and the edge tests; a point the camera does not see is lost whatever
    its incidence (counted as ``camera``).  The per-point judgement is one compiled
    pass (``_judge``); the draws come from numpy's generator, as before."""
    p = np.ascontiguousarray(np.asarray(points_P, dtype=float).reshape(-1, 3))
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1)
    rng = np.random.default_rng([int(seed), int(index)])
    if not len(p):
        lost = {"camera": 0, "incidence": 0, "edge": 0, "dropout": 0}
        return Measurement(np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0), lost)
    R, t = np.ascontiguousarray(X_TP[:3, :3], dtype=float), np.ascontiguousarray(X_TP[:3, 3], dtype=float)
    n = len(p)
    camera_T, ray, dist = np.empty(3), np.empty((n, 3)), np.empty(n)
    _camera_rays(p, R, t, model.camera_in_P(standoff), camera_T, ray, dist)
    tri, t_hit = mesh.first_hits(np.broadcast_to(camera_T, (n, 3)), ray)
    u_drop = rng.random(n)
    z_noise = rng.normal(0.0, 1.0, n)
    noisy, depth, inc = np.empty((n, 3)), np.empty(n), np.empty(n)
    keep, lost = np.empty(n, dtype=np.bool_), np.zeros(4, dtype=np.int64)
    _judge(p, pix, R, tri, t_hit, dist, ray, mesh.face_normals(), float(standoff), model.los_tolerance,
           model.edge_jump, np.cos(units.deg_to_rad(model.edge_angle_deg)), units.deg_to_rad(model.max_incidence_deg),
           units.deg_to_rad(model.dropout_start_deg), model.sigma_ref, model.depth_ref, u_drop, z_noise,
           noisy, depth, inc, keep, lost)
    lost = {"camera": int(lost[0]), "incidence": int(lost[1]), "edge": int(lost[2]), "dropout": int(lost[3])}
    return Measurement(noisy[keep], pix[keep], depth[keep], inc[keep], lost)

"""What a real laser-line triangulation probe returns of the points its laser lights.

Pure numpy + libigl (no Drake).  The renderer gives the laser's own view: for every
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

import numpy as np

from scancell import units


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
        return self.sigma_ref * (np.asarray(depth) / self.depth_ref) ** 2 / np.cos(np.asarray(incidence))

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


def edge_pixels(pixels, depth, normals, model: ProbeModel, into=None) -> np.ndarray:
    """(n,) True where a return is at a steep edge (module docstring): a neighbour
    pixel without a return, a depth jump, or a crease to the neighbour.  With
    ``into`` (a mask of m >= n entries, n of them True) the result is scattered onto
    the True entries of an (m,) array."""
    n = len(pixels)
    edge = np.zeros(n, dtype=bool)
    if n == 0:
        return edge if into is None else np.zeros(len(into), dtype=bool)
    gap = np.diff(pixels) != 1
    jump = np.abs(np.diff(depth)) > model.edge_jump
    crease = np.einsum("ij,ij->i", normals[1:], normals[:-1]) < np.cos(units.deg_to_rad(model.edge_angle_deg))
    bad = gap | jump | crease  # between k and k + 1
    edge[:-1] |= bad
    edge[1:] |= bad
    edge[0] = edge[-1] = True  # the line's ends: the silhouette (or the fan's edge)
    if into is not None:
        out = np.zeros(len(into), dtype=bool)
        out[np.asarray(into, dtype=bool)] = edge
        return out
    return edge


def measure(points_P, pixels, X_TP, mesh, model: ProbeModel, standoff: float, seed: int, index: int) -> Measurement:
    """The returns of one profile (module docstring).  ``points_P`` (n, 3): the lit
    surface points in P, exact (from the render), ordered by ``pixels``; ``X_TP``:
    the probe pose in the workpiece frame at the acquisition; ``mesh``: the part's
    rendered surface in that frame (``SurfaceMesh``).

    One ray per point, from the camera toward it: where it first meets the part at
    the point (the camera sees it), the triangle it meets gives the normal for the
    incidence and the edge tests; a point the camera does not see is lost whatever
    its incidence (counted as ``camera``)."""
    p = np.asarray(points_P, dtype=float).reshape(-1, 3)
    pix = np.asarray(pixels, dtype=np.int64).reshape(-1)
    rng = np.random.default_rng([int(seed), int(index)])
    lost = {"camera": 0, "incidence": 0, "edge": 0, "dropout": 0}
    if not len(p):
        return Measurement(np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0), lost)
    R, t = X_TP[:3, :3], X_TP[:3, 3]
    p_T = p @ R.T + t
    emitter_P = np.array([0.0, 0.0, -standoff])
    camera_T = R @ model.camera_in_P(standoff) + t
    ray = p_T - camera_T
    dist = np.linalg.norm(ray, axis=1)
    ray /= dist[:, None]
    tri, t_hit = mesh.first_hits(np.broadcast_to(camera_T, p_T.shape), ray)
    seen = (tri >= 0) & (t_hit >= dist - model.los_tolerance)
    nrm = mesh.face_normals()[np.maximum(tri, 0)]
    seen &= np.einsum("ij,ij->i", ray, nrm) < 0  # the face turned toward the camera
    beam_P = p - emitter_P
    depth = beam_P[:, 2].copy()  # from the emitter, along z_P
    beam_P /= np.linalg.norm(beam_P, axis=1, keepdims=True)
    beam_T = beam_P @ R.T
    inc = np.arccos(np.clip(-np.einsum("ij,ij->i", beam_T, nrm), -1.0, 1.0))
    inc[~seen] = np.pi / 2  # unknown (not seen): no return anyway
    edge = edge_pixels(pix[seen], depth[seen], nrm[seen], model, into=seen)
    a_max = units.deg_to_rad(model.max_incidence_deg)
    a0 = units.deg_to_rad(model.dropout_start_deg)
    too_steep = seen & (inc > a_max)
    p_drop = np.clip((inc - a0) / max(a_max - a0, 1e-12), 0.0, 1.0)
    dropped = rng.random(len(p)) < p_drop
    keep = seen & ~too_steep & ~edge & ~dropped
    lost = {"camera": int((~seen).sum()), "incidence": int(too_steep.sum()),
            "edge": int((seen & ~too_steep & edge).sum()), "dropout": int((seen & ~too_steep & ~edge & dropped).sum())}
    noise = rng.normal(0.0, 1.0, len(p)) * model.sigma(depth, np.minimum(inc, a_max))
    noisy = p + noise[:, None] * beam_P
    return Measurement(noisy[keep], pix[keep], depth[keep], inc[keep], lost)

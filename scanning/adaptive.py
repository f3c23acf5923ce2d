"""Adaptive scanning: find the surface a scan missed and aim new locations at it.

Pure numpy (no Drake).  Steps (the loop, through the dynamic simulation, is
``diagrams.scanning.adaptive_rounds``):

1. ``missed_regions``: the uncovered surface samples, grouped by a grid cell of
   ``region_size`` and by the face direction (the dominant axis of the normal), so a
   wall and the floor next to it are separate regions.
2. ``region_sweeps``: per region and per tilt, a short sweep of probe locations at the
   stand-off: the view along the region's normal tilted toward +z (from above, where
   the arm is), the laser line along the region's longer extent, stepping across it.
3. ``occluded`` / ``camera_blind``: a sweep location whose laser beam to its target
   crosses the part first, or whose camera does not see the target, is dropped.
The caller keeps what the configuration map says is reachable, plans and scans.
"""

from __future__ import annotations

import numpy as np

from scancell import units
from scancell.models.cell import DEFAULT_LAYOUT
from scancell.planning import kinematics as K


def missed_regions(samples, normals, covered, region_size: float = 0.03, min_samples: int = 20):
    """Groups of uncovered samples: a list of dicts (indices, centre on the surface,
    unit normal, principal directions in the face)."""
    samples, normals = np.asarray(samples, dtype=float), np.asarray(normals, dtype=float)
    miss = np.nonzero(~np.asarray(covered, dtype=bool))[0]
    if not len(miss):
        return []
    axis = np.argmax(np.abs(normals[miss]), axis=1)
    sign = np.sign(normals[miss, axis, None][:, 0]).astype(int)
    cell = np.floor(samples[miss] / region_size).astype(int)
    keys = np.column_stack([cell, axis, sign])
    _, label = np.unique(keys, axis=0, return_inverse=True)
    regions = []
    for g in range(label.max() + 1):
        idx = miss[label.reshape(-1) == g]
        if len(idx) < min_samples:
            continue
        n = normals[idx].mean(axis=0)
        n /= np.linalg.norm(n)
        pts = samples[idx]
        c = pts.mean(axis=0)
        centre = pts[np.argmin(np.linalg.norm(pts - c, axis=1))]
        # In-face principal directions (PCA of the points projected on the face).
        d = pts - c
        d -= np.outer(d @ n, n)
        w, v = np.linalg.eigh(d.T @ d)
        major = v[:, 2]
        minor = np.cross(n, major)
        ext = (d @ minor).min(), (d @ minor).max()
        regions.append({"indices": idx, "centre": centre, "mean": c, "normal": n, "major": major, "minor": minor,
                        "minor_extent": ext})
    return regions


def _tilted_view(normal, tilt):
    """View direction z_P: -normal turned by ``tilt`` toward looking down (-z)."""
    z = -np.asarray(normal, dtype=float)
    down = np.array([0.0, 0.0, -1.0])
    h = down - (down @ z) * z
    if np.linalg.norm(h) < 1e-9:  # already looking straight down or up
        return z
    h /= np.linalg.norm(h)
    return np.cos(tilt) * z + np.sin(tilt) * h


def region_sweeps(region, tilts_deg=(0.0, 25.0, 45.0), step: float = 0.003, standoff: float = 0.150,
                  layout=DEFAULT_LAYOUT):
    """{(tilt_deg, flip): (X_TP (k, 4, 4), targets (k, 3))}: a sweep across the
    region's minor extent through its mean, aimed at points on the face, laser line
    along the region's major direction (flip -1: reversed, so the probe's camera is
    on the other side of the laser plane)."""
    lo, hi = region["minor_extent"]
    s = np.arange(lo, hi + 1e-9, step) if hi - lo > step else np.array([0.5 * (lo + hi)])
    targets = region["mean"] + np.outer(s, region["minor"])
    # Back onto the face plane through the region's surface centre.
    n = region["normal"]
    targets -= np.outer((targets - region["centre"]) @ n, n)
    out = {}
    for tilt in tilts_deg:
        z = _tilted_view(n, units.deg_to_rad(tilt))
        for flip in (1.0, -1.0):  # the line either way: the camera on one side or the other
            x = flip * (region["major"] - (region["major"] @ z) * z)
            x /= np.linalg.norm(x)
            R = np.column_stack([x, np.cross(z, x), z])
            p = targets - (standoff - layout.probe_standoff) * z
            out[(float(tilt), flip)] = (K.make_transform(np.broadcast_to(R, (len(p), 3, 3)), p), targets)
    return out


def ray_hits(origins, targets, triangles, eps: float = 1e-6) -> np.ndarray:
    """(k,) True where the segment origin -> target crosses a triangle before the
    target (Moeller-Trumbore, vectorized over segments x triangles)."""
    o, t = np.asarray(origins, dtype=float), np.asarray(targets, dtype=float)
    T = np.asarray(triangles, dtype=float)
    d = t - o
    length = np.linalg.norm(d, axis=1)
    d /= length[:, None]
    e1, e2 = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
    pvec = np.cross(d[:, None, :], e2[None, :, :])
    det = np.einsum("ktj,tj->kt", pvec, e1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tvec = o[:, None, :] - T[None, :, 0]
        u = np.einsum("ktj,ktj->kt", tvec, pvec) * inv
        qvec = np.cross(tvec, e1[None, :, :])
        v = np.einsum("kj,ktj->kt", d, qvec) * inv
        dist = np.einsum("tj,ktj->kt", e2, qvec) * inv
        hit = ((np.abs(det) > 1e-15) & (u >= 0) & (v >= 0) & (u + v <= 1) & (dist > eps) & (dist < length[:, None] - 1e-4))
    return hit.any(axis=1)


def occluded(X_TP, targets, triangles, layout=DEFAULT_LAYOUT) -> np.ndarray:
    """Sweep locations whose laser beam from the emitter (at the flange) to the
    target is blocked by the part."""
    flange = X_TP[:, :3, 3] - layout.probe_standoff * X_TP[:, :3, 2]
    return ray_hits(flange, targets, triangles)


def camera_blind(X_TP, targets, normal, mesh, model, layout=DEFAULT_LAYOUT) -> np.ndarray:
    """Sweep locations whose camera (``model.baseline`` across the laser plane) does
    not see the target (``probe_model.camera_sees``)."""
    from scancell.scanning.probe_model import camera_sees

    cam = np.einsum("nij,j->ni", X_TP[:, :3, :3], model.camera_in_P(layout.probe_standoff)) + X_TP[:, :3, 3]
    nrm = np.broadcast_to(np.asarray(normal, dtype=float), (len(X_TP), 3))
    # One ray per location, from its own camera: one batched ray cast.
    return ~camera_sees(np.asarray(targets, dtype=float).reshape(-1, 3), nrm, cam, mesh, model.los_tolerance)

"""What the probe can physically see of a part: the ceiling of any scan's coverage.

Pure numpy + libigl (no Drake).  A surface sample is *visible* if some probe pose
could measure it (the probe model's rules, ``scanning.probe_model``): a view
direction v (from the point toward the probe) with

- incidence acos(v . n) within the model's maximum,
- the emitter at the stand-off along v, and the probe body in front of it (toward
  the part, 90 mm long, 60 mm across), clear of the table top and of the part (its
  axis at least half its width from both),
- the laser's ray from the emitter to the point not meeting the part first,
- for some roll of the probe about v, the camera (the baseline across the laser
  plane) seeing the point: facing it, its ray not meeting the part first.

The arm's reach and the cell's other bodies are left out on purpose: this is what
the probe could see from anywhere above the table, so a plan's coverage against it
says how much of the physically possible it got.  Directions: a Fibonacci sphere of
``n_directions``, rolls every 360 / ``n_rolls`` degrees.
"""

from __future__ import annotations

import numpy as np

from scancell import units
from scancell.models.cell import DEFAULT_LAYOUT


def fibonacci_directions(n: int) -> np.ndarray:
    """n unit vectors spread evenly over the sphere."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def visible_samples(mesh, samples, normals, model, standoff: float = 0.150, layout=DEFAULT_LAYOUT,
                    n_directions: int = 96, n_rolls: int = 6, progress: bool = False) -> np.ndarray:
    """(s,) True where some probe pose could measure the sample (module docstring)."""
    from tqdm import tqdm

    p = np.asarray(samples, dtype=float)
    n = np.asarray(normals, dtype=float)
    dirs = fibonacci_directions(n_directions)
    cos_max = np.cos(units.deg_to_rad(model.max_incidence_deg))
    body_half = 0.5 * max(layout.probe_box[0], layout.probe_box[1])
    eps = 1e-5
    visible = np.zeros(len(p), dtype=bool)
    for v in tqdm(dirs, desc="visibility", unit="direction", disable=not progress, leave=False):
        todo = np.nonzero(~visible & (n @ v >= cos_max))[0]
        if not len(todo):
            continue
        emitter = p[todo] + standoff * v
        # The probe body runs from the emitter (flange) toward the part; both ends clear.
        tip = emitter - layout.probe_box[2] * v
        ok = (emitter[:, 2] >= body_half) & (tip[:, 2] >= body_half)
        todo, emitter, tip = todo[ok], emitter[ok], tip[ok]
        if not len(todo):
            continue
        # ... and clear of the part (its axis at least half its width from the mesh).
        axis = np.concatenate([emitter, 0.5 * (emitter + tip), tip])
        clear = (mesh.distances(axis) >= body_half).reshape(3, -1).all(axis=0)
        todo, emitter = todo[clear], emitter[clear]
        if not len(todo):
            continue
        # The laser: nothing of the part between the point and the emitter.
        _, t = mesh.first_hits(p[todo] + eps * v, np.broadcast_to(v, (len(todo), 3)))
        lit = t >= standoff - eps
        todo, emitter = todo[lit], emitter[lit]
        if not len(todo):
            continue
        # The camera: some roll of the baseline about v.
        a = np.cross(v, [1.0, 0.0, 0.0] if abs(v[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(v, a)
        seen = np.zeros(len(todo), dtype=bool)
        for roll in 2 * np.pi * np.arange(n_rolls) / n_rolls:
            idx = np.nonzero(~seen)[0]
            if not len(idx):
                break
            cam = emitter[idx] + model.baseline * (np.cos(roll) * a + np.sin(roll) * b)
            ray = p[todo[idx]] - cam
            dist = np.linalg.norm(ray, axis=1)
            ray /= dist[:, None]
            facing = np.einsum("ij,ij->i", ray, n[todo[idx]]) < 0
            _, t = mesh.first_hits(cam, ray)
            seen[idx] = facing & (t >= dist - model.los_tolerance)
        visible[todo[seen]] = True
    return visible

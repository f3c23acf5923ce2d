"""An unseen-style map suite: a second generator, written apart from ``random_maps``
and not tuned on (the planners' settings were chosen on ``random_maps``).

Each map: a grey field from a few random plane waves over the (angle, time)
cylinder, then black until a target forbidden fraction drawn in [10 %, 40 %] is
reached, of one of three kinds:

- ``field``: rectangles and slanted bars (reach limits that move with the path);
- ``pause``: two walls 1 s apart whose only gaps are half a turn apart (no motion
  within the default limits passes both: at least one pause), plus a field;
- ``reversal``: an obstacle with a corridor through it that swings out by 30-80 deg
  and back (the paper's Fig. 8 case: the way round turns the table back), plus a
  field.

Values fall towards black over a few cells (by the distance to the nearest black
cell), every location keeps a free angle, and the start is the lightest cell of
location 0.  ``unseen_suite`` gives three sizes (180 x 200, 360 x 480, 360 x 1000).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from scancell.planning.configuration_map import ConfigurationMap

SIZES = ((180, 200), (360, 480), (360, 1000))
KINDS = ("field", "pause", "reversal")


def _wrap_deg(x):
    return (x + 180.0) % 360.0 - 180.0


def unseen_map(seed: int, n_angles: int = 360, n_locations: int = 480, dt: float = 0.1,
               kind: str | None = None) -> tuple[ConfigurationMap, float]:
    """One map of the unseen-style suite and its start angle (module docstring)."""
    rng = np.random.default_rng([seed, 7919])
    kind = kind or KINDS[seed % 3]
    if kind not in KINDS:
        raise ValueError(f"unknown map kind {kind!r}; choose one of {KINDS}")
    ang = np.arange(n_angles)[:, None] * (360.0 / n_angles)  # deg
    t = np.arange(n_locations)[None, :] * dt
    T = n_locations * dt
    grey = np.zeros((n_angles, n_locations))
    for _ in range(6):
        k_th = rng.integers(1, 5)
        k_t = rng.uniform(0.0, 3.0) * 2 * math.pi / T
        grey += rng.uniform(0.3, 1.0) * np.cos(np.deg2rad(ang) * k_th + k_t * t + rng.uniform(0, 2 * math.pi))
    grey = 0.25 + 0.75 * (grey - grey.min()) / (np.ptp(grey) + 1e-12)
    target = rng.uniform(0.10, 0.40)
    black = np.zeros(grey.shape, dtype=bool)

    if kind == "pause":
        j = int(rng.uniform(0.25, 0.6) * n_locations)
        gap = rng.uniform(0, 360)
        half = rng.uniform(5, 10)
        for jj, g in ((j, gap), (j + int(round(1.0 / dt)), gap + 180.0)):
            black[:, jj] = np.abs(_wrap_deg(ang[:, 0] - g)) > half
    elif kind == "reversal":
        t0 = rng.uniform(0.1, 0.5) * T
        t1 = t0 + rng.uniform(0.25, 0.4) * T
        amp = rng.uniform(30, 80) * rng.choice([-1, 1])
        centre0 = rng.uniform(0, 360)
        inside = (t >= t0) & (t <= t1)
        s = np.clip((t - t0) / (t1 - t0), 0, 1)
        centre = centre0 + amp * np.sin(math.pi * s)
        half = rng.uniform(8, 20)
        near = np.abs(_wrap_deg(ang - centre0 - amp / 2)) < abs(amp) / 2 + 60  # the obstacle around the corridor
        black |= inside & near & (np.abs(_wrap_deg(ang - centre)) > half)

    # a field of rectangles and slanted bars until the target fraction
    tries = 0
    while black.mean() < target and tries < 200:
        tries += 1
        if rng.uniform() < 0.6:
            c_th, c_t = rng.uniform(0, 360), rng.uniform(0, T)
            w_th, w_t = rng.uniform(10, 60), rng.uniform(0.02, 0.10) * T
            black |= (np.abs(_wrap_deg(ang - c_th)) < w_th / 2) & (np.abs(t - c_t) < w_t / 2)
        else:
            slope = rng.uniform(-12, 12)  # deg/s: a limit that moves with the path
            c_th, t0 = rng.uniform(0, 360), rng.uniform(0, T)
            dur, width = rng.uniform(0.1, 0.3) * T, rng.uniform(8, 30)
            black |= (np.abs(_wrap_deg(ang - (c_th + slope * (t - t0)))) < width / 2) & (t >= t0) & (t <= t0 + dur)
    # every location keeps a free angle
    for j in np.flatnonzero(black.all(axis=0)):
        black[rng.integers(n_angles), j] = False

    dist = ndimage.distance_transform_edt(~np.tile(black, (3, 1)))[n_angles:2 * n_angles]  # wraps in angle
    fade = 1.0 - np.exp(-dist / max(2.0, n_angles / 120))
    value = np.clip(grey * (0.15 + 0.85 * fade), 0.02, 1.0)
    value[black] = 0.0
    cmap = ConfigurationMap.from_array(value, dt, meta=dict(kind=f"unseen/{kind}", seed=int(seed),
                                                            target_black=float(target)))
    return cmap, cmap.brightest_angle(0)


def unseen_suite(seed: int = 9000, per_size: int = 12, sizes=SIZES):
    """[(name, cmap, theta0)]: per_size maps of each size, kinds in turn."""
    out = []
    for si, (n_angles, n_loc) in enumerate(sizes):
        for i in range(per_size):
            s = seed + 100 * si + i
            cmap, theta0 = unseen_map(s, n_angles, n_loc, kind=KINDS[i % 3])
            out.append((f"unseen/{n_angles}x{n_loc}/{KINDS[i % 3]}/{s}", cmap, theta0))
    return out

"""The table's motion from position readings: what a host that can only ask ``H``
(the serial driver, the LCM bridge process) knows about the speed.  Plain numpy."""

from __future__ import annotations

import numpy as np

# H readings the velocity is fitted over (s).
VELOCITY_WINDOW_S = 0.1


def motion_from_readings(readings) -> tuple[float, bool]:
    """(velocity rad/s, moving) from ``(wall time s, H rad)`` readings, oldest first:
    the least-squares slope over all of them (the caller keeps the window)."""
    if len(readings) < 2:
        return 0.0, False
    a = np.asarray(readings, dtype=float)
    t, x = a[:, 0] - a[-1, 0], a[:, 1]
    moving = bool(np.ptp(x) > 0.0)
    tc = t - t.mean()
    den = float(tc @ tc)
    if den <= 0.0 or not moving:
        return 0.0, moving
    return float(tc @ (x - x.mean()) / den), moving


def trim_window(readings: tuple, now: float, window: float = VELOCITY_WINDOW_S) -> tuple:
    """The readings no older than ``window`` before ``now`` (at least the newest two)."""
    keep = tuple(r for r in readings if now - r[0] <= window + 1e-9)
    return keep if len(keep) >= 2 else tuple(readings[-2:])

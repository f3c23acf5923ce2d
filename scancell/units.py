"""Unit conversions at the edges: the one place degrees and millimetres meet SI.

Everything inside scancell is metres and radians.  Files, the command line and the
table's ASCII protocol speak millimetres and degrees; they convert here and nowhere
else.  All functions accept scalars or numpy arrays.
"""

from __future__ import annotations

import numpy as np

MM_PER_M = 1000.0
DEG_PER_RAD = 180.0 / np.pi


def deg_to_rad(deg):
    """Degrees -> radians (scalar or array)."""
    return np.asarray(deg, dtype=float) / DEG_PER_RAD if np.ndim(deg) else float(deg) / DEG_PER_RAD


def rad_to_deg(rad):
    """Radians -> degrees (scalar or array)."""
    return np.asarray(rad, dtype=float) * DEG_PER_RAD if np.ndim(rad) else float(rad) * DEG_PER_RAD


def mm_to_m(mm):
    """Millimetres -> metres (scalar or array)."""
    return np.asarray(mm, dtype=float) / MM_PER_M if np.ndim(mm) else float(mm) / MM_PER_M


def m_to_mm(m):
    """Metres -> millimetres (scalar or array)."""
    return np.asarray(m, dtype=float) * MM_PER_M if np.ndim(m) else float(m) * MM_PER_M

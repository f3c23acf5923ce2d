"""Size and range limits of scancell's inputs, in one place.

Each bound is what a workstation of this project's kind (a few cores, ~16-32 GB)
handles in reasonable time and memory, and is checked *before* anything is
allocated, with an error naming the input, its size and the limit.  Size limits a
bigger machine can legitimately exceed are read through :func:`limit`, so
``SCANCELL_MAX_SCAN_LOCATIONS=500000`` (for example) raises one; range limits that
guard against nonsense (a table speed of 1e-12 rad/s) are fixed.
"""

from __future__ import annotations

import math
import os

from scancell.units import deg_to_rad

ENV_PREFIX = "SCANCELL_"


def limit(name: str, default: float) -> float:
    """Size limit ``name`` (e.g. ``MAX_SCAN_LOCATIONS``): ``$SCANCELL_<name>`` if set
    (a positive number), else ``default``."""
    text = os.environ.get(ENV_PREFIX + name)
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"${ENV_PREFIX}{name}={text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"${ENV_PREFIX}{name}={text!r} must be a finite number > 0")
    return value


def how_to_raise(name: str) -> str:
    return f"set ${ENV_PREFIX}{name} to raise it on a bigger machine"


# -- sizes (raise with $SCANCELL_<NAME>) --------------------------------------------------------
# Locations of one scan path: 100 000 at the usual 0.2 s is 5.5 h of scanning; its
# 360-angle configuration map is 288 MB of float64.
MAX_SCAN_LOCATIONS = 100_000
# A scan path file (CSV ~ 80 bytes per location).
MAX_SCAN_PATH_FILE_BYTES = 64 * 2**20
# Any one array read from an NPZ, from its header (shape x itemsize) before loading:
# a 12 MB file can inflate to 12 GB.
MAX_ARRAY_BYTES = 2 * 2**30
# Poses of one IK batch: ~400 bytes of output each (8 branches x 6 joints).
MAX_IK_POSES = 10_000_000
# Cells of the optimal planner's state lattice (angles x speeds x locations): the DP
# keeps one decision per cell, 4 bits (1 byte above 14 acceleration levels), plus
# ~8 bytes per (location, angle): 360 x 5000 locations at dt 0.1 s (558 M cells)
# plans in ~0.4 GB above the process's own; 1e9 cells stay under ~1 GB.
MAX_LATTICE_CELLS = 1_000_000_000
# Table angles of a configuration map (for scenario checks): 0.05 deg.
MAX_MAP_ANGLES = 7_200

# -- ranges (fixed) -----------------------------------------------------------------------------
# Planner table limits (TableLimits): beyond these the lattices and rays degenerate
# (1e-12 rad/s: an astronomically fine grid; 1e12: a single angle node).
TABLE_SPEED_RANGE = (deg_to_rad(0.01), deg_to_rad(3600.0))  # rad/s
TABLE_ACCEL_RANGE = (deg_to_rad(0.01), deg_to_rad(360_000.0))  # rad/s^2
# Firmware control-loop rate (Hz): an 8-bit MCU's timer interrupt, and what the
# Python firmware can be stepped at in a simulation.
LOOP_HZ_RANGE = (10.0, 100_000.0)
# The emulator's workpiece inertia about the table axis (kg m^2): a part the
# disc can carry (0 = an empty table).
WORKPIECE_INERTIA_RANGE = (0.0, 10.0)


def check_size(what: str, n: float, name: str, unit: str = "") -> None:
    """ValueError unless ``n`` <= the (possibly raised) limit ``name``."""
    cap = limit(name, globals()[name])
    if n > cap:
        u = f" {unit}" if unit else ""
        raise ValueError(f"{what}: {n:,.0f}{u} is more than the limit of {cap:,.0f}{u} ({how_to_raise(name)})")

# The certified lower bound's time budget per map location (s) in ``scancell compare``
# (its branch-and-bound stops before a level that would overrun it; the envelope's tree gets
# another 25 % after its root's work): 96 min for the 36-map suite with 2 jobs on 2
# cores.  More time reaches finer levels, a tighter bound (0.3 until a map stopped on the
# time left a few seconds short of a level that closed its gap: docs/planners.md).
BOUND_SECONDS = 0.4

# -- required clearances (m, fixed) -------------------------------------------------------------
# What the scan plans keep and the trajectory check of every simulated run (and of an
# exported program) holds: a configuration map for a scan makes a cell black where the
# probe body or an arm link comes closer than this to anything (``ValueParams.required``),
# and a run that comes closer fails its check.
# The probe body: a real cell's part placement on the table, table-axis and hand-eye
# calibration and the arm's absolute accuracy each err by up to a millimetre or so, and
# they add; 5 mm is about twice their sum, what a cell operator accepts beside a
# fixtured part.  It costs the scan nothing along its view: the probe's range window
# starts 100 mm from the flange and its body is 90 mm long, so any point it measures is
# at least 10 mm beyond its tip (the stand-off, 150 mm, leaves 60 mm).
PROBE_CLEARANCE = 0.005
# The arm's links: their collision shapes are the bare links' hulls, without the
# cables and hoses of the dress pack that run along them (~10 mm proud), and a long
# link carries the largest of the arm's position errors: 15 mm.
ARM_CLEARANCE = 0.015
# A scan's map keeps each of them plus this (m): the map checks the locations, and the
# arm moves between them (the follower's interpolation, its servo's tracking): the
# executed trajectory came up to 0.5 mm closer than the locations (the cylinder's helix
# over the table disc; the mold's cavity band 0.1 mm).
PLAN_CLEARANCE_ALLOWANCE = 0.001

"""Multi-pass scan plans: a whole part scanned as a sequence of passes joined by
transfer motions.

Pure numpy (no Drake).  A pass is a probe path over one region of the part (a
helix on a cylinder's side, a spiral over its top, a band along a block's walls);
``propose_passes(workpiece)`` gives the passes that together see the part's exposed
surface (all but the face on the table):

- cylinder: a band low on the side (the probe tilted down, clear of the table), a
  helix on the side, a spiral over the top;
- sphere: a spiral from near the pole to below the equator, and two bands lower
  down (the probe looking nearly level);
- block: a raster over the top, two bands along the walls;
- stepped (a two-step block): rasters over both tops, a band round the footprint and
  one round the high half (its walls above the low half and the riser);
- mold: the rim (raster over the top), the outer walls (two bands), the inner walls
  (two bands from inside, the inner corners turned in steps, joint 4 bounded so the
  table turns the walls to the probe: ``ScanPass.q4_max_deg``), the cavity floor (two
  rasters, the probe turned half a turn between them); adaptive rounds fill what is
  left.

``join(plan)`` joins the passes into one path with transfer locations between them
(``transfer``: back off along the view, move the flange in a straight line while
the orientation turns, come in again), so one configuration map checks every
location of the scan, the transfers included (collisions, joint limits, reach at
each table angle), and one Ray Shooting plan turns the table through the whole
scan, transfers and all.  ``labels`` tell each location's pass (-1: transfer).

A pause turns the table under a still arm: ``retract_pose`` is the probe's way out
of the part's ``swept_envelope`` first (back along the view, then straight up), the
arm follower's (diagrams/arm_follower.py) before the table turns and, reversed, its
way in after.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scancell import units
from scancell.models import cell as C
from scancell.models.cell import DEFAULT_LAYOUT
from scancell.planning import kinematics as K
from scancell.planning.scan_paths import (ScanPath, _frames_from_view, cylinder_pattern, planar_pattern,
                                         sphere_pattern)

# Spacing of the probe locations along a pass (m): the profile spacing on the part,
# below twice the coverage radius (2 mm), so a band scanned evenly counts as covered.
STEP = 0.003
# Rows of a raster this far apart: the 40 mm laser line overlaps its neighbours' by 10 mm.
RASTER_SPACING = 0.030
# Transfers: the probe backs off this far along its view, and moves at most this far
# (m) / turns at most this much per location.
TRANSFER_RETREAT = 0.03
TRANSFER_STEP = 0.012
TRANSFER_TURN_DEG = 6.0


@dataclass
class ScanPass:
    """One pass: a name and its path (locations in T).  ``q4_max_deg``: if set, the
    table angles of its locations are limited to those where joint 4 is within
    +-q4_max_deg (below its +-190 deg limit by more than a step's turn): a probe that
    reaches a cavity's walls at any table angle would otherwise, the table still,
    wind the wrist round the cavity past joint 4's limit, which the map (IK per
    location, joint 4 modulo a turn) does not see but the arm, following the path
    continuously, meets.  Within the bound at every location, the arm's continuous
    joint 4 is the map's."""

    name: str
    path: ScanPath
    q4_max_deg: float | None = None


@dataclass
class ScanPlan:
    """The passes of a whole-part scan, in order.  ``joint_margin_deg``: if set, the
    map keeps only the table angles where, at every location of the joined scan
    (transfers included), each arm joint whose range is under a turn (joints 1, 2, 3,
    5) stays this far inside its limits (``joints_within``).  The map's joint-range
    factor only falls to zero at a limit, and Ray Shooting keeps the table as long as
    the cells are bright, so without the floor a scan whose free band is edged by a
    joint limit rides that edge (the sphere's bands: joint 5 at 0.0 deg)."""

    workpiece: str
    passes: list = field(default_factory=list)
    joint_margin_deg: float | None = None
    # Joint 6 (the probe's roll, limits +-360 deg) as the IK gives it within +-q6_max_deg
    # at every location (``joint_value_within``): with the table still, the arm can
    # circle a small top (the sphere's cap), rolling joint 6 a turn per circle, until
    # it meets +-360 deg and the follower's next IK (the angle nearest the last within
    # the limits) is a turn away: the servo spun the probe a full turn in 0.2 s.
    q6_max_deg: float | None = None

    def __post_init__(self):
        if not self.passes:
            raise ValueError(f"a scan plan of {self.workpiece!r} needs at least one pass")

    @property
    def names(self) -> list:
        return [p.name for p in self.passes]


def _ring(centre_z, radius, view_tilt_deg, n, standoff, dt, phi0=0.0, target_radius=None, z_of=None):
    """Locations on a horizontal ring around the z axis: targets at ``target_radius``
    (default ``radius``) and height ``centre_z``, the view the inward normal tilted
    down by ``view_tilt_deg``, the laser line in the vertical plane of the view."""
    phi = phi0 + 2 * np.pi * np.arange(n) / n
    out = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], axis=-1)
    r = radius if target_radius is None else target_radius
    z = np.full(n, centre_z) if z_of is None else z_of(phi)
    pts = r * out + np.column_stack([np.zeros(n), np.zeros(n), z])
    t = units.deg_to_rad(view_tilt_deg)
    view = -np.cos(t) * out + np.sin(t) * np.array([0.0, 0.0, -1.0])
    up = np.tile([0.0, 0.0, 1.0], (n, 1))
    return _frames_from_view(pts, view, up, standoff)


def _disc_raster(radius, top_z, standoff, step=STEP):
    """A zig-zag raster over a horizontal disc, probe pointing down, the laser line
    along y across the rows, rows RASTER_SPACING apart; locations whose line misses
    the disc are left out."""
    half = 0.5 * 0.040  # the laser line's half length at the stand-off
    n_rows = int(np.ceil((2 * radius - 2 * half) / RASTER_SPACING)) + 1
    ys = (np.arange(n_rows) - (n_rows - 1) / 2) * RASTER_SPACING
    pts = []
    for k, y in enumerate(ys):
        reach = np.sqrt(max(radius**2 - max(abs(y) - half, 0.0) ** 2, 0.0))
        xs = np.arange(-reach, reach + 1e-9, step)
        xs = xs[::-1] if k % 2 == 0 else xs  # from +x: where the side helix ends
        pts.append(np.column_stack([xs, np.full(len(xs), y), np.full(len(xs), top_z)]))
    pts = np.concatenate(pts)
    n = len(pts)
    return _frames_from_view(pts, np.tile([0.0, 0.0, -1.0], (n, 1)), np.tile([0.0, 1.0, 0.0], (n, 1)), standoff)


# The sphere's bands under the equator: (latitude of the aim point, view tilt down
# from the inward horizontal, deg; negative: looking up).  The incidence at the aim
# point is the latitude's depth minus the upward tilt.
SPHERE_BANDS = ((-20.0, -10.0), (-40.0, -20.0), (-58.0, -25.0), (-72.0, -25.0))
# Every part's scan keeps its joints this far (deg) inside their limits
# (ScanPlan.joint_margin_deg): the sphere's bands' free table angles are edged by
# joint 5's limit on both sides, ~5 deg from the best angle, and the cylinder's plan
# had ridden joint 5 to 0.8 deg and its export joint 3 to 0.4 deg.
JOINT_MARGIN_DEG = 4.0
# Parts whose plan keeps no joint-margin floor and no joint-6 bound (they would cost
# them coverage).
NO_JOINT_MARGIN = frozenset()
# ... and its joint 6 within this (deg) of zero as the IK gives it (ScanPlan.q6_max_deg;
# the margin to +-180 deg is wider than joint 6 turns between two locations): the
# sphere's arm had circled its cap, winding joint 6 to its +-360 deg limit, and the
# stepped part's had come within 3.0 deg of it.
Q6_MAX_DEG = 150.0
# At most this table speed (deg/s) on a band around the axis: two thirds of the
# planner's default 30 deg/s limit, room for the arm's side-to-side corrections.
BAND_TABLE_SPEED_DEG = 20.0

# Ends of a pass this far inside an edge: a laser line exactly on an edge straddles
# it and gives no return (probe_model), so the last profile goes just inside.
EDGE_MARGIN = 0.0015
# A band along the outer walls rounds each corner in steps of this turn of the view
# (the flange, ~0.15 m from the edge, moves ~11 mm a step: a transfer's step).
CORNER_TURN_DEG = 4.5


# The cavity's wall bands: joint 4 within this (deg) at their locations
# (ScanPass.q4_max_deg).
CAVITY_Q4_MAX_DEG = 150.0
# ... and their stand-offs (m; propose_passes says why).
CAVITY_HIGH_STANDOFF = 0.160
CAVITY_LOW_STANDOFF = 0.180


def joint_value_within(X_WF, branch: int, joint: int, max_deg: float) -> np.ndarray:
    """(...) bool: the branch's IK reaches the flange poses X_WF (..., 4, 4) with
    |q[joint]| <= max_deg (the angle as the IK gives it, in (-180, 180]; joint 0-based).
    For a joint whose range is more than a turn (4, 6) the follower's continuous angle
    then stays the IK's, never winding a turn."""
    q, valid = K.ik(X_WF)
    return valid[..., branch] & (np.abs(q[..., branch, joint]) <= units.deg_to_rad(max_deg))


def joints_within(X_WF, branch: int, margin_deg: float) -> np.ndarray:
    """(...) bool: the branch's IK reaches the flange poses X_WF (..., 4, 4) with each
    joint whose range is under a turn (its angle has one value: joints 1, 2, 3, 5)
    at least ``margin_deg`` inside its limits (ScanPlan.joint_margin_deg)."""
    q, valid = K.ik(X_WF)
    qb = q[..., branch, :]
    single = (C.JOINT_UPPER - C.JOINT_LOWER) < 2 * np.pi
    margin = np.minimum(qb - C.JOINT_LOWER, C.JOINT_UPPER - qb)[..., single].min(axis=-1)
    return valid[..., branch] & (margin >= units.deg_to_rad(margin_deg))


def _wall_bands(size_x, size_y, heights, tilt_deg, standoff, inward=False, margin=EDGE_MARGIN, step=STEP,
                centre_x=0.0):
    """Passes along the four vertical walls of a box (outer walls, or the inner walls
    of a cavity with ``inward``), one band per height, counter-clockwise; the view
    into the wall tilted down by ``tilt_deg``, the laser line in the vertical plane;
    the box centred at (``centre_x``, 0)."""
    hx, hy = size_x / 2, size_y / 2
    walls = [((hx, 0.0), (0.0, 1.0), hy), ((0.0, hy), (-1.0, 0.0), hx),
             ((-hx, 0.0), (0.0, -1.0), hy), ((0.0, -hy), (1.0, 0.0), hx)]
    t = units.deg_to_rad(tilt_deg)
    down = np.array([0.0, 0.0, -1.0])

    def frames(pts, n_out):
        view = -np.cos(t) * n_out + np.sin(t) * down
        return _frames_from_view(pts, view, np.tile([0.0, 0.0, 1.0], (len(pts), 1)), standoff)

    out = []
    for z in heights:
        poses = []
        for w, ((cx, cy), (dx, dy), half) in enumerate(walls):
            n_out = np.array([cx, cy, 0.0]) / np.hypot(cx, cy)  # the wall's outward normal
            if inward:
                n_out = -n_out
            n = int(np.ceil((2 * (half - margin)) / step)) + 1  # ends exactly at the margins
            s = np.linspace(-half + margin, half - margin, n)
            pts = np.column_stack([centre_x + cx + s * dx, cy + s * dy, np.full(len(s), z)])
            if w:
                # Turn round the corner before this wall, the view turning CORNER_TURN_DEG
                # a location (one step from one wall's view to the next had swung the
                # flange ~0.2 m in one location's time, unchecked by the map, past joint
                # limits, and into a cavity's walls).  An outer corner: the probe swings
                # about the corner's edge, aimed at it.  A cavity's (inner) corner: the
                # aim point goes straight across from the last wall's end to this wall's
                # start (aimed at the corner, the probe body would meet the next wall).
                k = int(np.ceil(90.0 / CORNER_TURN_DEG))
                a = units.deg_to_rad(90.0) * (np.arange(1, k) / k - 1.0)  # from the last wall's normal
                n_arc = np.column_stack([np.cos(a) * n_out[0] - np.sin(a) * n_out[1],
                                         np.sin(a) * n_out[0] + np.cos(a) * n_out[1], np.zeros(len(a))])
                if inward:
                    f = (np.arange(1, k) / k)[:, None]
                    aim = (1 - f) * last_end + f * pts[0]
                else:
                    aim = np.tile([centre_x + cx - half * dx, cy - half * dy, z], (len(a), 1))
                poses.append(frames(aim, n_arc))
            last_end = pts[-1]
            poses.append(frames(pts, np.tile(n_out, (len(s), 1))))
        out.append(np.concatenate(poses))
    return out


def propose_passes(workpiece: str, standoff: float = 0.150, dt: float = 0.2, step: float = STEP) -> ScanPlan:
    """The passes that scan the workpiece's exposed surface (module docstring).
    ``step``: the location spacing along a pass (m).  A kinematic scan takes one
    profile per location, so it needs ``step`` below twice the coverage radius; a
    simulated scan takes profiles at the trigger's rate between locations too, and
    can space them wider."""
    wp = C.workpiece(workpiece)

    def make(name, X, at=None):
        return ScanPass(name, ScanPath(X, dt=dt, standoff=at or standoff, name=name, workpiece=workpiece))

    if wp.kind == "cylinder":
        r, h = wp.size
        n_ring = int(round(2 * np.pi * r / step))
        # From 40 mm up to 10 mm above the top edge, 25 mm a turn: with the 40 mm line,
        # every azimuth is seen from the low band's reach to the top edge.  (From 35 mm,
        # the probe body's lower edge passed 4.5 mm over the table disc: within the
        # required clearance, scancell.limits.PROBE_CLEARANCE.)
        helix = cylinder_pattern(r, h, standoff=standoff, turns=5.0, per_turn=n_ring, margin=-0.010,
                                 bottom_margin=0.040, dt=dt)
        passes = [make("side, low band", _ring(0.020, r, 35.0, n_ring, standoff, dt, phi0=2 * np.pi / n_ring)[::-1]),
                  make("side, helix", helix.X_TP),
                  make("top, raster", _disc_raster(r, h, standoff, step))]
    elif wp.kind == "sphere":
        r, c = wp.size[0], wp.sphere_centre_z
        # From near the pole (the cap is seen from every azimuth) to below the
        # equator, 20 deg of latitude a turn (the line spans ~33 deg), step-spaced.
        spiral = sphere_pattern(r, standoff=standoff, turns=4.5, per_turn=int(round(2 * np.pi * r / step)),
                                lat_top_deg=88.0, lat_bottom_deg=-5.0, dt=dt, centre_z=c)
        passes = [make("upper spiral", spiral.X_TP)]
        # Bands under the equator, the probe below the sphere looking up at it (the
        # stem lifts the sphere so the probe fits under it), down to the stem.  Each
        # starts (and, a full turn later, ends) at the azimuth where the spiral ended,
        # so a transfer is a short move down the same side, not half way around.
        end = spiral.X_TP[-1, :3, 3]
        phi_end = float(np.arctan2(end[1], end[0]))
        for k, (lat_deg, tilt) in enumerate(SPHERE_BANDS):
            lat = units.deg_to_rad(lat_deg)
            # A band turns the table once around (the arm stays on its side of the
            # part): a short ring gets more locations, so the table need not turn
            # faster than BAND_TABLE_SPEED_DEG.
            n_ring = max(int(round(2 * np.pi * r * np.cos(lat) / step)), int(np.ceil(360.0 / (BAND_TABLE_SPEED_DEG * dt))))
            band = _ring(c + r * np.sin(lat), r, tilt, n_ring, standoff, dt, target_radius=r * np.cos(lat),
                         phi0=phi_end + (2 * np.pi / n_ring if k % 2 == 0 else 0.0))
            passes.append(make(f"band at {lat_deg:g} deg", band[::-1] if k % 2 == 0 else band))
    elif wp.kind in ("box", "mold"):
        sx, sy, h = wp.size[0], wp.size[1], wp.height
        top = planar_pattern(sx, sy, h, standoff=standoff, line_spacing=RASTER_SPACING, step=step, margin=EDGE_MARGIN,
                             dt=dt)
        low, high = _wall_bands(sx, sy, (0.3 * h, 0.75 * h), 35.0, standoff, step=step)
        passes = [make("top", top.X_TP), make("walls, high band", high), make("walls, low band", low)]
        if wp.kind == "mold":
            _, _, depth, wall, floor = wp.size
            cx, cy = sx - 2 * wall, sy - 2 * wall
            # The inner walls from inside, 30 mm clear of the corners (at 25 mm the
            # probe body touches the next wall), two bands: the high one tilted 40 deg
            # down into the wall, the low one 50 deg (flatter, the probe body would dip
            # under the rim); the corners between, turned in steps (_wall_bands).
            # Both backed off from the 150 mm stand-off (within the 100-200 mm range) to
            # keep the probe body's required clearance (scancell.limits) near the
            # corners: at 150 mm it came within 6 mm of the walls at 8 of the high
            # band's locations (5.0 mm at the closest) and 35 of the low band's
            # (2.4 mm), which the map would leave out; at 160 / 180 mm none (8.2 / 7.7 mm).
            (high,) = _wall_bands(cx, cy, (floor + 0.75 * (depth - floor),), 40.0, CAVITY_HIGH_STANDOFF,
                                  inward=True, margin=0.030, step=step)
            (low,) = _wall_bands(cx, cy, (floor + 0.3 * (depth - floor),), 50.0, CAVITY_LOW_STANDOFF,
                                 inward=True, margin=0.030, step=step)
            cavity = [make("cavity walls, high band", high, CAVITY_HIGH_STANDOFF),
                      make("cavity walls, low band", low, CAVITY_LOW_STANDOFF)]
            for p in cavity:
                p.q4_max_deg = CAVITY_Q4_MAX_DEG
            passes += cavity
            # The floor: rasters with the camera on either side of the laser plane (one
            # side's wall hides the floor beside it from the camera).
            # From 180 mm (in the 100-200 mm range): the probe body stays above the rim.
            fl = planar_pattern(cx, cy, floor, standoff=0.180, line_spacing=RASTER_SPACING, step=step,
                                margin=0.015, dt=dt).X_TP
            flipped = fl[::-1].copy()
            flipped[:, :3, :2] *= -1.0  # the probe turned half a turn about its view
            passes += [make("cavity floor", fl), make("cavity floor, turned", flipped)]
    elif wp.kind == "stepped":
        sx, sy, zl, zh = wp.size

        def raster(cx, top_z, turned=False):
            X = planar_pattern(sx / 2, sy, top_z, standoff=standoff, line_spacing=RASTER_SPACING, step=step,
                               margin=EDGE_MARGIN, dt=dt).X_TP.copy()
            X[:, 0, 3] += cx
            if turned:  # the probe half a turn about its view: the camera on the other side
                X = X[::-1].copy()
                X[:, :3, :2] *= -1.0
            return X

        # The low top with the camera on the far side from the riser (on the near side
        # the riser hides the top's strip beside it from the camera); the walls: one
        # band round the whole footprint (the low half's walls and the foot of the
        # high half's), one round the high half (its upper walls and the riser).
        (low,) = _wall_bands(sx, sy, (0.5 * zl,), 35.0, standoff, step=step)
        (high,) = _wall_bands(sx / 2, sy, (0.5 * (zl + zh),), 35.0, standoff, step=step, centre_x=sx / 4)
        passes = [make("high top", raster(sx / 4, zh)), make("low top", raster(-sx / 4, zl, turned=True)),
                  make("walls, high band", high), make("walls, low band", low)]
    else:  # pragma: no cover - cell.WORKPIECES holds these kinds only
        raise ValueError(f"no scan passes for workpiece kind {wp.kind!r}")
    floor = workpiece not in NO_JOINT_MARGIN
    return ScanPlan(workpiece, passes, joint_margin_deg=JOINT_MARGIN_DEG if floor else None,
                    q6_max_deg=Q6_MAX_DEG if floor else None)


# -- transfers ----------------------------------------------------------------------------
def _slerp(R0, R1, s):
    """Rotation matrices from R0 to R1 at fractions s (k,) (axis-angle of R0^T R1)."""
    Rr = R0.T @ R1
    angle = np.arccos(np.clip((np.trace(Rr) - 1) / 2, -1.0, 1.0))
    if angle < 1e-9:
        return np.broadcast_to(R0, (len(s), 3, 3)).copy()
    if np.pi - angle < 1e-6:  # half a turn: the axis from the symmetric part
        w, v = np.linalg.eigh(Rr + Rr.T)
        axis = v[:, np.argmax(w)]
    else:
        axis = np.array([Rr[2, 1] - Rr[1, 2], Rr[0, 2] - Rr[2, 0], Rr[1, 0] - Rr[0, 1]]) / (2 * np.sin(angle))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.asarray(s)[:, None, None] * angle
    return R0 @ (np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * (k @ k))


def _polyline_points(P, s) -> np.ndarray:
    """(len(s), 3) points at fractions s (0..1) of the arc length along the polyline
    P (m, 3): the transfers' way over the part and a pause's way out walk it."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    if arc[-1] <= 0.0:
        return np.repeat(P[-1:], len(s), axis=0)
    a = np.asarray(s, dtype=float) * arc[-1]
    return np.column_stack([np.interp(a, arc, P[:, i]) for i in range(3)])


def transfer(X_a, X_b, layout=DEFAULT_LAYOUT, retreat: float = TRANSFER_RETREAT, via_z: float | None = None) -> np.ndarray:
    """Locations (k, 4, 4) strictly between the probe poses X_a and X_b (in T): back
    off ``retreat`` along -z_P, the flange in a straight line while the orientation
    turns (slerp) -- or, with ``via_z``, up to that height, across and down -- in
    again; steps no longer than TRANSFER_STEP / TRANSFER_TURN_DEG."""
    X_a, X_b = np.asarray(X_a, dtype=float), np.asarray(X_b, dtype=float)
    off = layout.probe_standoff
    fa = X_a[:3, 3] - off * X_a[:3, 2]  # flanges
    fb = X_b[:3, 3] - off * X_b[:3, 2]
    ra, rb = fa - retreat * X_a[:3, 2], fb - retreat * X_b[:3, 2]
    angle = np.arccos(np.clip((np.trace(X_a[:3, :3].T @ X_b[:3, :3]) - 1) / 2, -1.0, 1.0))
    n_mid = max(1, int(np.ceil(max(np.linalg.norm(rb - ra) / TRANSFER_STEP,
                                   units.rad_to_deg(angle) / TRANSFER_TURN_DEG))))
    n_out = max(1, int(np.ceil(retreat / TRANSFER_STEP)))
    flanges, rots = [], []
    s_out = np.arange(1, n_out + 1) / n_out
    flanges.append(fa + np.outer(s_out, ra - fa))
    rots.append(np.broadcast_to(X_a[:3, :3], (n_out, 3, 3)))
    if via_z is None:
        s_mid = np.arange(1, n_mid) / n_mid
        flanges.append(ra + np.outer(s_mid, rb - ra))
    else:  # a polyline ra -> above ra -> above rb -> rb, walked at even arc length
        corners = np.array([ra, [ra[0], ra[1], via_z], [rb[0], rb[1], via_z], rb])
        length = np.linalg.norm(np.diff(corners, axis=0), axis=1).sum()
        n_mid = max(n_mid, int(np.ceil(length / TRANSFER_STEP)))
        s_mid = np.arange(1, n_mid) / n_mid
        flanges.append(_polyline_points(corners, s_mid))
    rots.append(_slerp(X_a[:3, :3], X_b[:3, :3], s_mid))
    s_in = np.arange(0, n_out) / n_out
    flanges.append(rb + np.outer(s_in, fb - rb))
    rots.append(np.broadcast_to(X_b[:3, :3], (n_out, 3, 3)))
    F, R = np.concatenate(flanges), np.concatenate(rots)
    return K.make_transform(R, F + off * R[:, :, 2])


# A straight transfer whose probe body (its axis, flange to window, 60 mm across)
# comes this close to the part goes over it instead, the flange this high above the top.
TRANSFER_CLEARANCE = 0.05
TRANSFER_HEIGHT = 0.08


def join(plan: ScanPlan, layout=DEFAULT_LAYOUT, mesh=None):
    """(one ScanPath over every pass with transfers between, labels (n,): the pass
    index of each location, -1 on transfers).  A straight transfer whose probe
    body would pass within TRANSFER_CLEARANCE of the part (``mesh``, default the
    workpiece's) goes over it instead (TRANSFER_HEIGHT)."""
    from scancell.scanning.point_cloud import SurfaceMesh

    mesh = mesh or SurfaceMesh.of_workpiece(plan.workpiece)
    top = float(mesh.vertices[:, 2].max())
    X, labels = [], []
    first = plan.passes[0].path
    for k, p in enumerate(plan.passes):
        if k:
            T = transfer(X[-1][-1], p.path.X_TP[0], layout)
            flange = T[:, :3, 3] - layout.probe_standoff * T[:, :3, 2]
            body = np.concatenate([flange + s * T[:, :3, 2] for s in np.linspace(0.0, layout.probe_box[2], 4)])
            if mesh.distances(body).min() < TRANSFER_CLEARANCE:
                T = transfer(X[-1][-1], p.path.X_TP[0], layout, via_z=top + layout.probe_standoff + TRANSFER_HEIGHT)
            X.append(T)
            labels.append(np.full(len(T), -1))
        X.append(p.path.X_TP)
        labels.append(np.full(len(p.path), k))
    path = ScanPath(np.concatenate(X), dt=first.dt, standoff=first.standoff, name=f"{plan.workpiece} whole part",
                    workpiece=plan.workpiece)
    return path, np.concatenate(labels)


def plan_lines(plan: ScanPlan, labels=None) -> list:
    """A short printable description of the passes."""
    out = []
    for k, p in enumerate(plan.passes):
        out.append(f"  pass {k + 1}: {p.name:<24} {len(p.path):5d} locations ({p.path.duration:6.1f} s)")
    if labels is not None:
        n_t = int((np.asarray(labels) < 0).sum())
        out.append(f"  transfers: {n_t} locations; whole scan {len(labels)} locations")
    return out


# -- pauses: the probe out of the part's reach while the table turns -----------------------
# A pause turns the table with the arm still: first the probe backs off along its view
# (TRANSFER_RETREAT, as a transfer does) and, unless that is enough, rises straight up
# until its body is this far above the part's top (any turn of the body about the
# flange included), clear of everything the turning part sweeps.
PAUSE_CLEARANCE = 0.02


def swept_envelope(workpiece: str, layout=DEFAULT_LAYOUT) -> tuple:
    """(radius, top) of what the part sweeps as the table turns: the cylinder about
    the table axis (in T) that holds the part's surface (m)."""
    from scancell.scanning.point_cloud import SurfaceMesh

    V = SurfaceMesh.of_workpiece(workpiece).vertices
    V = V @ K.X_TO(layout)[:3, :3].T + K.X_TO(layout)[:3, 3]
    return float(np.hypot(V[:, 0], V[:, 1]).max()), float(V[:, 2].max())


def _body_corners(X_TP, layout=DEFAULT_LAYOUT) -> np.ndarray:
    """(..., 8, 3) corners of the probe body (probe_box, its base on the flange) of
    probe poses X_TP (..., 4, 4), in their frame."""
    bx, by, bz = layout.probe_box
    c = np.array([[sx * bx / 2, sy * by / 2, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, bz)])
    c[:, 2] -= layout.probe_standoff  # from P back to the flange
    X_TP = np.asarray(X_TP, dtype=float)
    return np.einsum("...ij,kj->...ki", X_TP[..., :3, :3], c) + X_TP[..., None, :3, 3]


def envelope_gap(X_TP, envelope, layout=DEFAULT_LAYOUT) -> np.ndarray:
    """How far (m) the probe body of poses X_TP (..., 4, 4) in T stays outside the
    swept ``envelope`` (radius, top): over its corners, the least of (height above
    the top, or distance outside the radius, whichever is larger); < 0: inside."""
    p = _body_corners(X_TP, layout)
    radius, top = envelope
    return np.maximum(p[..., 2] - top, np.hypot(p[..., 0], p[..., 1]) - radius).min(axis=-1)


def safe_height(envelope, layout=DEFAULT_LAYOUT, clearance: float = PAUSE_CLEARANCE) -> float:
    """Flange height (in T) from which the probe body, turned any way about the flange,
    stays ``clearance`` above the swept envelope's top."""
    bx, by, bz = layout.probe_box
    return envelope[1] + clearance + float(np.sqrt(bz**2 + (bx / 2) ** 2 + (by / 2) ** 2))


def retract_waypoints(X_TP, envelope, layout=DEFAULT_LAYOUT, retreat: float = TRANSFER_RETREAT,
                      clearance: float = PAUSE_CLEARANCE) -> np.ndarray:
    """(m, 3) flange positions (in T) of the way out of location X_TP before a pause
    turns the table, the orientation kept: the location's flange; if its body is
    within ``clearance`` of the swept ``envelope``, backed off ``retreat`` along the
    view; if still within, straight up to ``safe_height``.  m = 1: already clear."""
    X_TP = np.asarray(X_TP, dtype=float)
    z = X_TP[:3, 2]
    f = X_TP[:3, 3] - layout.probe_standoff * z
    if envelope_gap(X_TP, envelope, layout) >= clearance:
        return f[None]
    X_back = X_TP.copy()
    X_back[:3, 3] -= retreat * z
    f1 = f - retreat * z
    if envelope_gap(X_back, envelope, layout) >= clearance:
        return np.array([f, f1])
    h = max(safe_height(envelope, layout, clearance), f1[2])
    return np.array([f, f1, [f1[0], f1[1], h]])


def leaves_envelope(X_a, X_b, envelope, layout=DEFAULT_LAYOUT) -> bool:
    """Whether a pause between locations X_a and X_b (in T) takes the probe out of the
    swept ``envelope`` (either's way out has more than its own flange): then the probe
    comes back in along X_b's way out; otherwise it goes onto X_b in joint space."""
    return any(len(retract_waypoints(X, envelope, layout)) > 1 for X in (X_a, X_b))


def way_out_fraction(t, retract_time: float):
    """The fraction of the way out (``retract_pose``'s w) at ``t`` s after a pause
    began, given ``retract_time`` for it: smooth start and stop (scalar or array)."""
    from scancell.planning.value import smoothstep

    w = smoothstep(np.minimum(np.maximum(np.asarray(t, dtype=float) / retract_time, 0.0), 1.0))
    return float(w) if np.ndim(w) == 0 else w


def way_back(u: float) -> tuple:
    """Where the resume of a pause that ``leaves_envelope`` stands at fraction ``u``
    of the resume time: (``"across"``, w) in the first half, the arm w of the way in
    joint space from its held q onto the next location's way out (outside the
    envelope); (``"in"``, w) in the second half, the probe at fraction w of that way
    out (1 -> 0: in along it onto the location)."""
    from scancell.planning.value import smoothstep

    if u < 0.5:
        return "across", float(smoothstep(2 * u))
    return "in", 1.0 - float(smoothstep(2 * u - 1))


def retract_pose(X_TP, envelope, w: float, layout=DEFAULT_LAYOUT) -> np.ndarray:
    """The probe pose (4, 4, in T) at fraction w of the way out of location X_TP
    (``retract_waypoints``, walked at even arc length)."""
    P = retract_waypoints(X_TP, envelope, layout)
    X = np.array(X_TP, dtype=float)
    if len(P) > 1:
        f = _polyline_points(P, [min(max(w, 0.0), 1.0)])[0]
        X[:3, 3] = f + layout.probe_standoff * X[:3, 2]
    return X

"""The scan cell's numbers: arm DH table, joint limits, cell layout.  Written once.

Pure Python + numpy (no Drake): the kinematics (``scancell.planning.kinematics``),
the URDF generator (``scancell.models.generate``) and the loader all read these, so
a DH number, a frame offset or a limit means one thing everywhere.  Angles are
radians, lengths metres.  The arm's numbers are those of an Adept Viper s650 class
arm (public ViSP / robot-description numbers), stated in docs/arm.md; the layout
defaults are in docs/cell.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scancell import units

# -- Arm: standard DH, A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i) ---------------------
# theta_i = q_i + DH_THETA_OFFSET[i]; q are the controller's joint angles, which are
# also the URDF joint positions (same zero pose, same signs).
DH_A = np.array([0.075, 0.270, 0.090, 0.0, 0.0, 0.0])
DH_D = np.array([0.335, 0.0, 0.0, 0.295, 0.0, 0.0])
DH_ALPHA = np.array([-np.pi / 2, 0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, 0.0])
DH_THETA_OFFSET = np.array([0.0, 0.0, -np.pi, 0.0, 0.0, -np.pi])
D6_FLANGE = 0.080  # wrist centre -> flange along joint 6's axis

# Where the URDF places joints 1 and 4 along their axes (free choices of the chain;
# docs/arm.md): J1 at 0.203 above the base, J4 0.108 along the forearm from J3.
URDF_J1_HEIGHT = 0.203
URDF_J4_OFFSET = 0.108

JOINT_NAMES = tuple(f"joint{i}" for i in range(1, 7))
TABLE_JOINT_NAME = "table_joint"
TABLE_MOTOR_NAME = "table_motor"
JOINT_LOWER = units.deg_to_rad([-170.0, -190.0, -29.0, -190.0, -120.0, -360.0])
JOINT_UPPER = units.deg_to_rad([170.0, 45.0, 256.0, 190.0, 120.0, 360.0])
JOINT_MAX_SPEED = units.deg_to_rad([328.0, 300.0, 375.0, 375.0, 375.0, 600.0])
# Peak joint torques (N m) for the URDF effort limits: Viper s650 class estimates.
JOINT_MAX_EFFORT = np.array([150.0, 150.0, 60.0, 20.0, 20.0, 10.0])
# Arm drives: gear ratio and motor-side rotor inertia per joint (harmonic-drive class
# estimates for a 650 mm arm).  Their reflected inertia (ratio^2 x rotor) dominates
# each joint's mass-matrix diagonal, as on the real arm, so the joint servos see a
# nearly constant inertia over the workspace.
JOINT_GEAR_RATIO = np.array([100.0, 100.0, 100.0, 80.0, 80.0, 50.0])
JOINT_ROTOR_INERTIA = np.array([3.0e-5, 3.0e-5, 1.5e-5, 2.0e-6, 2.0e-6, 1.5e-6])
# Rough link masses (kg), Viper s650 is ~28 kg in all (base included).
LINK_MASS = np.array([7.0, 5.5, 3.0, 1.5, 0.7, 0.2])

# Derived facts (docs/arm.md, "Checks")
REACH = DH_A[0] + DH_A[1] + np.hypot(DH_A[2], DH_D[3])  # J1 axis -> wrist centre, 0.6534 m
ELBOW_SINGULAR_Q3 = np.pi / 2 + np.arctan2(DH_A[2], DH_D[3])  # stretched elbow


# -- Rotary table -------------------------------------------------------------------
# Its physical numbers, once: the URDF (models/generate.py) and the firmware's motor
# model (hardware/table_params.py) both read them.  The drive is a 12 V DC motor
# through a 4-stage spur-gear chain of 1:480 (a ~8100 rpm motor: ~100 deg/s at the
# table); the disc is aluminium.
TABLE_GEAR_RATIO = 480.0  # motor turns per table turn
TABLE_MOTOR_ROTOR_INERTIA = 5.8e-7  # kg m^2, the motor's rotor
TABLE_GEAR_INERTIA = 6.2e-7  # kg m^2 on the motor shaft: pinion + intermediate gears
TABLE_ROTOR_INERTIA = TABLE_MOTOR_ROTOR_INERTIA + TABLE_GEAR_INERTIA  # motor side: URDF drake:rotor_inertia
TABLE_DISC_THICKNESS = 0.03  # m
TABLE_DISC_MASS = 2.0  # kg
TABLE_DISC_RADIUS = 0.15  # m (the default layout's table_radius)


def table_disc_inertia(radius: float = TABLE_DISC_RADIUS) -> tuple[float, float]:
    """(I_xx = I_yy, I_zz) of the table disc (kg m^2) about its centre; I_zz is about
    the turning axis: a solid cylinder of TABLE_DISC_MASS and TABLE_DISC_THICKNESS."""
    m, th = TABLE_DISC_MASS, TABLE_DISC_THICKNESS
    return m * (3 * radius * radius + th * th) / 12, 0.5 * m * radius * radius


@dataclass(frozen=True)
class CellLayout:
    """Where things stand in the cell (world W = arm base frame, z up).

    Defaults in docs/cell.md; scenario files may change them.

    - ``table_xy``: the table axis (vertical) position in W.
    - ``table_top_z``: height of the table top (the ``table_top`` frame T) in W.
    - ``table_radius``: the disc radius.
    - ``probe_standoff``: the probe measuring point P along the flange z axis
      (the middle of the 100-200 mm range).
    - ``probe_box``: the probe body (x, y, z size) for collision, its base on the flange.
    - ``part_xy``, ``part_yaw``: the part setup, how the workpiece sits on the table:
      its frame O (bottom centre, z up) at ``part_xy`` in the table_top frame T,
      turned by ``part_yaw`` about the table axis (``X_TO``; default: centred, 0).
      Scan paths are made in O and placed in T with ``ScanPath.placed``.
    """

    table_xy: tuple = (0.45, 0.0)
    table_top_z: float = 0.10
    table_radius: float = TABLE_DISC_RADIUS
    probe_standoff: float = 0.150
    probe_box: tuple = (0.06, 0.05, 0.09)
    part_xy: tuple = (0.0, 0.0)
    part_yaw: float = 0.0

    def __post_init__(self):
        if len(self.table_xy) != 2 or not np.all(np.isfinite(self.table_xy)):
            raise ValueError(f"table_xy must be two finite numbers, got {self.table_xy!r}")
        for name in ("table_top_z", "table_radius", "probe_standoff"):
            v = getattr(self, name)
            if not np.isfinite(v) or (name != "table_top_z" and v <= 0):
                raise ValueError(f"cell layout {name} must be finite{' and > 0' if name != 'table_top_z' else ''}, got {v!r}")
        if self.table_top_z <= TABLE_DISC_THICKNESS:
            raise ValueError(f"table_top_z must exceed the disc thickness {TABLE_DISC_THICKNESS} m")
        if self.probe_box[2] >= self.probe_standoff:
            raise ValueError("the probe body must end before the measuring point (probe_box z < probe_standoff)")
        if len(self.part_xy) != 2 or not np.all(np.isfinite(self.part_xy)) or not np.isfinite(self.part_yaw):
            raise ValueError(f"part setup must be finite: part_xy {self.part_xy!r}, part_yaw {self.part_yaw!r}")
        if np.hypot(*self.part_xy) > self.table_radius:
            raise ValueError(f"part_xy {tuple(float(v) for v in self.part_xy)} m puts the part centre off the table "
                             f"(offset {np.hypot(*self.part_xy):.4g} m > table_radius {self.table_radius:g} m)")

    def without_part_setup(self) -> "CellLayout":
        """The same cell with the part centred at yaw 0 (the cell URDF does not depend
        on the part setup; the weld of the workpiece does)."""
        from dataclasses import replace

        return replace(self, part_xy=(0.0, 0.0), part_yaw=0.0)


DEFAULT_LAYOUT = CellLayout()


# -- Workpieces (placed on table_top, their frame origin at the table top centre) -----
@dataclass(frozen=True)
class Workpiece:
    """A workpiece class and size.  ``kind`` in {cylinder, sphere, mold, box, stepped}."""

    name: str
    kind: str
    # cylinder: (radius, height); sphere: (radius, stem radius, stem length);
    # mold: (x, y, z, wall, floor); box: (x, y, z); stepped: (x, y, z of the low
    # half (x < 0), z of the high half (x > 0))
    size: tuple

    @property
    def height(self) -> float:
        if self.kind == "sphere":
            return self.sphere_centre_z + self.size[0]
        if self.kind == "stepped":
            return float(self.size[3])
        return float(self.size[1] if self.kind == "cylinder" else self.size[2])

    @property
    def sphere_centre_z(self) -> float:
        """A sphere's centre height above the table top: the stem (from the table top,
        ``stem length`` long) meets the sphere where its radius cuts it."""
        if self.kind != "sphere":
            raise ValueError(f"workpiece {self.name!r} is a {self.kind}, not a sphere")
        r, r_stem, stem = self.size
        return float(stem + np.sqrt(r * r - r_stem * r_stem))


WORKPIECES = {
    "cylinder": Workpiece("cylinder", "cylinder", (0.06, 0.15)),
    # A 140 mm sphere on a stem, as a reference sphere is mounted (docs/cell.md): a
    # 25 mm stem, 130 mm long from the table top to the sphere, so the probe can look
    # up at the sphere's underside down to the stem with its flange still ~40 mm
    # above the table disc.  Its centre is 199 mm above the table top.
    "sphere": Workpiece("sphere", "sphere", (0.07, 0.0125, 0.13)),
    # A block with an open rectangular cavity: outer 0.16 x 0.12 x 0.08, walls 0.015,
    # floor 0.02 thick (cavity 0.13 x 0.09, 0.06 deep).
    "mold": Workpiece("mold", "mold", (0.16, 0.12, 0.08, 0.015, 0.02)),
    "block": Workpiece("block", "box", (0.12, 0.12, 0.06)),
    # A two-step block, 0.2 x 0.08 m: the half at x < 0 is 0.04 m tall, the half at
    # x > 0 0.08 m (one riser across the middle): a part with no symmetry about the
    # table axis and long walls (0.1 m either side of it).
    "stepped": Workpiece("stepped", "stepped", (0.20, 0.08, 0.04, 0.08)),
}


def workpiece(name: str) -> Workpiece:
    try:
        return WORKPIECES[name]
    except KeyError:
        raise ValueError(f"unknown workpiece {name!r}; choose one of {sorted(WORKPIECES)}") from None

"""Writes the cell's URDF files from the numbers in ``scancell.models.cell``.

The committed ``scan_cell.urdf`` and ``workpieces/*.urdf`` are this module's output
for the default layout (a test checks they are in sync); a non-default
``CellLayout`` (from a scenario) gets its URDF text from ``cell_urdf(layout)``.

    python -m scancell.models.generate      # rewrite the committed files

Geometry is primitives shaped and sized like a Viper s650 class arm.  A workpiece's
*visual* is a generated OBJ mesh (``workpieces/<name>_visual.obj``, from
``workpiece_visual_mesh``) so that the surface the simulated probe renders is known
exactly (scan accuracy is measured against it); its collision geometry stays
primitive.
Joint origins follow the URDF chain of docs/arm.md, derived from the DH numbers so that
URDF joint positions are the controller's joint angles q.

The file is plain URDF that ROS tools read (urdfdom / robot_state_publisher / TF,
yourdfpy): one tree rooted at ``world``; the named frames ``base`` (ROS-I, = W),
``flange``, ``tool0`` (ROS-I, = flange), ``probe`` (the measuring point) and
``table_top`` (the workpiece frame) are massless links on fixed joints, so Drake sees
them as body frames of the same names.  Drake-only additions (rotor inertia, gear
ratio, collision filter groups, the illustration-only table mark) are ``drake:``
elements that other readers ignore.  ``tests/test_models.py`` checks that a non-Drake
parser finds the same frames at the same poses as Drake.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from scancell.models import cell as C

MODELS_DIR = Path(__file__).resolve().parent

_GREY = "0.85 0.85 0.88 1"
_DARK = "0.25 0.25 0.28 1"
_ORANGE = "0.95 0.55 0.1 1"
_BLUE = "0.3 0.45 0.8 1"
_WP = "0.75 0.7 0.55 1"
# URDF requires every <material> to be named (urdfdom rejects a nameless one).
_MATERIAL = {_GREY: "scancell_grey", _DARK: "scancell_dark", _ORANGE: "scancell_orange", _BLUE: "scancell_blue",
             _WP: "scancell_workpiece"}


def _material(rgba) -> str:
    return f'<material name="{_MATERIAL[rgba]}"><color rgba="{rgba}"/></material>'


def _f(x) -> str:
    return " ".join(f"{v:.9g}" for v in np.atleast_1d(x))


def _box_inertia(m, size):
    x, y, z = size
    return m / 12.0 * np.array([y * y + z * z, x * x + z * z, x * x + y * y])


def _inertial(mass, com, size):
    ixx, iyy, izz = _box_inertia(mass, size)
    return (
        f'    <inertial><origin xyz="{_f(com)}"/><mass value="{mass:.6g}"/>'
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>\n'
    )


def _shape(kind, dims) -> str:
    if kind == "box":
        return f'<box size="{_f(dims)}"/>'
    if kind == "cylinder":
        return f'<cylinder radius="{dims[0]:.9g}" length="{dims[1]:.9g}"/>'
    if kind == "sphere":
        return f'<sphere radius="{dims[0]:.9g}"/>'
    raise ValueError(kind)


def _geom(name, kind, dims, xyz=(0, 0, 0), rpy=(0, 0, 0), rgba=_GREY, collision=True, visual=True,
          probe_sees=True) -> str:
    origin = f'<origin xyz="{_f(xyz)}" rpy="{_f(rpy)}"/>'
    s = _shape(kind, dims)
    # probe_sees=False: a marking for people (Meshcat), not a surface the laser probe
    # measures -- accepted by no render engine, so only the illustration shows it.
    hide = "" if probe_sees else '<drake:accepting_renderer name="illustration_only"/>'
    out = ""
    if visual:
        out += (f'    <visual name="{name}">{origin}<geometry>{s}</geometry>{_material(rgba)}'
                f'{hide}</visual>\n')
    if collision:
        out += f'    <collision name="{name}">{origin}<geometry>{s}</geometry></collision>\n'
    return out


_ALONG_Y = (np.pi / 2, 0, 0)  # a cylinder's axis (z) turned onto y
_ALONG_X = (0, np.pi / 2, 0)


def _arm_links() -> dict:
    """Per link: (mass, com, inertia box, geometry xml)."""
    a1, a2, a3 = C.DH_A[:3]
    d1, d4 = C.DH_D[0], C.DH_D[3]
    h1 = d1 - C.URDF_J1_HEIGHT  # J1 -> J2 height
    f4 = d4 - C.URDF_J4_OFFSET  # J4 -> J5 along the forearm
    links = {}
    links["base_link"] = (
        8.0, (0, 0, C.URDF_J1_HEIGHT / 2), (0.2, 0.2, C.URDF_J1_HEIGHT),
        _geom("base", "cylinder", (0.09, C.URDF_J1_HEIGHT), (0, 0, C.URDF_J1_HEIGHT / 2), rgba=_DARK),
    )
    links["link1"] = (
        C.LINK_MASS[0], (0.03, 0, h1 / 2), (0.2, 0.16, h1 + 0.05),
        _geom("column", "cylinder", (0.08, h1), (0, 0, h1 / 2))
        + _geom("shoulder", "cylinder", (0.075, 0.17), (a1, 0, h1), _ALONG_Y),
    )
    links["link2"] = (
        C.LINK_MASS[1], (a2 / 2, 0, 0), (a2, 0.08, 0.1),
        _geom("upper_arm", "box", (a2, 0.07, 0.09), (a2 / 2, 0, 0))
        + _geom("elbow", "cylinder", (0.06, 0.13), (a2, 0, 0), _ALONG_Y),
    )
    links["link3"] = (
        C.LINK_MASS[2], (-a3 / 2, 0, C.URDF_J4_OFFSET / 2), (0.12, 0.1, 0.15),
        _geom("elbow_housing", "box", (0.08, 0.09, 0.08), (-a3 / 2 - 0.01, 0, 0.02))
        + _geom("forearm_base", "cylinder", (0.05, 0.07), (-a3, 0, C.URDF_J4_OFFSET - 0.035)),
    )
    links["link4"] = (
        C.LINK_MASS[3], (0, 0, f4 / 2), (0.08, 0.08, f4),
        _geom("forearm", "cylinder", (0.042, f4 - 0.045), (0, 0, (f4 - 0.045) / 2)),
    )
    links["link5"] = (
        C.LINK_MASS[4], (0, 0, 0.02), (0.07, 0.09, 0.07),
        _geom("wrist", "cylinder", (0.038, 0.09), (0, 0, 0), _ALONG_Y)
        + _geom("wrist_tube", "cylinder", (0.032, C.D6_FLANGE - 0.012), (0, 0, (C.D6_FLANGE - 0.012) / 2)),
    )
    links["link6"] = (
        C.LINK_MASS[5], (0, 0, -0.005), (0.06, 0.06, 0.01),
        _geom("flange", "cylinder", (0.032, 0.01), (0, 0, -0.005), rgba=_DARK),
    )
    return links


def _joint_origins() -> list:
    a1, a2, a3 = C.DH_A[:3]
    d1, d4 = C.DH_D[0], C.DH_D[3]
    return [
        ((0, 0, C.URDF_J1_HEIGHT), (0, 0, 1)),
        ((a1, 0, d1 - C.URDF_J1_HEIGHT), (0, 1, 0)),
        ((a2, 0, 0), (0, 1, 0)),
        ((-a3, 0, C.URDF_J4_OFFSET), (0, 0, 1)),
        ((0, 0, d4 - C.URDF_J4_OFFSET), (0, 1, 0)),
        ((0, 0, C.D6_FLANGE), (0, 0, 1)),
    ]


def _transmission(joint, actuator, extra="") -> str:
    return (
        f'  <transmission name="{joint}_transmission">\n'
        "    <type>transmission_interface/SimpleTransmission</type>\n"
        f'    <joint name="{joint}"><hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface></joint>\n'
        f'    <actuator name="{actuator}">{extra}<mechanicalReduction>1</mechanicalReduction></actuator>\n'
        "  </transmission>\n"
    )


def _frame_link(name, parent, xyz=(0, 0, 0)) -> str:
    """A named frame as a massless link on a fixed joint ``<parent>-<name>``: visible to
    every URDF reader (urdfdom, TF, yourdfpy), and a body frame of that name in Drake."""
    return (f'  <link name="{name}"/>\n'
            f'  <joint name="{parent}-{name}" type="fixed"><parent link="{parent}"/><child link="{name}"/>'
            f'<origin xyz="{_f(xyz)}" rpy="0 0 0"/></joint>\n')


def cell_urdf(layout: C.CellLayout = C.DEFAULT_LAYOUT) -> str:
    """The whole cell (arm + probe + rotary table) as URDF text."""
    out = ['<?xml version="1.0"?>\n<!-- Generated by scancell.models.generate from scancell/models/cell.py: do not edit. -->\n',
           '<robot name="scan_cell" xmlns:drake="http://drake.mit.edu">\n',
           # Declared so that ROS tools (urdfdom, TF) see one tree rooted at world;
           # Drake maps a link named world onto its world body.
           '  <link name="world"/>\n']
    links = _arm_links()
    names = ["base_link", "link1", "link2", "link3", "link4", "link5", "link6"]
    for name in names:
        mass, com, box, geom = links[name]
        out.append(f'  <link name="{name}">\n' + _inertial(mass, com, box) + geom + "  </link>\n")
    out.append('  <joint name="base_weld" type="fixed"><parent link="world"/><child link="base_link"/></joint>\n')
    # ROS-Industrial frames: ``base`` = the controller's base frame (= W here).
    out.append(_frame_link("base", "base_link"))
    for i, (xyz, axis) in enumerate(_joint_origins()):
        out.append(
            f'  <joint name="{C.JOINT_NAMES[i]}" type="revolute"><parent link="{names[i]}"/><child link="{names[i + 1]}"/>'
            f'<origin xyz="{_f(xyz)}"/><axis xyz="{_f(axis)}"/>'
            f'<limit lower="{C.JOINT_LOWER[i]:.17g}" upper="{C.JOINT_UPPER[i]:.17g}" effort="{C.JOINT_MAX_EFFORT[i]:.6g}" velocity="{C.JOINT_MAX_SPEED[i]:.17g}"/></joint>\n'
        )
    # The flange F (the DH flange: z out of the mounting face) and ROS-I ``tool0``, the
    # controller's tool frame with no tool set (the same pose as F).
    out.append(_frame_link("flange", "link6"))
    out.append(_frame_link("tool0", "flange"))

    # Probe: a box on the flange; its measuring point P at the stand-off along z_F.
    bx, by, bz = layout.probe_box
    out.append(
        '  <link name="probe_body">\n' + _inertial(0.4, (0, 0, bz / 2), layout.probe_box)
        + _geom("probe_housing", "box", layout.probe_box, (0, 0, bz / 2), rgba=_ORANGE)
        + _geom("probe_window", "box", (bx * 0.6, by * 0.6, 0.004), (0, 0, bz + 0.002), rgba=_BLUE, collision=False)
        + "  </link>\n"
    )
    out.append('  <joint name="probe_mount" type="fixed"><parent link="flange"/><child link="probe_body"/></joint>\n')
    out.append(_frame_link("probe", "probe_body", (0, 0, layout.probe_standoff)))

    # Rotary table: a fixed housing and a disc turning on a vertical axis.  The disc's
    # link frame is the table_top frame T (centre of the top surface).
    tx, ty = layout.table_xy
    zt, th, r = layout.table_top_z, C.TABLE_DISC_THICKNESS, layout.table_radius
    hz = zt - th
    out.append(
        '  <link name="table_base">\n' + _inertial(10.0, (0, 0, hz / 2), (2 * r, 2 * r, hz))
        + _geom("table_housing", "cylinder", (r * 1.05, hz), (0, 0, hz / 2), rgba=_DARK) + "  </link>\n"
    )
    out.append(f'  <joint name="table_weld" type="fixed"><parent link="world"/><child link="table_base"/><origin xyz="{_f((tx, ty, 0))}"/></joint>\n')
    ixx, izz = C.table_disc_inertia(r)
    out.append(
        '  <link name="table_disc">\n'
        f'    <inertial><origin xyz="0 0 {-th / 2:.9g}"/><mass value="{C.TABLE_DISC_MASS:.6g}"/>'
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{ixx:.6g}" iyz="0" izz="{izz:.6g}"/></inertial>\n'
        + _geom("table_disc", "cylinder", (r, th), (0, 0, -th / 2), rgba=_GREY)
        + _geom("table_mark", "box", (r * 0.9, 0.01, 0.002), (r * 0.45, 0, 0.001), rgba=_ORANGE, collision=False,
                probe_sees=False)
        + "  </link>\n"
    )
    out.append(
        f'  <joint name="table_joint" type="continuous"><parent link="table_base"/><child link="table_disc"/>'
        f'<origin xyz="0 0 {hz + th:.9g}"/><axis xyz="0 0 1"/><limit effort="30" velocity="1.0"/></joint>\n'
    )
    out.append(_frame_link("table_top", "table_disc"))

    for i, j in enumerate(C.JOINT_NAMES):
        out.append(_transmission(j, f"{j}_motor", f'<drake:gear_ratio value="{C.JOINT_GEAR_RATIO[i]:.9g}"/>'
                                 f'<drake:rotor_inertia value="{C.JOINT_ROTOR_INERTIA[i]:.9g}"/>'))
    out.append(_transmission(
        "table_joint", "table_motor",
        f'<drake:gear_ratio value="{C.TABLE_GEAR_RATIO:.9g}"/><drake:rotor_inertia value="{C.TABLE_ROTOR_INERTIA:.9g}"/>',
    ))
    # The wrist's small bodies touch at their joints by design; real arm-to-cell and
    # arm-to-itself contacts (upper arm vs forearm, probe vs base ...) stay checked.
    out.append(
        '  <drake:collision_filter_group name="wrist">\n'
        + "".join(f'    <drake:member link="{n}"/>\n' for n in ("link4", "link5", "link6", "probe_body"))
        + '    <drake:ignored_collision_filter_group name="wrist"/>\n  </drake:collision_filter_group>\n'
    )
    out.append("</robot>\n")
    return "".join(out)


# -- workpiece visual meshes ----------------------------------------------------------
# Cylinder and sphere facet counts: the rendered surface deviates from the ideal one
# by at most r (1 - cos(pi / n)): 0.6 um for the 60 mm cylinder at 720 facets, ~17 um
# for the 70 mm sphere at 144 x 72 (its stem: 3 um).
CYLINDER_FACETS = 720
SPHERE_FACETS = (144, 72)  # (around, pole to pole)


def _quad(a, b, c, d):
    """Two triangles of the planar quad a b c d (counter-clockwise seen from outside)."""
    return [(a, b, c), (a, c, d)]


def _box_quads(lo, hi):
    """The 6 faces of an axis-aligned box as (4, 3) corner arrays, outward CCW, with
    labels; the bottom face is labelled 'bottom'."""
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    P = lambda x, y, z: (x, y, z)  # noqa: E731
    return [
        ("side", [P(x1, y0, z0), P(x1, y1, z0), P(x1, y1, z1), P(x1, y0, z1)]),
        ("side", [P(x0, y1, z0), P(x0, y0, z0), P(x0, y0, z1), P(x0, y1, z1)]),
        ("side", [P(x1, y1, z0), P(x0, y1, z0), P(x0, y1, z1), P(x1, y1, z1)]),
        ("side", [P(x0, y0, z0), P(x1, y0, z0), P(x1, y0, z1), P(x0, y0, z1)]),
        ("top", [P(x0, y0, z1), P(x1, y0, z1), P(x1, y1, z1), P(x0, y1, z1)]),
        ("bottom", [P(x0, y1, z0), P(x1, y1, z0), P(x1, y0, z0), P(x0, y0, z0)]),
    ]


def _mesh_from_quads(quads):
    V, F, labels = [], [], []
    for label, corners in quads:
        k = len(V)
        V.extend(corners)
        for tri in _quad(k, k + 1, k + 2, k + 3):
            F.append(tri)
            labels.append(label)
    return np.array(V, dtype=float), np.array(F, dtype=np.int64), np.array(labels)


def _sphere_on_stem_mesh(wp: C.Workpiece):
    """The sphere and its stem as one closed surface: the sphere's rings (polar angle
    from the top pole, about SPHERE_FACETS[1] rings over the half turn) down to the
    ring where the stem meets it (radius = the stem's), the stem's side from that ring
    to the table top, the stem's foot.  Labels: 'side' (the sphere), 'stem', 'bottom'."""
    r, r_stem, stem = wp.size
    c = wp.sphere_centre_z
    n_az, n_el = SPHERE_FACETS
    el_max = np.pi - np.arcsin(r_stem / r)  # the junction ring
    k = int(np.ceil(el_max / (np.pi / n_el)))
    el = el_max * np.arange(1, k + 1) / k
    az = 2 * np.pi * np.arange(n_az) / n_az
    E, A = np.meshgrid(el, az, indexing="ij")
    rings = np.stack([r * np.sin(E) * np.cos(A), r * np.sin(E) * np.sin(A), c + r * np.cos(E)], axis=-1).reshape(-1, 3)
    junction = rings[-n_az:]
    foot = junction * [1.0, 1.0, 0.0]  # the stem's ring on the table top (z = 0)
    V = np.vstack([rings, foot, [[0.0, 0.0, c + r], [0.0, 0.0, 0.0]]])
    pole, centre = len(V) - 2, len(V) - 1
    f0 = len(rings)  # first foot vertex
    a = np.arange(n_az)
    b = (a + 1) % n_az
    idx = lambda e, j: e * n_az + j  # noqa: E731
    F = [np.column_stack([np.full(n_az, pole), idx(0, a), idx(0, b)])]
    for e in range(k - 1):
        F += [np.column_stack([idx(e, a), idx(e + 1, a), idx(e + 1, b)]),
              np.column_stack([idx(e, a), idx(e + 1, b), idx(e, b)])]
    n_sphere = sum(len(f) for f in F)
    j0 = idx(k - 1, 0)
    stem_faces = [np.column_stack([j0 + a, f0 + a, f0 + b]), np.column_stack([j0 + a, f0 + b, j0 + b])]
    foot_faces = [np.column_stack([np.full(n_az, centre), f0 + b, f0 + a])]
    F = np.concatenate(F + stem_faces + foot_faces).astype(np.int64)
    labels = np.array(["side"] * n_sphere + ["stem"] * (2 * n_az) + ["bottom"] * n_az)
    return V, F, labels


# Face labels that are not the part's exposed surface: the face standing on the table,
# and a sphere's stem (the holder, not the measured part: its coverage is not counted).
UNEXPOSED_LABELS = ("bottom", "stem")


def workpiece_visual_mesh(wp: C.Workpiece):
    """The workpiece's rendered surface in its own frame (bottom centre, z up):
    (vertices (n, 3) m, triangles (m, 3) int, labels (m,) str).  Triangles wind
    counter-clockwise seen from outside.  Labels name the face kind; 'bottom' faces
    stand on the table (never visible).  The mold is its true boundary (outer walls,
    top rim, inner walls, cavity floor), not a union of boxes."""
    if wp.kind == "cylinder":
        r, h = wp.size
        n = CYLINDER_FACETS
        phi = 2 * np.pi * np.arange(n) / n
        ring = np.column_stack([r * np.cos(phi), r * np.sin(phi)])
        V = np.vstack([np.column_stack([ring, np.zeros(n)]), np.column_stack([ring, np.full(n, h)]),
                       [[0.0, 0.0, 0.0], [0.0, 0.0, h]]])
        i = np.arange(n)
        j = (i + 1) % n
        side = np.concatenate([np.column_stack([i, j, n + j]), np.column_stack([i, n + j, n + i])])
        top = np.column_stack([n + i, n + j, np.full(n, 2 * n + 1)])
        bottom = np.column_stack([j, i, np.full(n, 2 * n)])
        F = np.concatenate([side, top, bottom])
        labels = np.array(["side"] * (2 * n) + ["top"] * n + ["bottom"] * n)
        return V, F, labels
    if wp.kind == "sphere":
        return _sphere_on_stem_mesh(wp)
    if wp.kind == "box":
        x, y, z = wp.size
        return _mesh_from_quads(_box_quads((-x / 2, -y / 2, 0.0), (x / 2, y / 2, z)))
    if wp.kind == "stepped":
        x, y, zl, zh = wp.size
        X, Y = x / 2, y / 2
        # The true boundary, every face split where another face's corner meets its
        # edge (no T-junctions): low half x < 0 (zl tall), high half x > 0 (zh).
        quads = [
            ("bottom", [(-X, Y, 0.0), (0.0, Y, 0.0), (0.0, -Y, 0.0), (-X, -Y, 0.0)]),
            ("bottom", [(0.0, Y, 0.0), (X, Y, 0.0), (X, -Y, 0.0), (0.0, -Y, 0.0)]),
            ("top", [(-X, -Y, zl), (0.0, -Y, zl), (0.0, Y, zl), (-X, Y, zl)]),
            ("top", [(0.0, -Y, zh), (X, -Y, zh), (X, Y, zh), (0.0, Y, zh)]),
            ("side", [(0.0, Y, zl), (0.0, -Y, zl), (0.0, -Y, zh), (0.0, Y, zh)]),  # the riser, facing -x
            ("side", [(-X, Y, 0.0), (-X, -Y, 0.0), (-X, -Y, zl), (-X, Y, zl)]),  # the low end, -x
            ("side", [(X, -Y, 0.0), (X, Y, 0.0), (X, Y, zl), (X, -Y, zl)]),  # the high end, +x
            ("side", [(X, -Y, zl), (X, Y, zl), (X, Y, zh), (X, -Y, zh)]),
        ]
        for sy in (1.0, -1.0):  # the long walls, facing +y and -y
            for x0, x1, z0, z1 in ((-X, 0.0, 0.0, zl), (0.0, X, 0.0, zl), (0.0, X, zl, zh)):
                a, b = (x1, x0) if sy > 0 else (x0, x1)
                quads.append(("side", [(a, sy * Y, z0), (b, sy * Y, z0), (b, sy * Y, z1), (a, sy * Y, z1)]))
        return _mesh_from_quads(quads)
    if wp.kind == "mold":
        x, y, z, w, fl = wp.size
        X, Y, ix, iy = x / 2, y / 2, x / 2 - w, y / 2 - w
        outer = [q for q in _box_quads((-X, -Y, 0.0), (X, Y, z)) if q[0] != "top"]
        # Top rim: the ring between the outer and the inner rectangle, as 4 strips.
        rim = [
            ("top", [(ix, -Y, z), (X, -Y, z), (X, Y, z), (ix, Y, z)]),
            ("top", [(-X, -Y, z), (-ix, -Y, z), (-ix, Y, z), (-X, Y, z)]),
            ("top", [(-ix, iy, z), (ix, iy, z), (ix, Y, z), (-ix, Y, z)]),
            ("top", [(-ix, -Y, z), (ix, -Y, z), (ix, -iy, z), (-ix, -iy, z)]),
        ]
        # The cavity: inner walls face inward, its floor faces up.
        cavity = [
            ("inner_wall", [(ix, iy, fl), (ix, -iy, fl), (ix, -iy, z), (ix, iy, z)]),
            ("inner_wall", [(-ix, -iy, fl), (-ix, iy, fl), (-ix, iy, z), (-ix, -iy, z)]),
            ("inner_wall", [(-ix, iy, fl), (ix, iy, fl), (ix, iy, z), (-ix, iy, z)]),
            ("inner_wall", [(ix, -iy, fl), (-ix, -iy, fl), (-ix, -iy, z), (ix, -iy, z)]),
            ("floor", [(-ix, -iy, fl), (ix, -iy, fl), (ix, iy, fl), (-ix, iy, fl)]),
        ]
        return _mesh_from_quads(outer + rim + cavity)
    raise ValueError(f"unknown workpiece kind {wp.kind!r}")


def mesh_obj(V, F, name: str) -> str:
    """Wavefront OBJ text (vertices in metres, 1-based faces, one flat normal per
    face: Drake's renderer requires normals)."""
    T = V[F]
    N = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    out = [f"# Generated by scancell.models.generate from scancell/models/cell.py: do not edit.\no {name}\n"]
    out.extend(f"v {_f(v)}\n" for v in V)
    out.extend(f"vn {_f(np.round(n, 7) + 0.0)}\n" for n in N)
    out.extend(f"f {a + 1}//{k + 1} {b + 1}//{k + 1} {c + 1}//{k + 1}\n" for k, (a, b, c) in enumerate(F))
    return "".join(out)


def visual_mesh_file(wp: C.Workpiece) -> str:
    return f"{wp.name}_visual.obj"


def workpiece_urdf(wp: C.Workpiece) -> str:
    """A workpiece as URDF; its link frame is its bottom centre (welded on table_top).
    Visual: the generated OBJ (workpiece_visual_mesh); collision: primitives."""
    geoms = (
        f'    <visual name="surface"><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="{visual_mesh_file(wp)}"/></geometry>'
        f'{_material(_WP)}</visual>\n'
    )
    if wp.kind == "cylinder":
        r, h = wp.size
        geoms += _geom("body", "cylinder", (r, h), (0, 0, h / 2), visual=False)
        com, box = (0, 0, h / 2), (2 * r, 2 * r, h)
    elif wp.kind == "sphere":
        r, r_stem, stem = wp.size
        c = wp.sphere_centre_z
        geoms += _geom("body", "sphere", (r,), (0, 0, c), visual=False)
        geoms += _geom("stem", "cylinder", (r_stem, stem), (0, 0, stem / 2), visual=False)
        com, box = (0, 0, c), (2 * r,) * 3
    elif wp.kind == "box":
        x, y, z = wp.size
        geoms += _geom("body", "box", (x, y, z), (0, 0, z / 2), visual=False)
        com, box = (0, 0, z / 2), (x, y, z)
    elif wp.kind == "stepped":
        x, y, zl, zh = wp.size
        geoms += _geom("low", "box", (x, y, zl), (0, 0, zl / 2), visual=False)
        geoms += _geom("high", "box", (x / 2, y, zh - zl), (x / 4, 0, (zl + zh) / 2), visual=False)
        com, box = (x / 8, 0, zh / 3), (x, y, zh)
    elif wp.kind == "mold":
        x, y, z, w, fl = wp.size
        geoms += _geom("floor", "box", (x, y, fl), (0, 0, fl / 2), visual=False)
        hw = z - fl
        for name, dims, xyz in (
            ("wall_px", (w, y, hw), (x / 2 - w / 2, 0, fl + hw / 2)),
            ("wall_nx", (w, y, hw), (-x / 2 + w / 2, 0, fl + hw / 2)),
            ("wall_py", (x - 2 * w, w, hw), (0, y / 2 - w / 2, fl + hw / 2)),
            ("wall_ny", (x - 2 * w, w, hw), (0, -y / 2 + w / 2, fl + hw / 2)),
        ):
            geoms += _geom(name, "box", dims, xyz, visual=False)
        com, box = (0, 0, z / 2), (x, y, z)
    else:
        raise ValueError(f"unknown workpiece kind {wp.kind!r}")
    return (
        '<?xml version="1.0"?>\n<!-- Generated by scancell.models.generate from scancell/models/cell.py: do not edit. -->\n'
        f'<robot name="workpiece_{wp.name}">\n  <link name="workpiece">\n' + _inertial(0.5, com, box) + geoms
        + "  </link>\n</robot>\n"
    )


def generated_files() -> dict:
    """{path: text} of every generated model file for the default layout."""
    files = {MODELS_DIR / "scan_cell.urdf": cell_urdf()}
    for wp in C.WORKPIECES.values():
        files[MODELS_DIR / "workpieces" / f"{wp.name}.urdf"] = workpiece_urdf(wp)
        V, F, _ = workpiece_visual_mesh(wp)
        files[MODELS_DIR / "workpieces" / visual_mesh_file(wp)] = mesh_obj(V, F, f"workpiece_{wp.name}")
    return files


def main() -> None:
    for path, text in generated_files().items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()

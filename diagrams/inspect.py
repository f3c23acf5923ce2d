"""``scancell inspect``: the configuration map made touchable, in Meshcat.

For a scenario's scan, ``MapInspector`` shows the cell (the scenario's layout and
workpiece, illustration geometry) and, behind it, the configuration map f_R(table
angle, location) as a grey panel (black = forbidden) with the Ray Shooting plan on it.
Choosing a cell -- sliders "table angle (deg)" and "location", or ``show(theta, k)`` --

- turns the table to that angle and puts the arm at the IK of that location with the
  scan's configuration flags (without a solution the arm stays where it was, greyed
  readouts say why);
- marks the cell on the map (a red square);
- shows f_R and its factors (IK, joint range Eq. 1-2, wrist, clearance) and the
  smallest signed distance as read-only sliders in the Meshcat controls;
- draws the closest pairs of collision geometries (up to MAX_PAIRS within
  SHOW_DISTANCE) as lines between their closest points (red: in contact, orange:
  within the clearance margin, where they lower f_R; green: near but clear), named in
  the printed report.

The values are computed by the same functions as the map (``planning/value.py``) on
a plant of the same cell, so the readout of a cell equals the map's value there
(the test checks it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Role, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from scancell import units
from scancell.models import cell as C
from scancell.models.loader import add_scan_cell
from scancell.planning import kinematics as K
from scancell.planning import value as V

PREFIX = "/inspect"
# The map panel behind and above the cell (world frame): locations along x (location 0
# on the left as the camera sees it, i.e. at +x), table angles 0..360 deg up along z.
PANEL_X = (0.75, -0.25)
PANEL_Y = -0.5
PANEL_Z = (0.45, 0.95)
PANEL_MAX_CELLS = (180, 240)  # (angles, locations) drawn; finer maps are subsampled
# Pairs drawn: the closest ones within this distance (beyond the clearance margin too,
# in green, so one sees what is near even where nothing limits f_R).
SHOW_DISTANCE = 0.10
MAX_PAIRS = 6
READOUTS = ("f_R", "IK (1 = solution)", "joint range", "wrist", "clearance", "min distance (mm)")
ANGLE_SLIDER, LOCATION_SLIDER, QUIT = "table angle (deg)", "location", "Quit"


@dataclass(frozen=True)
class CellReport:
    """What one cell of the map is made of."""

    theta: float
    k: int
    valid: bool
    q: np.ndarray
    f_R: float
    ik: float
    joint: float
    wrist: float
    clearance: float
    min_distance: float
    map_value: float
    pairs: tuple  # (body A, body B, distance m, p_W on A, p_W on B), closest first
    margin: float = 0.020  # the clearance margin (f_R's clearance factor is 1 beyond it)

    def lines(self) -> list:
        out = [f"location {self.k}, table angle {units.rad_to_deg(self.theta):.1f} deg: f_R = {self.f_R:.3f} "
               f"(map {self.map_value:.3f})"]
        if self.valid:
            out.append(f"  IK 1  x joint range {self.joint:.3f}  x wrist {self.wrist:.3f}  x clearance "
                       f"{self.clearance:.3f} (min distance {units.m_to_mm(self.min_distance):.1f} mm)")
            out.append("  q = " + " ".join(f"{v:.1f}" for v in units.rad_to_deg(self.q)) + " deg")
        else:
            out.append("  IK 0: no solution with the scan's flags here (out of reach or a joint limit); "
                       "the other factors are not evaluated")
        for a, b, d, _, _ in self.pairs:
            out.append(f"  {'CONTACT' if d <= 0 else 'close' if d < self.margin else 'near':<8} {a} - {b}: "
                       f"{units.m_to_mm(d):.1f} mm")
        return out


class MapInspector:
    """The explorer (module docstring).  ``prepared``: the scenario's PreparedScan
    (path, configuration map, start)."""

    def __init__(self, scenario, prepared, meshcat: Meshcat, plan=None):
        self.scenario, self.prepared, self.meshcat = scenario, prepared, meshcat
        self.layout = scenario.cell_layout
        self.params = V.ValueParams(flags=scenario.flags)
        self.flags = K.ConfigFlags.parse(scenario.flags)
        builder = DiagramBuilder()
        self.plant, self.scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
        add_scan_cell(self.plant, workpiece=scenario.workpiece, layout=self.layout)
        self.plant.Finalize()
        self.visualizer = MeshcatVisualizer.AddToBuilder(
            builder, self.scene_graph, meshcat, MeshcatVisualizerParams(role=Role.kIllustration, prefix="inspect_cell"))
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self._pc = self.plant.GetMyContextFromRoot(self.context)
        self._sc = self.scene_graph.GetMyContextFromRoot(self.context)
        self._arm = np.array([self.plant.GetJointByName(n).position_start() for n in C.JOINT_NAMES])
        self._table = self.plant.GetJointByName("table_joint").position_start()
        self._x = np.zeros(self.plant.num_positions())
        self._x[self._arm] = prepared.q0
        from scancell.diagrams.scan_visualizer import frame_cell

        frame_cell(meshcat, self.layout)
        # Step back and up from the cell's framing so the map above it is in view too.
        target = np.array([0.25, -0.15, 0.45])
        direction = np.array([0.12, 1.0, 0.25])
        meshcat.SetCameraPose(camera_in_world=target + 1.9 * direction / np.linalg.norm(direction),
                              target_in_world=target)
        meshcat.Delete(PREFIX)
        self._draw_map(plan)

    # -- the map panel -----------------------------------------------------------------
    def _panel_point(self, theta, k):
        cmap = self.prepared.cmap
        u = (np.asarray(k, dtype=float) + 0.5) / cmap.n_locations
        v = np.mod(np.asarray(theta, dtype=float), 2 * np.pi) / (2 * np.pi)
        x = PANEL_X[0] + u * (PANEL_X[1] - PANEL_X[0])
        z = PANEL_Z[0] + v * (PANEL_Z[1] - PANEL_Z[0])
        return np.stack(np.broadcast_arrays(x, np.full_like(x, PANEL_Y), z), axis=-1)

    def _draw_map(self, plan):
        values = self.prepared.cmap.values  # (angles, locations)
        sa = max(1, int(np.ceil(values.shape[0] / PANEL_MAX_CELLS[0])))
        sl = max(1, int(np.ceil(values.shape[1] / PANEL_MAX_CELLS[1])))
        img = values[::sa, ::sl]
        na, nl = img.shape
        xs = np.linspace(*PANEL_X, nl + 1)
        zs = np.linspace(*PANEL_Z, na + 1)
        i, j = np.meshgrid(np.arange(na), np.arange(nl), indexing="ij")
        i, j = i.ravel(), j.ravel()
        corners = [(i, j), (i, j + 1), (i + 1, j + 1), (i + 1, j)]
        V_ = np.stack([np.stack([xs[c[1]], np.full(len(i), PANEL_Y), zs[c[0]]], axis=-1) for c in corners], axis=1)
        V_ = V_.reshape(-1, 3)
        base = 4 * np.arange(len(i))
        F = np.concatenate([np.stack([base, base + 1, base + 2], axis=-1), np.stack([base, base + 2, base + 3], axis=-1)])
        grey = np.repeat(img.ravel(), 4)
        colors = np.stack([grey, grey, grey], axis=0)
        self.meshcat.SetTriangleColorMesh(f"{PREFIX}/map/cells", np.ascontiguousarray(V_.T),
                                          np.ascontiguousarray(F.T.astype(np.int32)), np.ascontiguousarray(colors))
        if plan is not None:
            pts = self._panel_point(plan.theta, np.arange(plan.n)) + [0.0, 0.002, 0.0]
            # Where the angle wraps, the curve jumps: draw it as segments within one turn.
            seg_ok = np.abs(np.diff(np.mod(plan.theta, 2 * np.pi))) < np.pi
            starts = pts[:-1][seg_ok]
            ends = pts[1:][seg_ok]
            self.meshcat.SetLineSegments(f"{PREFIX}/map/plan", np.ascontiguousarray(starts.T),
                                         np.ascontiguousarray(ends.T), 2.0, Rgba(0.1, 0.45, 0.95, 1))
        self.meshcat.SetObject(f"{PREFIX}/map/cursor", Sphere(0.008), Rgba(1.0, 0.1, 0.1, 1.0))

    # -- one cell ------------------------------------------------------------------------
    def evaluate(self, theta: float, k: int) -> CellReport:
        """f_R of (theta, location k) and its factors, with the plant set to that cell."""
        path, cmap, p = self.prepared.path, self.prepared.cmap, self.params
        if not 0 <= k < len(path):
            raise ValueError(f"location must be in 0..{len(path) - 1}, got {k}")
        q_all, valid_all = K.ik(K.flange_target(path.X_TP[k], theta, self.layout), q4_prev=float(self._x[self._arm][3]))
        q, valid = q_all[self.flags.branch], bool(valid_all[self.flags.branch])
        if valid:
            self._x[self._arm] = q
        self._x[self._table] = theta
        self.plant.SetPositions(self._pc, self._x)
        joint = float(V.joint_range_factor(q, p.joint_exponent)) if valid else 0.0
        wrist = float(V.wrist_factor(q, p.wrist_zero_deg, p.wrist_full_deg)) if valid else 0.0
        qo = self.scene_graph.get_query_output_port().Eval(self._sc)
        insp = qo.inspector()
        pairs, dmin = [], SHOW_DISTANCE
        if valid:
            for r in qo.ComputeSignedDistancePairwiseClosestPoints(SHOW_DISTANCE):
                a = self.plant.GetBodyFromFrameId(insp.GetFrameId(r.id_A)).name()
                b = self.plant.GetBodyFromFrameId(insp.GetFrameId(r.id_B)).name()
                p_WA = qo.GetPoseInWorld(r.id_A) @ r.p_ACa
                p_WB = qo.GetPoseInWorld(r.id_B) @ r.p_BCb
                pairs.append((a, b, float(r.distance), p_WA, p_WB))
                dmin = min(dmin, float(r.distance))
        pairs = sorted(pairs, key=lambda x: x[2])[:MAX_PAIRS]
        clearance = float(V.clearance_factor(dmin, p.clearance_margin)) if (valid and p.collision) else float(valid)
        f = float(valid) * joint * wrist * clearance
        map_value = float(cmap.values[int(cmap.cell_index(theta)), k])
        return CellReport(float(theta), int(k), valid, q, f, float(valid), joint, wrist, clearance, dmin, map_value,
                          tuple(pairs), p.clearance_margin)

    def show(self, theta: float, k: int) -> CellReport:
        """Evaluates the cell and draws it (arm, table, cursor, pairs, readouts)."""
        rep = self.evaluate(theta, k)
        self.diagram.ForcedPublish(self.context)
        m = self.meshcat
        m.SetTransform(f"{PREFIX}/map/cursor", RigidTransform(self._panel_point(theta, k) + [0.0, 0.004, 0.0]))
        m.Delete(f"{PREFIX}/pairs")
        for n, (a, b, d, p_WA, p_WB) in enumerate(rep.pairs):
            margin = self.params.clearance_margin
            rgba = (Rgba(1.0, 0.05, 0.05, 1.0) if d <= 0 else Rgba(1.0, 0.55, 0.0, 1.0) if d < margin
                    else Rgba(0.1, 0.75, 0.2, 1.0))
            m.SetLineSegments(f"{PREFIX}/pairs/{n}/line", p_WA.reshape(3, 1), p_WB.reshape(3, 1), 4.0, rgba)
            for end, pt in (("a", p_WA), ("b", p_WB)):
                m.SetObject(f"{PREFIX}/pairs/{n}/{end}", Sphere(0.005), rgba)
                m.SetTransform(f"{PREFIX}/pairs/{n}/{end}", RigidTransform(pt))
        return rep

    # -- the interactive loop ------------------------------------------------------------
    def add_controls(self, theta: float, k: int) -> None:
        m = self.meshcat
        m.DeleteAddedControls()
        m.AddSlider(ANGLE_SLIDER, 0.0, 360.0, units.rad_to_deg(self.prepared.cmap.d_theta),
                    float(np.mod(units.rad_to_deg(theta), 360.0)), "KeyA", "KeyD")
        m.AddSlider(LOCATION_SLIDER, 0, len(self.prepared.path) - 1, 1, k, "KeyS", "KeyW")
        for name in READOUTS:
            m.AddSlider(name, 0.0, 1.0 if "mm" not in name else units.m_to_mm(SHOW_DISTANCE), 0.001, 0.0)
        m.AddButton(QUIT, "Escape")

    def set_readouts(self, rep: CellReport) -> None:
        values = (rep.f_R, rep.ik, rep.joint, rep.wrist, rep.clearance, units.m_to_mm(rep.min_distance))
        for name, v in zip(READOUTS, values):
            self.meshcat.SetSliderValue(name, float(v))

    def poll(self, shown: CellReport | None) -> CellReport:
        """One look at the sliders: the cell they name, drawn if it is not the one
        ``shown``; the readouts set to its values (they are read-only)."""
        theta = units.deg_to_rad(self.meshcat.GetSliderValue(ANGLE_SLIDER))
        k = int(round(self.meshcat.GetSliderValue(LOCATION_SLIDER)))
        rep = shown
        if shown is None or (shown.theta, shown.k) != (theta, k):
            rep = self.show(theta, k)
        self.set_readouts(rep)
        return rep

    def run(self, theta: float, k: int, poll_s: float = 0.05, out=print) -> None:
        """Follows the sliders until Quit is pressed (or Ctrl-C)."""
        self.add_controls(theta, k)
        shown = None
        try:
            while self.meshcat.GetButtonClicks(QUIT) == 0:
                rep = self.poll(shown)
                if rep is not shown:
                    out("\n".join(rep.lines()))
                shown = rep
                time.sleep(poll_s)
        except KeyboardInterrupt:
            pass

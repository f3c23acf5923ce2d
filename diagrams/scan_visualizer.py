"""What the scan does, drawn in Meshcat beside the cell (live and in the recording).

``ScanVisualizer`` publishes, at ``publish_period`` (the scenario's visualization
period, so its key frames fall on the recording's frames):

- ``/scan/table``: the table_top frame T, turned to the measured table angle; under it
  ``path`` (the scan path: the probe's measuring points X_TP as a polyline, so it turns
  with the table, as it does on the workpiece) and ``cloud/<k>`` (the aligned point
  cloud in T, one chunk of ``CLOUD_CHUNK`` profiles at a time, shown as they arrive:
  the chunks completed since the last look are drawn every ``cloud_period``);
- ``/scan/laser``: the laser fan of the probe, from its window to the line at the
  stand-off, on the probe frame P; visible while the planner scans;
- ``/scan/angle/executed`` and ``/scan/angle/planned``: two pointers on the table rim
  at the measured and at the planned table angle (the planner's Eq. 3-4 step from the
  state it measured, at the current time).

When the Meshcat is recording (``StartRecording``; the builder's MeshcatVisualizer
records the cell), every transform and visibility change is also a key frame of the
recording at the simulation time, so the HTML replay shows the same.  A recording
that nobody watches live (``start_recording(cell, live=False)``) only stores the key
frames: nothing is sent to a browser while the simulation runs.  The static
geometry is drawn once, in ``__init__``.  Publish events only send to Meshcat (an
external sink); the cloud chunks already drawn are asked of Meshcat (``HasPath``, from
the newest complete chunk back to the first one drawn: one or two asks per look), so
the system keeps no Python member that changes while it runs.

.. pydrake_system::

    name: ScanVisualizer
    input_ports:
    - arm.position
    - table.position_measured
    - planner.plan
    - planner.progress
    - probe.profiles (optional)
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box as MeshcatBox
from pydrake.geometry import Cylinder, Meshcat, Rgba
from pydrake.math import RigidTransform
from pydrake.perception import BaseField, Fields, PointCloud

from scancell.diagrams.leaf_system import CellLeafSystem
from scancell.diagrams.planner_system import SCAN, PlannerProgress
from scancell.models import cell as C
from scancell.planning import kinematics as K

PREFIX = "/scan"
CLOUD_CHUNK = 25  # profiles per cloud object (1 s of a 25 Hz probe)
PATH_RGBA = Rgba(0.1, 0.45, 0.95, 1.0)
LASER_RGBA = Rgba(1.0, 0.1, 0.1, 0.45)
CLOUD_RGBA = Rgba(0.1, 0.7, 0.25, 1.0)
EXECUTED_RGBA = Rgba(0.95, 0.55, 0.1, 1.0)
PLANNED_RGBA = Rgba(0.1, 0.45, 0.95, 1.0)


class ScanVisualizer(CellLeafSystem):
    """Scan path, laser, growing cloud and table angles in Meshcat (module docstring)."""

    def __init__(self, meshcat: Meshcat, path, arm_q_index, state_size: int, layout: C.CellLayout = C.DEFAULT_LAYOUT,
                 laser_length: float = 0.040, window_offset: float = 0.09, publish_period: float = 1.0 / 30,
                 cloud_period: float = 0.5):
        super().__init__()
        self.meshcat = meshcat
        self.layout = layout
        self._arm_q = np.asarray(arm_q_index, dtype=int)
        self.DeclareVectorInputPort("arm.position", state_size)
        self.DeclareVectorInputPort("table.position_measured", 1)
        self.DeclareVectorInputPort("planner.plan", 4)
        self.DeclareAbstractInputPort("planner.progress", AbstractValue.Make(PlannerProgress()))
        self._profiles = self.DeclareAbstractInputPort("probe.profiles", AbstractValue.Make(object()))
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._publish)
        self.DeclarePeriodicPublishEvent(cloud_period, 0.0, self._publish_cloud)
        self.DeclareForcedPublishEvent(self._publish)
        self.DeclareForcedPublishEvent(self._publish_cloud)
        self._draw_static(path, laser_length, window_offset)

    # -- static geometry -------------------------------------------------------------------
    def _draw_static(self, path, laser_length, window_offset):
        m = self.meshcat
        m.Delete(PREFIX)
        pts = np.ascontiguousarray(path.X_TP[:, :3, 3].T)  # (3, n) probe points in T
        m.SetLine(f"{PREFIX}/table/path/line", pts, 3.0, PATH_RGBA)
        # WebGL draws lines 1 px wide whatever is asked: the locations as dots too.
        dots = PointCloud(pts.shape[1], Fields(BaseField.kXYZs))
        dots.mutable_xyzs()[:] = pts
        m.SetObject(f"{PREFIX}/table/path/locations", dots, point_size=0.004, rgba=PATH_RGBA)
        # The laser fan in P: apex at the probe window, the line at the stand-off (z_P = 0).
        apex_z = -(self.layout.probe_standoff - window_offset)
        h = laser_length / 2
        V = np.array([[0.0, 0.0, apex_z], [-h, 0.0, 0.0], [h, 0.0, 0.0]]).T
        F = np.array([[0, 1, 2]], dtype=np.int32).T
        m.SetTriangleMesh(f"{PREFIX}/laser/fan", V, F, LASER_RGBA)
        m.SetLine(f"{PREFIX}/laser/line", np.array([[-h, 0.0, 0.0], [h, 0.0, 0.0]]).T, 4.0, Rgba(1, 0, 0, 1))
        r = self.layout.table_radius
        for name, rgba, z in (("executed", EXECUTED_RGBA, 0.004), ("planned", PLANNED_RGBA, 0.008)):
            m.SetObject(f"{PREFIX}/angle/{name}/pointer", MeshcatBox(0.05, 0.008, 0.004), rgba)
            m.SetTransform(f"{PREFIX}/angle/{name}/pointer", RigidTransform([r + 0.03, 0.0, z]))

    # -- per publish -------------------------------------------------------------------------
    def _planned_angle(self, context, t: float) -> float:
        theta, omega, accel, _ = self.get_input_port(2).Eval(context)
        prog = self.get_input_port(3).Eval(context)
        tau = max(t - prog.time, 0.0)
        return float(theta + omega * tau + 0.5 * accel * tau * tau)

    def _publish(self, context):
        m, t = self.meshcat, context.get_time()
        q = np.asarray(self.get_input_port(0).Eval(context))[self._arm_q]
        theta = float(self.get_input_port(1).Eval(context)[0])
        prog = self.get_input_port(3).Eval(context)
        X_WT = RigidTransform(K.X_WT(theta, self.layout))
        m.SetTransform(f"{PREFIX}/table", X_WT, t)
        m.SetTransform(f"{PREFIX}/laser", RigidTransform(K.probe_pose(q, self.layout)), t)
        m.SetProperty(f"{PREFIX}/laser", "visible", bool(prog.phase == SCAN), t)
        for name, angle in (("executed", theta), ("planned", self._planned_angle(context, t))):
            m.SetTransform(f"{PREFIX}/angle/{name}", RigidTransform(K.X_WT(angle, self.layout)), t)

    def _publish_cloud(self, context):
        if self._profiles.HasValue(context):
            self._draw_cloud(context, context.get_time())

    def _first_undrawn_chunk(self, complete: int) -> int:
        """The index of the first cloud chunk not drawn yet (chunks are drawn in
        order): from the newest complete one back."""
        k = complete
        while k > 0 and not self.meshcat.HasPath(f"{PREFIX}/table/cloud/{k - 1}"):
            k -= 1
        return k

    def _draw_cloud(self, context, t):
        from scancell.diagrams.probe import profiles_after
        from scancell.scanning.alignment import align_profiles

        memory = self._profiles.Eval(context)
        k = self._first_undrawn_chunk(memory.n // CLOUD_CHUNK)
        new = profiles_after(memory, k * CLOUD_CHUNK)
        for j in range(len(new) // CLOUD_CHUNK):
            chunk = new[j * CLOUD_CHUNK:(j + 1) * CLOUD_CHUNK]
            path = f"{PREFIX}/table/cloud/{k + j}"
            try:
                cloud = align_profiles(chunk, layout=self.layout)
            except ValueError:  # nothing in range in this chunk: an empty marker keeps the count
                self.meshcat.SetObject(path, Cylinder(1e-6, 1e-6), Rgba(0, 0, 0, 0))
                continue
            pc = PointCloud(len(cloud.points), Fields(BaseField.kXYZs))
            pc.mutable_xyzs()[:] = cloud.points.T
            self.meshcat.SetObject(path, pc, point_size=0.002, rgba=CLOUD_RGBA)
            # In the recording the chunk appears when its profiles arrived.
            self.meshcat.SetProperty(path, "visible", False, 0.0)
            self.meshcat.SetProperty(path, "visible", True, t)


def add_scan_visualizer(builder, meshcat, plant, path, arm_q_index, table, planner, probe=None,
                        layout: C.CellLayout = C.DEFAULT_LAYOUT, publish_period: float = 1.0 / 30) -> ScanVisualizer:
    """Adds a ScanVisualizer wired to the plant state, the table driver's measured
    angle, the planner and (if given) the laser probe's profiles."""
    viz = builder.AddNamedSystem("scan_visualizer", ScanVisualizer(
        meshcat, path, arm_q_index, plant.num_multibody_states(), layout=layout, publish_period=publish_period))
    builder.Connect(plant.get_state_output_port(), viz.GetInputPort("arm.position"))
    builder.Connect(table.GetOutputPort("table.position_measured"), viz.GetInputPort("table.position_measured"))
    builder.Connect(planner.GetOutputPort("planner.plan"), viz.GetInputPort("planner.plan"))
    builder.Connect(planner.GetOutputPort("planner.progress"), viz.GetInputPort("planner.progress"))
    if probe is not None:
        builder.Connect(probe.GetOutputPort("probe.profiles"), viz.GetInputPort("probe.profiles"))
    return viz


# -- Meshcat set-up shared by the commands ------------------------------------------------------
def make_meshcat(serve: bool) -> Meshcat:
    """A Meshcat on localhost.  ``serve``: a live view, Drake says where it listens;
    otherwise (a recording only) it is created quietly, without the 'listening' line."""
    import logging

    from pydrake.geometry import MeshcatParams

    log = logging.getLogger("drake")  # Drake's log goes through Python's logging
    previous = log.level
    if not serve:
        log.setLevel(logging.WARNING)
    try:
        return Meshcat(MeshcatParams(host="localhost"))
    finally:
        log.setLevel(previous)


def frame_cell(meshcat: Meshcat, layout: C.CellLayout = C.DEFAULT_LAYOUT) -> None:
    """Camera on the cell: a 40 deg lens from the arm's right and above, aimed just
    above the table top, so the arm, the table, the workpiece and the probe's side of
    it (where the laser and the cloud are) fill the view."""
    tx, ty = layout.table_xy
    target = np.array([0.65 * tx, 0.65 * ty, layout.table_top_z + 0.13])
    direction = np.array([0.12, 1.0, 0.25])
    camera = target + 1.2 * direction / np.linalg.norm(direction)
    meshcat.SetCamera(Meshcat.PerspectiveCamera(fov=40.0))
    meshcat.SetCameraPose(camera_in_world=camera, target_in_world=target)


def start_recording(cell, live: bool) -> None:
    """Starts recording the cell's Meshcat (the MeshcatVisualizer's frames and the
    ScanVisualizer's key frames).  ``live``: someone watches the served Meshcat, so
    every frame is sent as well; otherwise the frames are only stored (sending them
    to no browser cost as much CPU as the probe's rendering)."""
    cell.visualizer.StartRecording(set_transforms_while_recording=live)


def write_recording(cell, html) -> None:
    """Stops the cell's Meshcat recording and writes it as one self-contained HTML file
    (atomically)."""
    from scancell.atomic import write_text

    cell.visualizer.StopRecording()
    cell.visualizer.PublishRecording()
    write_text(html, cell.meshcat.StaticHtml())

"""The simulated laser-line probe: a Drake depth camera shaped as a laser line on
the probe body, and the ``LaserProbe`` system that turns its image into profiles on
every probe trigger.

``add_laser_probe(builder, plant, scene_graph, config)`` adds

- a ``RenderEngineVtk`` renderer named ``config.renderer`` (headless; reused if the
  scene graph already has one of that name), without the geometry the camera can
  never see (``UNSEEN_BODIES``: the probe itself, the wrist and the forearm),
- an ``RgbdSensor`` on the ``probe_body`` frame at the flange origin, looking along
  z_P (Drake's camera frame: +z forward, +x right, +y down -- the probe frame's axes
  exactly, so X_BC is the identity), ``width_px x height_px`` pixels with the line
  along x_P, depth clipped to the probe's 100-200 mm range from the flange,
- the ``LaserProbe`` system, its depth input connected to the sensor.

The caller connects ``probe.trigger``, ``arm.position_latched``,
``table.position_latched`` (and optionally ``table.position_measured``).

Acquisition timing (periodic mode, a simulation): a periodic unrestricted update at
the trigger's period and phase (``acquisition_period``, ``acquisition_offset``)
takes the depth image at the trigger instant (the scene as it is then).  The
latches capture q and theta at that same instant, but their outputs show the new
values only after the instant's updates, so the image waits (``pending``) and is
paired with the latched values at the next acquisition event -- if the trigger
count changed in between (the trigger really fired).  At that moment, one
acquisition period after the profile, ``table.position_measured`` is read too: the
un-latched angle of a PC that asks the table for its position when a profile
arrives.  ``profiles(context)`` also completes a last pending profile.

Forced mode (``kinematic_scan``): a forced unrestricted update acquires at once,
pairing the image with the inputs as they are (the caller sets them).

Profiles are kept in the context's abstract state as an immutable linked list (each
update adds one node; copying a context shares the nodes), so a scan of thousands
of profiles costs O(1) per trigger.

.. pydrake_system::

    name: LaserProbe
    input_ports:
    - probe.trigger
    - arm.position_latched
    - table.position_latched
    - table.position_measured (optional)
    - probe.depth_image
    output_ports:
    - probe.num_profiles
    - probe.profiles
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (ClippingRange, DepthRange, DepthRenderCamera, MakeRenderEngineVtk, RenderCameraCore,
                              RenderEngineVtkParams)
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, RgbdSensor

from scancell.diagrams.leaf_system import CellLeafSystem
from scancell.scanning.alignment import LaserLine, Profile, add_beam_noise, depth_line_to_probe_points, probe_in_table
from scancell.scanning.probe_model import ProbeModel, measure

PROBE_BODY = "probe_body"
# Bodies whose geometry the probe's camera can never see, so the renderer does not
# draw them (each drawn geometry costs the render time): the probe body and link6
# sit inside the near clipping plane or behind the camera, rigidly; link5 turns about
# the camera's axis behind it; link4 and link3 (the forearm and the elbow) lie along
# the forearm, which joint 5's +-120 deg keeps at >= 60 deg from the camera's axis,
# far outside its few-degree field of view.  tests/test_scan_probe.py checks this
# over random arm configurations within the joint limits.
UNSEEN_BODIES = ("probe_body", "link6", "link5", "link4", "link3")
# The near clipping plane: beyond the probe's own window (94 mm from the flange),
# short of the 100 mm range start.
_NEAR_CLIP = 0.095


@dataclass(frozen=True)
class LaserProbeConfig:
    """The simulated probe.  ``line``: measuring geometry (LaserLine);
    ``model``: the real probe's physics (camera line of sight, incidence, edges,
    range- and incidence-dependent noise; ``scanning.probe_model``), or None for
    an ideal probe (every lit point returned, ``line.sigma`` noise along the beam);
    ``workpiece``: the part the model tests the camera's line of sight against
    (None: the workpiece found in the plant); ``renderer``: the SceneGraph renderer
    name; ``acquisition_period`` / ``acquisition_offset``: the trigger's period and
    phase (s); ``periodic``: False for forced (kinematic) acquisition only."""

    line: LaserLine = field(default_factory=LaserLine)
    model: ProbeModel | None = field(default_factory=ProbeModel)
    workpiece: str | None = None
    renderer: str = "scancell_vtk"
    acquisition_period: float = 1.0 / 25.0
    acquisition_offset: float = 0.0
    periodic: bool = True

    def __post_init__(self):
        if not (np.isfinite(self.acquisition_period) and self.acquisition_period > 0):
            raise ValueError(f"probe acquisition period must be > 0 s, got {self.acquisition_period!r}")


class _Node:
    """An immutable link of the profile list; deep copies share it."""

    __slots__ = ("profile", "prev", "n")

    def __init__(self, profile, prev):
        self.profile, self.prev = profile, prev
        self.n = 1 + (prev.n if prev is not None else 0)

    def __deepcopy__(self, memo):
        return self


@dataclass(frozen=True)
class _Memory:
    """The probe's state: the profiles so far, an image waiting for its latched
    values (time, depth row, trigger count when taken), the trigger count seen."""

    head: _Node | None = None
    pending: tuple | None = None

    def __deepcopy__(self, memo):
        return self  # immutable (the depth row in `pending` is read-only)

    @property
    def n(self) -> int:
        return self.head.n if self.head is not None else 0


def profiles_after(memory, count: int) -> list:
    """The profiles of a ``probe.profiles`` value after the first ``count``, in order
    (walks back only over the new ones: O(new))."""
    out = []
    node = memory.head
    while node is not None and node.n > count:
        out.append(node.profile)
        node = node.prev
    out.reverse()
    return out


class LaserProbe(CellLeafSystem):
    """Depth line -> profiles in P on each trigger (module docstring)."""

    def __init__(self, config: LaserProbeConfig = LaserProbeConfig()):
        super().__init__()
        self.config = config
        self.line = config.line
        self._mesh = None
        if config.model is not None:
            if config.workpiece is None:
                raise ValueError("the probe model needs the workpiece (LaserProbeConfig.workpiece) for the camera's "
                                 "line of sight; set model=None for an ideal probe")
            from scancell.scanning.point_cloud import SurfaceMesh

            self._mesh = SurfaceMesh.of_workpiece(config.workpiece)
            self._mesh.build_tree()  # here, not lazily inside an update
            # Compile (or load from numba's cache) the model's kernel now, not in the
            # first profile: one lit point, judged and thrown away.
            measure(np.array([[0.0, 0.0, 0.0]]), np.array([0]), np.eye(4), self._mesh, config.model,
                    config.line.layout.probe_standoff, 0, 0)
        self._trigger = self.DeclareVectorInputPort("probe.trigger", 1)
        self._q = self.DeclareVectorInputPort("arm.position_latched", 6)
        self._theta = self.DeclareVectorInputPort("table.position_latched", 1)
        self._measured = self.DeclareVectorInputPort("table.position_measured", 1)
        self._depth = self.DeclareAbstractInputPort("probe.depth_image", AbstractValue.Make(ImageDepth32F()))
        mem_index = self.DeclareAbstractState(AbstractValue.Make(_Memory()))
        self._mem = int(mem_index)
        self.DeclareVectorOutputPort("probe.num_profiles", 1, self._calc_count, {self.abstract_state_ticket(mem_index)})
        # The profiles so far, for viewers (an immutable linked list: see profiles_after).
        self.DeclareAbstractOutputPort("probe.profiles", lambda: AbstractValue.Make(_Memory()),
                                       lambda c, o: o.set_value(c.get_abstract_state(self._mem).get_value()),
                                       {self.abstract_state_ticket(mem_index)})
        if config.periodic:
            self.DeclarePeriodicUnrestrictedUpdateEvent(config.acquisition_period, config.acquisition_offset, self._on_tick)
        self.DeclareForcedUnrestrictedUpdateEvent(self._on_forced)

    # -- reading inputs ------------------------------------------------------------------
    def _depth_row(self, context) -> np.ndarray:
        img = self._depth.Eval(context)
        data = np.asarray(img.data, dtype=np.float32)
        row = data[self.line.height_px // 2, :, 0].copy()
        row.setflags(write=False)
        return row

    def _count(self, context) -> float:
        return float(self._trigger.Eval(context)[0])

    def _complete(self, context, taken_time, depth_row, index) -> Profile:
        """A profile of an image taken earlier, with the latched inputs now."""
        q = np.array(self._q.Eval(context), dtype=float)
        theta = float(self._theta.Eval(context)[0])
        later = float(self._measured.Eval(context)[0]) if self._measured.HasValue(context) else np.nan
        pts, pix = depth_line_to_probe_points(depth_row, self.line)
        if self._mesh is None:
            pts = add_beam_noise(pts, self.line, index)
            return Profile(pts, pix, q, theta, later, float(taken_time), int(index))
        # The model judges the returns at the pose of the acquisition: the latched
        # values are that pose (to the encoder's count).
        m = measure(pts, pix, probe_in_table(q, theta, self.line.layout), self._mesh, self.config.model,
                    self.line.layout.probe_standoff, self.line.seed, index)
        return Profile(m.points_P, m.pixels, q, theta, later, float(taken_time), int(index), depth=m.depth,
                       incidence=m.incidence, lost=m.lost)

    # -- events --------------------------------------------------------------------------
    def _on_tick(self, context, state):
        mem = context.get_abstract_state(self._mem).get_value()
        count = self._count(context)
        head = mem.head
        if mem.pending is not None and count != mem.pending[2]:
            t, row, _ = mem.pending
            head = _Node(self._complete(context, t, row, mem.n), head)
        new = _Memory(head, (context.get_time(), self._depth_row(context), count))
        state.get_mutable_abstract_state(self._mem).set_value(new)

    def _on_forced(self, context, state):
        mem = context.get_abstract_state(self._mem).get_value()
        prof = self._complete(context, context.get_time(), self._depth_row(context), mem.n)
        state.get_mutable_abstract_state(self._mem).set_value(_Memory(_Node(prof, mem.head), mem.pending))

    def _calc_count(self, context, output):
        output.SetAtIndex(0, context.get_abstract_state(self._mem).get_value().n)

    def warm_up(self, root_context) -> None:
        """Renders the depth image of the current state once (the renderer's first
        render sets up VTK, ~50 ms); the cached image is the one the next acquisition
        at this state would take, so nothing it records changes."""
        self._depth.Eval(self.GetMyContextFromRoot(root_context))

    # -- results -------------------------------------------------------------------------
    def profiles(self, root_context) -> list:
        """Every profile so far, in order (from the root context of the diagram); a
        pending image whose trigger has fired is completed with the current latched
        inputs."""
        context = self.GetMyContextFromRoot(root_context)
        mem = context.get_abstract_state(self._mem).get_value()
        out = []
        node = mem.head
        while node is not None:
            out.append(node.profile)
            node = node.prev
        out.reverse()
        if mem.pending is not None and self._trigger.HasValue(context) and self._count(context) != mem.pending[2]:
            t, row, _ = mem.pending
            out.append(self._complete(context, t, row, mem.n))
        return out


def hide_unseen_geometry(plant, scene_graph) -> int:
    """Removes the perception role (what renderers draw) from the geometry of
    ``UNSEEN_BODIES``; returns how many geometries lost it."""
    from pydrake.geometry import Role

    inspector = scene_graph.model_inspector()
    removed = 0
    for name in UNSEEN_BODIES:
        if not plant.HasBodyNamed(name):
            continue
        frame = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(name).index())
        for gid in inspector.GetGeometries(frame, Role.kPerception):
            removed += scene_graph.RemoveRole(plant.get_source_id(), gid, Role.kPerception)
    return removed


def workpiece_in(plant) -> str:
    """The name of the workpiece welded in the plant (``models.loader.add_scan_cell``)."""
    from scancell.models.cell import WORKPIECES

    found = [name for name in WORKPIECES if plant.HasModelInstanceNamed(f"workpiece_{name}")]
    if len(found) != 1:
        raise ValueError(f"the probe model needs exactly one workpiece in the plant, found {found or 'none'}")
    return found[0]


def camera_info(line: LaserLine) -> CameraInfo:
    f = line.focal_px
    return CameraInfo(int(line.width_px), int(line.height_px), f, f, line.center_x, line.center_y)


def add_laser_probe(builder, plant, scene_graph, config: LaserProbeConfig = LaserProbeConfig()) -> LaserProbe:
    """Adds the renderer (if missing), the depth sensor on the probe body and the
    LaserProbe system (module docstring); returns the system, with ``.sensor``.
    The caller connects probe.trigger, arm.position_latched, table.position_latched
    (and optionally table.position_measured)."""
    if config.model is not None and config.workpiece is None:
        config = replace(config, workpiece=workpiece_in(plant))
    if not scene_graph.HasRenderer(config.renderer):
        # Mesa's software rasterizer (llvmpipe: no GPU here) renders the 400 x 3 image
        # in the calling thread, without its worker threads: handing a render that
        # small to them and waiting costs more than it saves (0.70 -> 0.50 ms a render
        # standalone, 0.97 -> 0.65 ms in the loop on 2 cores; the image is the same,
        # bitwise).  Read when the renderer makes its GL context, i.e. after this;
        # a user's own LP_NUM_THREADS wins.
        os.environ.setdefault("LP_NUM_THREADS", "0")
        scene_graph.AddRenderer(config.renderer, MakeRenderEngineVtk(RenderEngineVtkParams()))
    hide_unseen_geometry(plant, scene_graph)
    line = config.line
    core = RenderCameraCore(config.renderer, camera_info(line), ClippingRange(_NEAR_CLIP, line.depth_range[1] + 0.01),
                            RigidTransform())
    camera = DepthRenderCamera(core, DepthRange(*line.depth_range))
    body = plant.GetBodyByName(PROBE_BODY)
    # The camera at the flange origin (probe_body's frame), axes = the probe frame's.
    sensor = builder.AddSystem(RgbdSensor(plant.GetBodyFrameIdOrThrow(body.index()), RigidTransform(), camera))
    sensor.set_name("probe_camera")
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    probe = builder.AddSystem(LaserProbe(config))
    probe.set_name("laser_probe")
    builder.Connect(sensor.depth_image_32F_output_port(), probe.GetInputPort("probe.depth_image"))
    probe.sensor = sensor
    return probe


__all__ = ["LaserProbe", "LaserProbeConfig", "UNSEEN_BODIES", "add_laser_probe", "camera_info", "hide_unseen_geometry",
           "workpiece_in"]

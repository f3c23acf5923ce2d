"""One builder function: a scenario in, the whole scanning-cell diagram out.

In order: the scan path and its configuration map, the start state, the plant (arm +
probe + table + workpiece, discrete, the arm's actuators PD-controlled), the table
driver chosen by the scenario (``!SimTable`` firmware on the plant's table joint,
``!SerialTable``, ``!LcmTable``: identical ``table.*`` port names), the online Ray
Shooting planner, the arm follower, the probe trigger + arm latch, loggers, and
optionally Meshcat and the simulated laser probe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from scancell import units
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, DiscreteContactApproximation
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, LogVectorOutput, MatrixGain

from scancell.diagrams import table_firmware as TF
from scancell.diagrams.arm_follower import ArmFollower
from scancell.diagrams.planner_system import RayShootingPlannerSystem
from scancell.diagrams.probe_trigger import ProbeTrigger
from scancell.diagrams.scenario import LcmTable, Scenario, SerialTable, SimTable
from scancell.hardware.table_params import ControllerParams, TableParams
from scancell.models import cell as C
from scancell.models.loader import add_scan_cell
from scancell.planning import kinematics as K

# The arm's position loop: natural frequency and damping of each joint's PD, gains
# from the mass-matrix diagonal (drake-notes: gains from M_ii keep light wrist joints
# stable); the plant's implicit PD (SAP) is stable at these gains for a 1 ms step.
ARM_BANDWIDTH_HZ = 30.0
# The arm follower's rate (IK + gravity per update; the servo holds between updates).
ARM_RATE_HZ = 100.0
ARM_DAMPING = 1.0
# The plant's table joint held on the measured angle (hardware drivers only).
TABLE_HOLD_HZ = 20.0
LOG_PERIOD = 0.01
# Time the arm takes to move onto the next location after a pause (s).
RESUME_TIME = 1.0


@dataclass
class PreparedScan:
    """What the diagram is built from: the path, its map, the start state."""

    path: object
    cmap: object
    theta0: float
    q0: np.ndarray


@dataclass
class CellDiagram:
    scenario: Scenario
    prepared: PreparedScan
    diagram: object
    plant: object
    scene_graph: object
    instances: object
    table: object
    planner: object
    arm: object
    trigger: object
    loggers: dict = field(default_factory=dict)
    meshcat: object = None
    visualizer: object = None
    probe: object = None
    q_index: np.ndarray = None
    table_q_index: int = 0


def scan_path_of(scenario: Scenario):
    from scancell.planning.scan_paths import ScanPath, predefined_path

    if scenario.path_file:
        f = scenario.path_file
        path = ScanPath.load_npz(f) if f.endswith(".npz") else ScanPath.load_csv(f, dt=scenario.dt_s)
        path.workpiece = path.workpiece or scenario.workpiece
    else:
        path = predefined_path(scenario.workpiece, scenario.pattern or None, standoff=scenario.standoff,
                               dt=scenario.dt_s)
    if scenario.max_locations and scenario.max_locations < len(path):
        path = ScanPath(path.X_TP[: scenario.max_locations], dt=path.dt, standoff=path.standoff,
                        name=path.name, workpiece=path.workpiece)
    return path


def prepare_scan(scenario: Scenario, progress: bool = False) -> PreparedScan:
    """The scan path, its configuration map and the start state (table angle, arm q)."""
    from scancell.planning.configuration_map import build_configuration_map
    from scancell.planning.value import ValueParams

    path = scan_path_of(scenario)
    if len(path) < 2:
        raise ValueError("a scan needs at least 2 locations")
    cmap = build_configuration_map(path, workpiece=scenario.workpiece, params=ValueParams(flags=scenario.flags),
                                   n_angles=scenario.map_angles, progress=progress)
    if scenario.start_angle is None:
        theta0 = float(cmap.angles[int(np.argmax(cmap.values[:, 0]))])
    else:
        theta0 = float(scenario.start_angle)
    if not cmap.inrange(theta0, 0):
        raise ValueError(f"start angle {units.rad_to_deg(theta0):.1f} deg is on a black cell of location 0: "
                         "the arm cannot reach the first location there")
    q, valid = K.ik(K.flange_target(path.X_TP[0], theta0))
    flags = K.ConfigFlags.parse(scenario.flags)
    if not valid[flags.branch]:
        raise ValueError(f"no IK solution with {flags} for the first location at the start angle")
    return PreparedScan(path=path, cmap=cmap, theta0=theta0, q0=q[flags.branch])


class GravityModel:
    """Gravity torques of the arm joints, from a plant of the cell (no workpiece: the
    workpiece does not load the arm)."""

    def __init__(self):
        from scancell.models.loader import make_cell_plant

        self.plant, _, _, _ = make_cell_plant(workpiece=None)
        self.context = self.plant.CreateDefaultContext()
        self._qi = np.array([self.plant.GetJointByName(n).position_start() for n in C.JOINT_NAMES])
        self._vi = np.array([self.plant.GetJointByName(n).velocity_start() for n in C.JOINT_NAMES])
        self._x = np.zeros(self.plant.num_positions())

    def servo_gains(self, q0):
        """PD gains per arm joint from the mass-matrix diagonal at q0."""
        self._x[self._qi] = q0
        self.plant.SetPositions(self.context, self._x)
        m = np.diag(self.plant.CalcMassMatrix(self.context))[self._vi]
        w = 2 * math.pi * ARM_BANDWIDTH_HZ
        return m * w * w, 2 * ARM_DAMPING * m * w

    def __call__(self, q) -> np.ndarray:
        """Joint torques (6) that hold the arm still at q against gravity."""
        self._x[self._qi] = q
        self.plant.SetPositions(self.context, self._x)
        return -self.plant.CalcGravityGeneralizedForces(self.context)[self._vi]


def _actuator_order(plant) -> np.ndarray:
    """Actuator index of each arm joint (actuators follow transmission order)."""
    return np.array([int(plant.GetJointActuatorByName(f"{n}_motor").index()) for n in C.JOINT_NAMES])


def build_diagram(scenario: Scenario, prepared: PreparedScan | None = None, meshcat=None, probe: bool = False,
                  progress: bool = False, client_factory=None) -> CellDiagram:
    """The whole diagram for a scenario (see the module docstring).

    ``client_factory(url, timeout)`` makes the serial client (default
    ``RotaryTableClient``); a missing device fails here, before any motion.
    """
    from scancell.planning.ray_shooting import RayShootingParams, RayShootingStepper
    from scancell.planning.table_trajectory import TableLimits

    prepared = prepared or prepare_scan(scenario, progress=progress)
    driver = scenario.table
    loop_hz = driver.loop_hz if isinstance(driver, SimTable) else 1000.0
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=1.0 / loop_hz)
    instances = add_scan_cell(plant, workpiece=scenario.workpiece)
    # TAMSI: ~3x cheaper per step than SAP here, and nothing in the cell is meant to
    # touch (contact is checked on the logged trajectory instead).  The joint servos
    # are explicit PD + gravity feedforward built from Drake primitives below.
    plant.set_discrete_contact_approximation(DiscreteContactApproximation.kTamsi)
    table_motor = plant.GetJointActuatorByName("table_motor")
    plant.Finalize()
    # No contact in the scan simulation: nothing in the cell may touch, the
    # configuration map keeps the plan clear, and the executed trajectory is checked
    # for clearance afterwards with SceneGraph distance queries on the cell's own
    # collision geometry (simulate.check_trajectory).  Dropping the proximity role
    # here spares the 1 kHz plant step its contact search (illustration and
    # perception geometry, for Meshcat and the probe, stay).
    from pydrake.geometry import Role

    inspector = scene_graph.model_inspector()
    for gid in inspector.GetAllGeometryIds(Role.kProximity):
        scene_graph.RemoveRole(plant.get_source_id(), gid, Role.kProximity)

    q_index = np.array([plant.GetJointByName(n).position_start() for n in C.JOINT_NAMES])
    table_joint = plant.GetJointByName("table_joint")
    tq, tv = table_joint.position_start(), plant.num_positions() + table_joint.velocity_start()
    nx = plant.num_multibody_states()
    state_port = plant.get_state_output_port()
    v_index = plant.num_positions() + np.array([plant.GetJointByName(n).velocity_start() for n in C.JOINT_NAMES])

    # Joint servos: u = K (x_desired - x) + feedforward, K from the mass-matrix diagonal.
    gravity = GravityModel()
    kp, kd = gravity.servo_gains(prepared.q0)
    K = np.zeros((plant.num_actuators(), nx))
    for i, name in enumerate(C.JOINT_NAMES):
        a = int(plant.GetJointActuatorByName(f"{name}_motor").index())
        K[a, q_index[i]], K[a, v_index[i]] = kp[i], kd[i]
    if not isinstance(driver, SimTable):
        # The real table moves the plant's table: hold the joint on the measured angle.
        j_refl = table_motor.default_gear_ratio() ** 2 * table_motor.default_rotor_inertia() + 0.05
        w = 2 * math.pi * TABLE_HOLD_HZ
        K[int(table_motor.index()), tq], K[int(table_motor.index()), tv] = j_refl * w * w, 2 * j_refl * w
    servo_desired = builder.AddNamedSystem("servo_desired", MatrixGain(K))
    servo_state = builder.AddNamedSystem("servo_state", MatrixGain(-K))
    u_sum = builder.AddNamedSystem("actuation", Adder(3, plant.num_actuators()))
    feedforward = builder.AddNamedSystem("feedforward", Adder(2, plant.num_actuators()))
    builder.Connect(state_port, servo_state.get_input_port())
    builder.Connect(servo_desired.get_output_port(), u_sum.get_input_port(0))
    builder.Connect(servo_state.get_output_port(), u_sum.get_input_port(1))
    builder.Connect(feedforward.get_output_port(), u_sum.get_input_port(2))
    builder.Connect(u_sum.get_output_port(), plant.get_actuation_input_port(instances.cell))

    # -- the table driver -------------------------------------------------------------
    if isinstance(driver, SimTable):
        params = TableParams(controller=ControllerParams(loop_hz=driver.loop_hz))
        table = builder.AddNamedSystem("table", TF.TableFirmwareSystem(tq, tv, nx, prepared.theta0, params))
        builder.Connect(state_port, table.GetInputPort("table.joint_state"))
        # Table torque into the model instance's actuation vector (arm entries: 0).
        B = np.zeros((plant.num_actuators(), 1))
        B[int(table_motor.index()), 0] = 1.0
        to_u = builder.AddNamedSystem("table_actuation", MatrixGain(B))
        builder.Connect(table.GetOutputPort("table.actuation"), to_u.get_input_port())
        builder.Connect(to_u.get_output_port(), feedforward.get_input_port(1))
    elif isinstance(driver, SerialTable):
        from scancell.diagrams.serial_table import SerialTableSystem

        table = builder.AddNamedSystem("table", SerialTableSystem(driver, client_factory=client_factory))
        _zero_input(builder, feedforward.get_input_port(1), plant.num_actuators())
    elif isinstance(driver, LcmTable):
        from scancell.diagrams.lcm_table import add_lcm_table

        table = add_lcm_table(builder, driver)
        _zero_input(builder, feedforward.get_input_port(1), plant.num_actuators())
    else:  # pragma: no cover - the schema admits only the three
        raise ValueError(f"unknown table driver {driver!r}")

    # -- planner, arm, trigger ----------------------------------------------------------
    limits = TableLimits(omega_max=scenario.omega_max, accel_max=scenario.accel_max)
    rs_params = RayShootingParams(lookahead=scenario.planner.lookahead, n_rays=scenario.planner.n_rays)
    stepper = RayShootingStepper(prepared.cmap, limits, params=rs_params)
    planner = builder.AddNamedSystem("planner", RayShootingPlannerSystem(stepper, prepared.theta0, RESUME_TIME))
    arm = builder.AddNamedSystem("arm", ArmFollower(prepared.path, scenario.flags, prepared.q0, prepared.path.dt,
                                                    rate_hz=ARM_RATE_HZ, resume_time=RESUME_TIME, gravity=gravity,
                                                    layout=(q_index, v_index, tq, tv, nx),
                                                    actuator_of_joint=_actuator_order(plant),
                                                    n_actuators=plant.num_actuators()))
    trigger = builder.AddNamedSystem("trigger", ProbeTrigger(scenario.trigger_hz, q_index, nx, prepared.q0))

    builder.Connect(planner.GetOutputPort("table.command"), table.GetInputPort(TF.COMMAND))
    builder.Connect(trigger.GetOutputPort("probe.trigger"), table.GetInputPort(TF.TRIGGER))
    for name in (TF.POSITION_MEASURED, TF.VELOCITY_MEASURED):
        builder.Connect(table.GetOutputPort(name), planner.GetInputPort(name))
    builder.Connect(table.GetOutputPort(TF.POSITION_MEASURED), arm.GetInputPort("table.position_measured"))
    builder.Connect(planner.GetOutputPort("planner.progress"), arm.GetInputPort("planner.progress"))
    builder.Connect(arm.GetOutputPort("arm.desired_state"), servo_desired.get_input_port())
    builder.Connect(arm.GetOutputPort("arm.feedforward"), feedforward.get_input_port(0))
    builder.Connect(state_port, trigger.GetInputPort("arm.state"))

    loggers = {
        "state": LogVectorOutput(state_port, builder, LOG_PERIOD),
        "table_measured": LogVectorOutput(table.GetOutputPort(TF.POSITION_MEASURED), builder, LOG_PERIOD),
        "progress": LogVectorOutput(planner.GetOutputPort("planner.progress"), builder, LOG_PERIOD),
    }
    for lg, name in ((loggers["state"], "log.state"), (loggers["table_measured"], "log.table"),
                     (loggers["progress"], "log.progress")):
        lg.set_name(name)

    visualizer = None
    if meshcat is not None:
        from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role

        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat, MeshcatVisualizerParams(role=Role.kIllustration, publish_period=1 / 30))
        # Look at the cell from the front-left, a little above the table.
        meshcat.SetCameraPose(camera_in_world=[1.25, -1.0, 0.85], target_in_world=[0.3, 0.0, 0.25])
    probe_sys = None
    if probe:
        from scancell.diagrams.probe import LaserProbeConfig, add_laser_probe

        # (issue 7) The probe acquires at the trigger's own period and phase; it reads
        # the measured table angle too, for the un-latched comparison.
        probe_sys = add_laser_probe(builder, plant, scene_graph, LaserProbeConfig(acquisition_period=trigger.period))
        builder.Connect(trigger.GetOutputPort("probe.trigger"), probe_sys.GetInputPort("probe.trigger"))
        builder.Connect(trigger.GetOutputPort("arm.position_latched"), probe_sys.GetInputPort("arm.position_latched"))
        builder.Connect(table.GetOutputPort(TF.POSITION_LATCHED), probe_sys.GetInputPort("table.position_latched"))
        builder.Connect(table.GetOutputPort(TF.POSITION_MEASURED), probe_sys.GetInputPort("table.position_measured"))

    diagram = builder.Build()
    diagram.set_name(f"scancell_{scenario.workpiece}")
    return CellDiagram(scenario=scenario, prepared=prepared, diagram=diagram, plant=plant, scene_graph=scene_graph,
                       instances=instances, table=table, planner=planner, arm=arm, trigger=trigger, loggers=loggers,
                       meshcat=meshcat, visualizer=visualizer, probe=probe_sys, q_index=q_index, table_q_index=tq)


def _zero_input(builder, port, size):
    from pydrake.systems.primitives import ConstantVectorSource

    src = builder.AddSystem(ConstantVectorSource(np.zeros(size)))
    builder.Connect(src.get_output_port(), port)


def initialize(cell: CellDiagram, context) -> None:
    """Start state: the arm on location 0, the table at theta0 (sim) -- the scan
    starts at once; a hardware table first turns to theta0."""
    plant_ctx = cell.plant.GetMyContextFromRoot(context)
    x = np.zeros(cell.plant.num_positions())
    x[cell.q_index] = cell.prepared.q0
    x[cell.table_q_index] = cell.prepared.theta0
    cell.plant.SetPositions(plant_ctx, x)
    if isinstance(cell.scenario.table, SimTable):
        cell.planner.begin_scanning(cell.planner.GetMyMutableContextFromRoot(context))

"""One builder function: a scenario in, the whole scanning-cell diagram out.

``build_diagram`` reads top to bottom, one ``add_*`` per part, like Drake's
``examples/hardware_sim``: LCM buses, plant, arm servo, table driver, planner, arm
follower, probe trigger, loggers, visualization, probe.  The table driver and the
planner are chosen by the type of their scenario config (``!SimTable`` /
``!SerialTable`` / ``!LcmTable``, ``!RayShooting``) through the registries
``TABLE_DRIVERS`` and ``PLANNERS``; every table driver exports the same ports
(``diagrams/table_contract.py``), every planner the same ``planner.*`` ports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.lcm import ApplyLcmBusConfig
from pydrake.systems.primitives import Adder, ConstantVectorSource, LogVectorOutput, MatrixGain

from scancell import units
from scancell.diagrams import table_contract as TC
from scancell.diagrams.scenario import LcmTable, OptimalPolicy, RayShooting, Scenario, SerialTable, SimTable
from scancell.hardware.table_params import ControllerParams, TableParams
from scancell.models import cell as C
from scancell.models.loader import add_scan_cell
from scancell.planning import kinematics as K

# The arm's position loop: natural frequency and damping of each joint's PD, gains
# from the mass-matrix diagonal (light wrist joints stay stable at a 1 ms step).
ARM_BANDWIDTH_HZ = 30.0
ARM_DAMPING = 1.0
# The arm follower's rate (IK + gravity per update; the servo holds between updates).
ARM_RATE_HZ = 100.0
# The plant's table joint held on the measured angle (hardware drivers only).
TABLE_HOLD_HZ = 20.0
LOG_PERIOD = 0.01
# Time the arm takes to move onto the next location after a pause (s).
RESUME_TIME = 1.0
# Time a pause gives the arm to take the probe out of the part's swept envelope
# before the table turns (the table braking to rest meanwhile; diagrams/arm_follower.py).
RETRACT_TIME = 1.0


@dataclass(frozen=True)
class CellIndices:
    """Where the cell's joints sit in the plant's state and actuation vectors."""

    arm_q: np.ndarray  # (6,) position index of joint1..joint6
    arm_v: np.ndarray  # (6,) index of their velocities in the full state x = [q, v]
    table_q: int  # position index of table_joint
    table_v: int  # its velocity's index in x
    n_state: int  # size of x
    arm_actuators: np.ndarray  # (6,) actuator index of each arm joint (transmission order)
    table_actuator: int
    n_actuators: int

    @classmethod
    def of(cls, plant) -> "CellIndices":
        nq = plant.num_positions()
        joint = plant.GetJointByName
        table = joint(C.TABLE_JOINT_NAME)
        return cls(
            arm_q=np.array([joint(n).position_start() for n in C.JOINT_NAMES]),
            arm_v=nq + np.array([joint(n).velocity_start() for n in C.JOINT_NAMES]),
            table_q=table.position_start(), table_v=nq + table.velocity_start(),
            n_state=plant.num_multibody_states(),
            arm_actuators=np.array([int(plant.GetJointActuatorByName(f"{n}_motor").index()) for n in C.JOINT_NAMES]),
            table_actuator=int(plant.GetJointActuatorByName(C.TABLE_MOTOR_NAME).index()),
            n_actuators=plant.num_actuators())


@dataclass
class PreparedScan:
    """What the diagram is built from: the path, its map, the start state."""

    path: object
    cmap: object
    theta0: float
    q0: np.ndarray
    # A whole-part scan (scan_plan: !WholePart): the pass of each location (-1: a
    # transfer), the pass names, the pass locations left out (by name); None / {} for one path.
    labels: np.ndarray | None = None
    pass_names: list | None = None
    dropped: dict = field(default_factory=dict)


@dataclass
class CellDiagram:
    scenario: Scenario
    prepared: PreparedScan
    diagram: object
    plant: object
    scene_graph: object
    instances: object
    indices: CellIndices
    table: object
    planner: object
    arm: object
    trigger: object
    loggers: dict = field(default_factory=dict)
    meshcat: object = None
    visualizer: object = None
    probe: object = None

    @property
    def q_index(self) -> np.ndarray:
        return self.indices.arm_q

    @property
    def table_q_index(self) -> int:
        return self.indices.table_q


@dataclass
class _Parts:
    """What the add_* steps share while the diagram is built."""

    builder: DiagramBuilder
    scenario: Scenario
    prepared: PreparedScan
    plant: object = None
    scene_graph: object = None
    instances: object = None
    idx: CellIndices = None
    lcm_buses: object = None
    servo_desired: object = None  # input: the arm's desired state
    feedforward: object = None  # inputs: 0 = arm gravity, 1 = table torque
    gravity: object = None


# ---------------------------------------------------------------- before the diagram


def scan_plan_of(scenario: Scenario, step_mm: float | None = None):
    """The passes of a whole-part scenario (``scan_plan: !WholePart``):
    ``scanning.passes.propose_passes`` for its workpiece, stand-off and dt, ``step_mm``
    (default the scenario's) apart along a pass; None for a one-path scenario."""
    if not scenario.whole_part:
        return None
    from scancell.scanning.passes import propose_passes

    step = units.mm_to_m(step_mm or scenario.scan_plan.step_mm)
    return propose_passes(scenario.workpiece, standoff=scenario.standoff, dt=scenario.dt_s, step=step)


def scan_path_of(scenario: Scenario):
    """The scenario's scan path (first N): a whole-part scenario's passes joined by
    transfers (``scanning.passes.join``), else its file, else its predefined pattern."""
    from scancell.planning.scan_paths import load_or_make_path

    if scenario.whole_part:
        from scancell.scanning.passes import join

        path, _ = join(scan_plan_of(scenario), scenario.cell_layout)
        if scenario.max_locations:
            path = replace(path, X_TP=path.X_TP[:scenario.max_locations])
    else:
        path = load_or_make_path(path_file=scenario.path_file or None, workpiece=scenario.workpiece,
                                 pattern=scenario.pattern or None, standoff=scenario.standoff, dt=scenario.dt_s,
                                 max_locations=scenario.max_locations or None)
    # A path made in the part frame, placed where the part sits on the table.
    return path.placed(scenario.cell_layout)


def prepare_scan(scenario: Scenario, progress: bool = False) -> PreparedScan:
    """The scan path, its configuration map and the start state (table angle, arm q).
    A whole-part scenario: its passes joined, mapped as one (``diagrams.scanning.map_plan``:
    pass locations no table angle reaches are left out)."""
    from scancell.planning.configuration_map import build_configuration_map
    from scancell.planning.value import ValueParams

    layout = scenario.cell_layout
    labels = names = None
    dropped = {}
    if scenario.whole_part:
        from scancell.diagrams.scanning import map_plan

        mapped = map_plan(scan_plan_of(scenario), n_angles=scenario.map_angles, flags=scenario.flags,
                          progress=progress, layout=layout, max_locations=scenario.max_locations)
        path, cmap, labels, names, dropped = mapped.path, mapped.cmap, mapped.labels, mapped.plan.names, mapped.dropped
        if len(path) < 2:
            raise ValueError("a scan needs at least 2 locations")
    else:
        path = scan_path_of(scenario)
        if len(path) < 2:
            raise ValueError("a scan needs at least 2 locations")
        cmap = build_configuration_map(path, workpiece=scenario.workpiece, layout=layout,
                                       params=ValueParams.required(scenario.flags), n_angles=scenario.map_angles,
                                       progress=progress)
    theta0 = cmap.brightest_angle(0) if scenario.start_angle is None else float(scenario.start_angle)
    if not cmap.inrange(theta0, 0):
        raise ValueError(f"start angle {units.rad_to_deg(theta0):.1f} deg is on a black cell of location 0: "
                         "the arm cannot reach the first location there")
    q, valid = K.ik(K.flange_target(path.X_TP[0], theta0, layout))
    flags = K.ConfigFlags.parse(scenario.flags)
    if not valid[flags.branch]:
        raise ValueError(f"no IK solution with {flags} for the first location at the start angle")
    return PreparedScan(path=path, cmap=cmap, theta0=theta0, q0=q[flags.branch], labels=labels, pass_names=names,
                        dropped=dropped)


class GravityModel:
    """Gravity torques of the arm joints, from a plant of the cell (no workpiece: the
    workpiece does not load the arm)."""

    def __init__(self, layout: C.CellLayout = C.DEFAULT_LAYOUT):
        from scancell.models.loader import make_cell_plant

        self.plant, _, _, _ = make_cell_plant(workpiece=None, layout=layout)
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


# ---------------------------------------------------------------------- the parts


def add_lcm_buses(p: _Parts) -> None:
    """The LCM buses the scenario uses (only those: a sim run opens no socket)."""
    used = {p.scenario.visualization.lcm_bus}
    if isinstance(p.scenario.table, LcmTable):
        used.add(p.scenario.table.lcm_bus)
    p.lcm_buses = ApplyLcmBusConfig({k: v for k, v in p.scenario.lcm_buses.items() if k in used}, p.builder)


def add_plant(p: _Parts) -> None:
    """Arm + probe + table + workpiece, discrete (scenario.plant_config)."""
    p.plant, p.scene_graph = AddMultibodyPlant(p.scenario.plant_config, p.builder)
    # Nothing in the cell may touch: the configuration map keeps the plan clear, and
    # the executed trajectory is checked for clearance afterwards with SceneGraph
    # distance queries on the cell's collision geometry (simulate.check_trajectory,
    # its own plant).  This plant has no collision geometry (visual geometry only), so
    # its step does no contact search and asks SceneGraph for nothing: geometry poses
    # (and the probe renderer's) are updated only when the probe renders.
    p.instances = add_scan_cell(p.plant, workpiece=p.scenario.workpiece, layout=p.scenario.cell_layout,
                                collision=False)
    p.plant.Finalize()
    p.idx = CellIndices.of(p.plant)


def add_arm_servo(p: _Parts) -> None:
    """Explicit joint PD + feedforward from Drake primitives: u = K (x_d - x) + ff."""
    idx, b = p.idx, p.builder
    p.gravity = GravityModel(p.scenario.cell_layout)
    kp, kd = p.gravity.servo_gains(p.prepared.q0)
    gains = np.zeros((idx.n_actuators, idx.n_state))
    gains[idx.arm_actuators, idx.arm_q] = kp
    gains[idx.arm_actuators, idx.arm_v] = kd
    if not isinstance(p.scenario.table, SimTable):
        # A real table moves the plant's table: hold its joint on the measured angle.
        j = TableParams().reflected_inertia
        w = 2 * math.pi * TABLE_HOLD_HZ
        gains[idx.table_actuator, idx.table_q], gains[idx.table_actuator, idx.table_v] = j * w * w, 2 * j * w
    p.servo_desired = b.AddNamedSystem("servo_desired", MatrixGain(gains))
    servo_state = b.AddNamedSystem("servo_state", MatrixGain(-gains))
    u_sum = b.AddNamedSystem("actuation", Adder(3, idx.n_actuators))
    p.feedforward = b.AddNamedSystem("feedforward", Adder(2, idx.n_actuators))
    b.Connect(p.plant.get_state_output_port(), servo_state.get_input_port())
    b.Connect(p.servo_desired.get_output_port(), u_sum.get_input_port(0))
    b.Connect(servo_state.get_output_port(), u_sum.get_input_port(1))
    b.Connect(p.feedforward.get_output_port(), u_sum.get_input_port(2))
    b.Connect(u_sum.get_output_port(), p.plant.get_actuation_input_port(p.instances.cell))


# Table drivers by config type: f(parts, config, client_factory) -> system with the
# table.* ports (table_contract), connected to the plant as that driver needs.
TABLE_DRIVERS: dict = {}
# Planners by config type: f(parts, config) -> system with table.command,
# planner.progress, planner.plan, planner.phase outputs.
PLANNERS: dict = {}


def table_driver(config_type):
    def register(f):
        TABLE_DRIVERS[config_type] = f
        return f
    return register


def planner_factory(config_type):
    def register(f):
        PLANNERS[config_type] = f
        return f
    return register


@table_driver(SimTable)
def _sim_table(p: _Parts, config: SimTable, client_factory=None):
    """The firmware on the plant's table joint: its torque into the table actuator."""
    params = TableParams(controller=ControllerParams(loop_hz=config.loop_hz))
    idx = p.idx
    if config.firmware == "avr":
        from scancell.diagrams.avr_table_firmware import AvrTableFirmwareSystem as System
    else:
        from scancell.diagrams.table_firmware import TableFirmwareSystem as System
    table = p.builder.AddNamedSystem("table", System(idx.table_q, idx.table_v, idx.n_state, p.prepared.theta0, params))
    p.builder.Connect(p.plant.get_state_output_port(), table.GetInputPort("table.joint_state"))
    to_u = np.zeros((idx.n_actuators, 1))
    to_u[idx.table_actuator, 0] = 1.0
    gain = p.builder.AddNamedSystem("table_actuation", MatrixGain(to_u))
    p.builder.Connect(table.GetOutputPort("table.actuation"), gain.get_input_port())
    p.builder.Connect(gain.get_output_port(), p.feedforward.get_input_port(1))
    return table


@table_driver(SerialTable)
def _serial_table(p: _Parts, config: SerialTable, client_factory=None):
    """A table over serial; the plant's table joint is PD-held on the measured angle."""
    from scancell.diagrams.serial_table import SerialTableSystem

    table = p.builder.AddNamedSystem("table", SerialTableSystem(config, client_factory=client_factory))
    _zero_input(p.builder, p.feedforward.get_input_port(1), p.idx.n_actuators)
    return table


@table_driver(LcmTable)
def _lcm_table(p: _Parts, config: LcmTable, client_factory=None):
    """A table behind table-bridge, on the scenario's LCM bus (owned by the diagram)."""
    from scancell.diagrams.lcm_table import add_lcm_table

    url = p.scenario.lcm_buses[config.lcm_bus].lcm_url
    table = add_lcm_table(p.builder, config, lcm=p.lcm_buses.Find("table", config.lcm_bus),
                          where=f"bus {config.lcm_bus!r} ({url})")
    _zero_input(p.builder, p.feedforward.get_input_port(1), p.idx.n_actuators)
    return table


def add_table_driver(p: _Parts, client_factory=None):
    config = p.scenario.table
    try:
        make = TABLE_DRIVERS[type(config)]
    except KeyError:
        raise ValueError(f"table: no driver for !{type(config).__name__}") from None
    return make(p, config, client_factory)


@planner_factory(RayShooting)
def _ray_shooting(p: _Parts, config: RayShooting):
    from scancell.diagrams.planner_system import RayShootingPlannerSystem
    from scancell.planning.ray_shooting import RayShootingStepper

    stepper = RayShootingStepper(p.prepared.cmap, p.scenario.table_limits, params=config.params())
    return p.builder.AddNamedSystem("planner", RayShootingPlannerSystem(stepper, p.prepared.theta0, RESUME_TIME,
                                                                                RETRACT_TIME))


@planner_factory(OptimalPolicy)
def _optimal_policy(p: _Parts, config: OptimalPolicy):
    from scancell.diagrams.policy_planner_system import OptimalPolicyPlannerSystem
    from scancell.planning.optimal_policy import OptimalPolicyStepper

    reference = None
    if config.follow_optimum:  # the refined offline optimum from the scan's start (at rest)
        from scancell.planning.optimal import plan_optimal

        reference = plan_optimal(p.prepared.cmap, p.prepared.theta0, 0.0, p.scenario.table_limits)
    stepper = OptimalPolicyStepper(p.prepared.cmap, p.scenario.table_limits, params=config.params(),
                                   reference=reference)
    return p.builder.AddNamedSystem("planner", OptimalPolicyPlannerSystem(stepper, p.prepared.theta0, RESUME_TIME,
                                                                                  RETRACT_TIME))


def add_planner(p: _Parts, table):
    config = p.scenario.planner
    try:
        make = PLANNERS[type(config)]
    except KeyError:
        raise ValueError(f"planner: no planner for !{type(config).__name__}") from None
    planner = make(p, config)
    b = p.builder
    b.Connect(planner.GetOutputPort(TC.COMMAND), table.GetInputPort(TC.COMMAND))
    for name in (TC.POSITION_MEASURED, TC.VELOCITY_MEASURED):
        b.Connect(table.GetOutputPort(name), planner.GetInputPort(name))
    return planner


def add_arm_follower(p: _Parts, table, planner):
    from scancell.diagrams.arm_follower import ArmFollower
    from scancell.scanning.passes import swept_envelope

    arm = p.builder.AddNamedSystem("arm", ArmFollower(
        p.prepared.path, p.scenario.flags, p.prepared.q0, p.prepared.path.dt, indices=p.idx, rate_hz=ARM_RATE_HZ,
        cell_layout=p.scenario.cell_layout, resume_time=RESUME_TIME, gravity=p.gravity,
        envelope=swept_envelope(p.scenario.workpiece, p.scenario.cell_layout), retract_time=RETRACT_TIME))
    b = p.builder
    b.Connect(table.GetOutputPort(TC.POSITION_MEASURED), arm.GetInputPort(TC.POSITION_MEASURED))
    b.Connect(planner.GetOutputPort("planner.progress"), arm.GetInputPort("planner.progress"))
    b.Connect(arm.GetOutputPort("arm.desired_state"), p.servo_desired.get_input_port())
    b.Connect(arm.GetOutputPort("arm.feedforward"), p.feedforward.get_input_port(0))
    return arm


def add_probe_trigger(p: _Parts, table):
    from scancell.diagrams.probe_trigger import ProbeTrigger

    trigger = p.builder.AddNamedSystem("trigger", ProbeTrigger(p.scenario.trigger_hz, p.idx.arm_q, p.idx.n_state,
                                                               p.prepared.q0))
    p.builder.Connect(trigger.GetOutputPort("probe.trigger"), table.GetInputPort(TC.TRIGGER))
    p.builder.Connect(p.plant.get_state_output_port(), trigger.GetInputPort("arm.state"))
    return trigger


def add_loggers(p: _Parts, table, planner) -> dict:
    b = p.builder
    loggers = {
        "state": LogVectorOutput(p.plant.get_state_output_port(), b, LOG_PERIOD),
        "table_measured": LogVectorOutput(table.GetOutputPort(TC.POSITION_MEASURED), b, LOG_PERIOD),
        "phase": LogVectorOutput(planner.GetOutputPort("planner.phase"), b, LOG_PERIOD),
    }
    for key, lg in loggers.items():
        lg.set_name(f"log.{key}")
    return loggers


def add_visualization(p: _Parts, meshcat):
    """Meshcat (illustration geometry) per scenario.visualization, when one is served."""
    if meshcat is None:
        return None
    from pydrake.geometry import MeshcatVisualizer
    from pydrake.visualization import ApplyVisualizationConfig

    ApplyVisualizationConfig(p.scenario.visualization, p.builder, p.lcm_buses, p.plant, p.scene_graph, meshcat)
    from scancell.diagrams.scan_visualizer import frame_cell

    frame_cell(meshcat, p.scenario.cell_layout)  # the camera on the cell, filling the view
    visualizers = [s for s in p.builder.GetSystems() if isinstance(s, MeshcatVisualizer)]
    return visualizers[0] if visualizers else None


def add_scan_visualization(p: _Parts, meshcat, table, planner, probe=None):
    """The scan in Meshcat beside the cell (diagrams/scan_visualizer.py), when one is served."""
    if meshcat is None:
        return None
    from scancell.diagrams.scan_visualizer import add_scan_visualizer

    return add_scan_visualizer(p.builder, meshcat, p.plant, p.prepared.path, p.idx.arm_q, table, planner, probe,
                               layout=p.scenario.cell_layout, publish_period=p.scenario.visualization.publish_period)


def add_probe(p: _Parts, table, trigger):
    """The simulated laser probe, acquiring at the trigger's own period and phase; it
    reads the measured table angle too, for the un-latched comparison."""
    from scancell.diagrams.probe import LaserProbeConfig, add_laser_probe

    probe = add_laser_probe(p.builder, p.plant, p.scene_graph, LaserProbeConfig(acquisition_period=trigger.period))
    b = p.builder
    b.Connect(trigger.GetOutputPort("probe.trigger"), probe.GetInputPort("probe.trigger"))
    b.Connect(trigger.GetOutputPort("arm.position_latched"), probe.GetInputPort("arm.position_latched"))
    b.Connect(table.GetOutputPort(TC.POSITION_LATCHED), probe.GetInputPort(TC.POSITION_LATCHED))
    b.Connect(table.GetOutputPort(TC.POSITION_MEASURED), probe.GetInputPort(TC.POSITION_MEASURED))
    return probe


# ------------------------------------------------------------------------ the builder


def build_diagram(scenario: Scenario, prepared: PreparedScan | None = None, meshcat=None, probe: bool = False,
                  progress: bool = False, client_factory=None) -> CellDiagram:
    """The whole diagram for a scenario (see the module docstring).

    ``client_factory(url, timeout)`` makes the serial client (default
    ``RotaryTableClient``); a missing device fails here, before any motion.
    """
    prepared = prepared or prepare_scan(scenario, progress=progress)
    p = _Parts(DiagramBuilder(), scenario, prepared)
    add_lcm_buses(p)  # LCM interfaces the scenario uses, owned by the diagram
    add_plant(p)  # arm + probe + table + workpiece, no contact search
    add_arm_servo(p)  # joint PD + gravity feedforward (and a PD-held table for hardware)
    table = add_table_driver(p, client_factory)  # sim firmware, serial or LCM: same table.* ports
    planner = add_planner(p, table)  # the online table planner, one step per scan dt
    arm = add_arm_follower(p, table, planner)  # IK of the path at the measured table angle
    trigger = add_probe_trigger(p, table)  # the sync trigger and the arm latch
    loggers = add_loggers(p, table, planner)  # state, measured table angle, planner phase
    visualizer = add_visualization(p, meshcat)  # Meshcat, when one is served
    probe_sys = add_probe(p, table, trigger) if probe else None  # the laser probe (scan runs)
    add_scan_visualization(p, meshcat, table, planner, probe_sys)  # path, laser, cloud, table angles
    diagram = p.builder.Build()
    diagram.set_name(f"scancell_{scenario.workpiece}")
    return CellDiagram(scenario=scenario, prepared=prepared, diagram=diagram, plant=p.plant,
                       scene_graph=p.scene_graph, instances=p.instances, indices=p.idx, table=table,
                       planner=planner, arm=arm, trigger=trigger, loggers=loggers, meshcat=meshcat,
                       visualizer=visualizer, probe=probe_sys)


def _zero_input(builder, port, size):
    src = builder.AddSystem(ConstantVectorSource(np.zeros(size)))
    builder.Connect(src.get_output_port(), port)


def initialize(cell: CellDiagram, context) -> None:
    """Start state: the arm on location 0, the table at theta0 (sim) -- the scan
    starts at once; a hardware table first turns to theta0."""
    plant_ctx = cell.plant.GetMyContextFromRoot(context)
    x = np.zeros(cell.plant.num_positions())
    x[cell.indices.arm_q] = cell.prepared.q0
    x[cell.indices.table_q] = cell.prepared.theta0
    cell.plant.SetPositions(plant_ctx, x)
    if isinstance(cell.scenario.table, SimTable):
        cell.planner.begin_scanning(cell.planner.GetMyMutableContextFromRoot(context))

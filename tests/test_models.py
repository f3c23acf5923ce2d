"""The Drake model of the cell agrees with the numbers and the DH kinematics."""

import numpy as np
import pytest

from scancell.models import cell as C
from scancell.models import generate
from scancell.models.loader import make_cell_plant
from scancell.planning import kinematics as K


@pytest.fixture(scope="module")
def cell():
    plant, scene_graph, diagram, inst = make_cell_plant("cylinder")
    ctx = diagram.CreateDefaultContext()
    return plant, scene_graph, diagram, inst, ctx


def test_committed_urdf_files_are_generated_from_cell_numbers():
    for path, text in generate.generated_files().items():
        assert path.read_text() == text, f"{path} is stale: run python -m scancell.models.generate"


def _arm_positions(plant, q, theta=0.0):
    x = np.zeros(plant.num_positions())
    for i, name in enumerate(C.JOINT_NAMES):
        x[plant.GetJointByName(name).position_start()] = q[i]
    x[plant.GetJointByName("table_joint").position_start()] = theta
    return x


def test_plant_flange_equals_dh_fk_for_1000_random_configurations(cell):
    plant, _, diagram, _, ctx = cell
    pc = plant.GetMyContextFromRoot(ctx)
    rng = np.random.default_rng(1)
    q = rng.uniform(C.JOINT_LOWER, C.JOINT_UPPER, size=(1000, 6))
    X_dh = K.fk(q)
    flange, world = plant.GetFrameByName("flange"), plant.world_frame()
    worst_p = worst_r = 0.0
    for k in range(len(q)):
        plant.SetPositions(pc, _arm_positions(plant, q[k]))
        X = plant.CalcRelativeTransform(pc, world, flange).GetAsMatrix4()
        worst_p = max(worst_p, np.abs(X[:3, 3] - X_dh[k, :3, 3]).max())
        worst_r = max(worst_r, np.abs(X[:3, :3] - X_dh[k, :3, :3]).max())
    assert worst_p <= 1e-12 and worst_r <= 1e-12, (worst_p, worst_r)


def test_probe_and_table_top_frames_match_kinematics_composition(cell):
    plant, _, _, _, ctx = cell
    pc = plant.GetMyContextFromRoot(ctx)
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = rng.uniform(C.JOINT_LOWER, C.JOINT_UPPER)
        theta = rng.uniform(-7, 7)
        plant.SetPositions(pc, _arm_positions(plant, q, theta))
        X_WP = plant.CalcRelativeTransform(pc, plant.world_frame(), plant.GetFrameByName("probe")).GetAsMatrix4()
        X_WT = plant.CalcRelativeTransform(pc, plant.world_frame(), plant.GetFrameByName("table_top")).GetAsMatrix4()
        np.testing.assert_allclose(X_WP, K.probe_pose(q), atol=1e-12)
        np.testing.assert_allclose(X_WT, K.X_WT(theta), atol=1e-12)
        # The 7-DOF composition: the flange target for the probe's pose in T is q's flange.
        X_TP = np.linalg.inv(X_WT) @ X_WP
        np.testing.assert_allclose(K.flange_target(X_TP, theta), K.fk(q), atol=1e-12)


def test_model_has_limits_actuators_gear_ratio_and_is_collision_free_at_ready(cell):
    plant, scene_graph, diagram, _, ctx = cell
    for i, name in enumerate(C.JOINT_NAMES):
        j = plant.GetJointByName(name)
        assert j.position_lower_limits()[0] == pytest.approx(C.JOINT_LOWER[i])
        assert j.position_upper_limits()[0] == pytest.approx(C.JOINT_UPPER[i])
        assert j.velocity_upper_limits()[0] == pytest.approx(C.JOINT_MAX_SPEED[i])
    table = plant.GetJointByName("table_joint")
    assert np.isinf(table.position_upper_limits()[0])  # continuous: wraps
    assert plant.num_actuators() == 7
    motor = plant.GetJointActuatorByName("table_motor")
    assert motor.default_gear_ratio() == C.TABLE_GEAR_RATIO
    assert motor.default_rotor_inertia() == C.TABLE_ROTOR_INERTIA
    pc = plant.GetMyContextFromRoot(ctx)
    plant.SetPositions(pc, _arm_positions(plant, np.deg2rad([0, -90, 180, 0, 45, 0])))
    qo = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(ctx))
    assert qo.ComputePointPairPenetration() == []


def test_arm_folded_into_table_collides(cell):
    plant, scene_graph, diagram, _, ctx = cell
    pc = plant.GetMyContextFromRoot(ctx)
    # Reach forward and down: the probe goes into the table / workpiece.
    plant.SetPositions(pc, _arm_positions(plant, np.deg2rad([0, 20, 160, 0, 60, 0])))
    qo = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(ctx))
    assert len(qo.ComputePointPairPenetration()) > 0


def test_every_workpiece_loads_and_sits_on_the_table():
    for name in C.WORKPIECES:
        plant, sg, diagram, inst = make_cell_plant(name)
        ctx = diagram.CreateDefaultContext()
        pc = plant.GetMyContextFromRoot(ctx)
        X = plant.CalcRelativeTransform(pc, plant.GetFrameByName("table_top"), plant.GetFrameByName("workpiece", inst.workpiece))
        np.testing.assert_allclose(X.GetAsMatrix4(), np.eye(4), atol=1e-15)


def test_unknown_workpiece_and_bad_layout_raise_clear_errors():
    with pytest.raises(ValueError, match="unknown workpiece"):
        make_cell_plant("teapot")
    with pytest.raises(ValueError, match="table_radius"):
        C.CellLayout(table_radius=-1.0)


def test_non_default_layout_moves_the_table():
    layout = C.CellLayout(table_xy=(0.5, 0.1), table_top_z=0.12)
    plant, _, diagram, _ = make_cell_plant("sphere", layout=layout)
    pc = plant.GetMyContextFromRoot(diagram.CreateDefaultContext())
    X = plant.CalcRelativeTransform(pc, plant.world_frame(), plant.GetFrameByName("table_top")).GetAsMatrix4()
    np.testing.assert_allclose(X, K.X_WT(0.0, layout), atol=1e-15)


# -- the URDF as ROS tools read it -----------------------------------------------------
ROS_FRAMES = ("base_link", "base", "link1", "link2", "link3", "link4", "link5", "link6",
              "flange", "tool0", "probe_body", "probe", "table_base", "table_disc", "table_top")


def test_urdf_loads_in_urdfdom_py_as_one_tree_with_the_ros_frames():
    """urdf_parser_py (ROS's urdfdom_py) parses the committed file: one root (world),
    every named frame a link, the 7 joints the controller and the table move."""
    from urdf_parser_py.urdf import URDF

    robot = URDF.from_xml_string((generate.MODELS_DIR / "scan_cell.urdf").read_bytes())
    assert robot.get_root() == "world"
    links = {link.name for link in robot.links}
    assert set(ROS_FRAMES) <= links
    moving = [j.name for j in robot.joints if j.type != "fixed"]
    assert moving == [*C.JOINT_NAMES, "table_joint"]
    # Every link is reachable from world (a single tree, nothing dangling).
    for name in ROS_FRAMES:
        assert robot.get_chain("world", name, joints=False)[0] == "world"


def test_a_non_drake_urdf_parser_finds_the_frames_at_drakes_poses(cell):
    """yourdfpy's forward kinematics of the committed URDF equals Drake's for every
    named frame, at random arm and table configurations (<= 1e-12)."""
    import yourdfpy

    robot = yourdfpy.URDF.load(str(generate.MODELS_DIR / "scan_cell.urdf"), build_scene_graph=True,
                               load_meshes=False, build_collision_scene_graph=False)
    plant, _, _, _, ctx = cell
    pc = plant.GetMyContextFromRoot(ctx)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(10):
        q = rng.uniform(C.JOINT_LOWER, C.JOINT_UPPER)
        theta = rng.uniform(-7, 7)
        robot.update_cfg({**dict(zip(C.JOINT_NAMES, q)), "table_joint": theta})
        plant.SetPositions(pc, _arm_positions(plant, q, theta))
        for name in ROS_FRAMES:
            X_drake = plant.CalcRelativeTransform(pc, plant.world_frame(), plant.GetFrameByName(name)).GetAsMatrix4()
            X_ros = robot.get_transform(name, "world")
            worst = max(worst, np.abs(X_ros - X_drake).max())
    assert worst <= 1e-12, worst
    # The ROS-I frames mean what docs/cell.md says: base = W, tool0 = flange.
    robot.update_cfg({**dict(zip(C.JOINT_NAMES, q)), "table_joint": theta})
    np.testing.assert_allclose(robot.get_transform("base", "world"), np.eye(4), atol=1e-15)
    np.testing.assert_allclose(robot.get_transform("tool0", "world"), K.fk(q), atol=1e-12)


@pytest.mark.parametrize("workpiece", ["cylinder", "mold"])
def test_cell_without_collision_has_the_same_bodies_and_visuals_and_no_collision_geometry(workpiece):
    # The scan diagram's plant (builder.add_plant): visual geometry only, so its step
    # asks SceneGraph for nothing; bodies, masses and every visual stay the same.
    from pydrake.geometry import Role
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from scancell.models.loader import add_scan_cell

    def load(collision):
        plant, sg = AddMultibodyPlantSceneGraph(DiagramBuilder(), time_step=1e-3)
        add_scan_cell(plant, workpiece, collision=collision)
        plant.Finalize()
        insp = sg.model_inspector()
        visuals = sorted((insp.GetName(g), str(insp.GetShape(g))) for g in insp.GetAllGeometryIds(Role.kPerception))
        from pydrake.multibody.tree import BodyIndex

        bodies = [(plant.get_body(BodyIndex(i)).name(), plant.get_body(BodyIndex(i)).default_mass())
                  for i in range(1, plant.num_bodies())]  # not the world (mass NaN)
        return plant.num_collision_geometries(), visuals, bodies

    n_full, visuals_full, bodies_full = load(True)
    n_none, visuals_none, bodies_none = load(False)
    assert n_full > 0 and n_none == 0
    assert visuals_none == visuals_full and len(visuals_full) > 10
    assert bodies_none == bodies_full

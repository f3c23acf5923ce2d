"""Adds the scan cell (arm, probe, rotary table) and a workpiece to a MultibodyPlant.

Every module that needs the cell in Drake calls ``add_scan_cell``; nothing else
parses the models.  Files are found through the ``scancell`` package
(``models/package.xml``), so ``package://scancell/...`` URIs work.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from pydrake.multibody.parsing import Parser
from pydrake.multibody.tree import ModelInstanceIndex

from scancell.models import cell as C
from scancell.models.generate import cell_urdf

MODELS_DIR = Path(__file__).resolve().parent
PACKAGE_XML = MODELS_DIR / "package.xml"
CELL_URL = "package://scancell/scan_cell.urdf"


def workpiece_url(name: str) -> str:
    C.workpiece(name)  # validates the name
    return f"package://scancell/workpieces/{name}.urdf"


@dataclass
class CellInstances:
    cell: ModelInstanceIndex
    workpiece: ModelInstanceIndex | None


def make_parser(plant) -> Parser:
    parser = Parser(plant)
    parser.package_map().AddPackageXml(str(PACKAGE_XML))
    parser.SetAutoRenaming(True)
    return parser


_COLLISION = re.compile(r"<collision\b.*?</collision>\s*", re.S)


def without_collision(urdf: str, package_dir: str = "") -> str:
    """URDF text without its ``<collision>`` elements; relative mesh file names become
    ``package://scancell/<package_dir>/...`` URIs (text is parsed without a file)."""
    text = _COLLISION.sub("", urdf)
    prefix = f"package://scancell/{package_dir + '/' if package_dir else ''}"
    return re.sub(r'filename="(?![a-z]+://)([^"]+)"', lambda m: f'filename="{prefix}{m.group(1)}"', text)


def add_scan_cell(plant, workpiece: str | None = "cylinder", layout: C.CellLayout = C.DEFAULT_LAYOUT,
                  parser: Parser | None = None, collision: bool = True) -> CellInstances:
    """Adds the cell and (unless ``workpiece`` is None) a workpiece welded to table_top
    at the layout's part setup ``X_TO`` (``CellLayout.part_xy``, ``part_yaw``).

    A non-default ``layout`` (from a scenario) is parsed from generated URDF text.
    ``collision=False`` registers no collision geometry (visual only): a plant that
    has none asks its SceneGraph nothing on a discrete step, where one with collision
    geometry updates every geometry pose on every step (the renderer's too, when the
    scene has one).  The plant is not finalized.
    """
    from pydrake.math import RigidTransform

    from scancell.planning.kinematics import X_TO

    parser = parser or make_parser(plant)
    if layout.without_part_setup() == C.DEFAULT_LAYOUT and collision:
        (cell,) = parser.AddModels(url=CELL_URL)
    else:
        text = cell_urdf(layout)
        (cell,) = parser.AddModelsFromString(text if collision else without_collision(text), "urdf")
    wp = None
    if workpiece is not None:
        if collision:
            (wp,) = parser.AddModels(url=workpiece_url(workpiece))
        else:
            text = (MODELS_DIR / "workpieces" / f"{C.workpiece(workpiece).name}.urdf").read_text()
            (wp,) = parser.AddModelsFromString(without_collision(text, "workpieces"), "urdf")
        plant.WeldFrames(plant.GetFrameByName("table_top", cell), plant.GetFrameByName("workpiece", wp),
                         RigidTransform(X_TO(layout)))
    return CellInstances(cell=cell, workpiece=wp)


def make_cell_plant(workpiece: str | None = "cylinder", layout: C.CellLayout = C.DEFAULT_LAYOUT, time_step: float = 0.0):
    """A finalized (plant, scene_graph, diagram, instances) for queries (FK, distances)."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=time_step)
    instances = add_scan_cell(plant, workpiece=workpiece, layout=layout)
    plant.Finalize()
    diagram = builder.Build()
    return plant, scene_graph, diagram, instances

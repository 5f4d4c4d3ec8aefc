"""The pick-and-place station: plant, controllers, cameras and perception in one Drake diagram.

``build_station(scenario)`` returns a :class:`Station` whose diagram exports stable port names:

inputs
    ``iiwa.position`` [7] commanded joint positions; ``wsg.position`` [1] finger separation [m];
    ``wsg.force_limit`` [1] grip force limit [N].
outputs
    ``iiwa.position_commanded`` [7], ``iiwa.position_measured`` [7], ``iiwa.velocity_estimated`` [7],
    ``iiwa.state_estimated`` [14], ``wsg.state_measured`` [2] (separation, rate), ``wsg.force_measured``
    [1], ``body_poses``, ``query_object``, ``contact_results``, ``plant_state``, ``scene_point_cloud``,
    and per camera ``NAME.rgb_image``, ``NAME.depth_image``, ``NAME.label_image``, ``NAME.point_cloud``.

Cameras render only when an image or cloud output is evaluated.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydrake.geometry import (
    AddContactMaterial,
    AddRigidHydroelasticProperties,
    Box,
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    ProximityProperties,
    RenderCameraCore,
    RenderEngineVtkParams,
    Role,
    SceneGraph,
)
from pydrake.manipulation import MakeMultibodyStateToWsgStateSystem, SchunkWsgPositionController
from pydrake.math import RigidTransform
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    Demultiplexer,
    PassThrough,
    StateInterpolatorWithDiscreteDerivative,
)
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from manip_system.core.config import ConfigError
from manip_system.sim import models, objects
from manip_system.sim.perception import CameraModel, ScenePerception
from manip_system.sim.scenario import CameraSpec, ObjectSpec, Scenario

#: Joint-space PID gains of the iiwa's inverse-dynamics position controller.
IIWA_KP, IIWA_KI, IIWA_KD = 100.0, 1.0, 20.0
#: WSG finger position gains [N/m, N·s/m]: stiff enough that closing on a 5 mm mug wall squeezes it
#: with about 10 N (Drake's default 200 N/m gives 1 N there).
WSG_KP, WSG_KD = 2000.0, 20.0
#: Scenario families that are clutter kinds of ``objects.ClutterItem``.
CLUTTER_KINDS = ("box", "can", "sphere")


@dataclass
class Station:
    """A built station: the diagram and handles into it.

    Attributes:
        diagram: the Drake diagram with the exported ports listed in this module's docstring.
        plant: the MultibodyPlant (table, robot, gripper, objects).
        scene_graph: its SceneGraph.
        robot: model instances of the iiwa and the WSG.
        objects: model instance of every scenario object, by name.
        object_models: the procedural object (parameters and semantic frames), by name.
        cameras: intrinsics and pose of each camera.
        perception: the ScenePerception system.
        scenario: what it was built from.
        meshcat: the Meshcat instance, when one was given.
    """

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    robot: Any
    objects: dict[str, ModelInstanceIndex]
    object_models: dict[str, Any]
    cameras: list[CameraModel]
    perception: ScenePerception | None
    scenario: Scenario
    meshcat: Meshcat | None = None
    visualizer: Any = None

    def port_names(self) -> tuple[list[str], list[str]]:
        """Names of the exported (input, output) ports."""
        d = self.diagram
        return (
            [d.get_input_port(i).get_name() for i in range(d.num_input_ports())],
            [d.get_output_port(i).get_name() for i in range(d.num_output_ports())],
        )


def camera_pose(spec: CameraSpec) -> np.ndarray:
    """X_WC of a camera at ``spec.position`` looking at ``spec.target`` (Drake: +z out, +y down)."""
    p = np.asarray(spec.position, dtype=float)
    z = np.asarray(spec.target, dtype=float) - p
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking straight down: pick world +x as image "up"
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    X = np.eye(4)
    X[:3, :3] = np.stack([x, y, z], axis=1)
    X[:3, 3] = p
    return X


def _add_table(plant: MultibodyPlant, scenario: Scenario) -> None:
    t = scenario.table
    X_WT = RigidTransform([t.center_xy[0], t.center_xy[1], t.top_z - t.size[2] / 2])
    props = ProximityProperties()
    AddContactMaterial(
        dissipation=2.0, friction=CoulombFriction(scenario.contact.friction, scenario.contact.friction), properties=props
    )
    AddRigidHydroelasticProperties(resolution_hint=0.1, properties=props)
    shape = Box(*t.size)
    world = plant.world_body()
    plant.RegisterCollisionGeometry(world, X_WT, shape, "table_collision", props)
    plant.RegisterVisualGeometry(world, X_WT, shape, "table_visual", np.array([0.62, 0.52, 0.42, 1.0]))


def make_object(spec: ObjectSpec, scenario: Scenario):
    """The object model of ``spec``: a procedural instance (family, seed, split, overrides) or a file."""
    if spec.family == "file":
        return objects.ModelFileObject(path=str(scenario.resolve_file(spec.file)))
    if spec.family in CLUTTER_KINDS:
        obj = objects.ClutterItem.sample(spec.seed, spec.split, kind=spec.family)
    elif spec.family in objects.FAMILIES:
        obj = objects.FAMILIES[spec.family].sample(spec.seed, spec.split)
    else:
        known = sorted(set(objects.FAMILIES) - {"clutter"} | set(CLUTTER_KINDS) | {"file"})
        raise ConfigError(f"object {spec.name!r}: unknown family {spec.family!r} (known: {', '.join(known)})")
    if spec.params:
        names = {f.name for f in dataclasses.fields(obj)}
        unknown = sorted(set(spec.params) - names)
        if unknown:
            raise ConfigError(f"object {spec.name!r}: unknown parameter {unknown[0]!r} for {spec.family}")
        obj = dataclasses.replace(obj, **spec.params)
    return obj


def _add_object(plant: MultibodyPlant, parser, spec: ObjectSpec, scenario: Scenario):
    """Add one scenario object; returns (model instance, object model)."""
    obj = make_object(spec, scenario)
    instance = obj.add_to_plant(plant, spec.name, parser=parser)
    body = plant.get_body(plant.GetBodyIndices(instance)[0])
    X_WO = RigidTransform(spec.pose.matrix())
    if spec.fixed:
        plant.WeldFrames(plant.world_frame(), body.body_frame(), X_WO)
    else:
        plant.SetDefaultFloatingBaseBodyPose(body, X_WO)
    return instance, obj


def _add_cameras(builder, scene_graph: SceneGraph, scenario: Scenario):
    if not scene_graph.HasRenderer("vtk"):
        scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    world_id = scene_graph.world_frame_id()
    sensors, cams = [], []
    for spec in scenario.cameras:
        info = CameraInfo(spec.width, spec.height, spec.fov_y)
        core = RenderCameraCore("vtk", info, ClippingRange(spec.near, spec.far), RigidTransform())
        color = ColorRenderCamera(core, False)
        depth = DepthRenderCamera(core, DepthRange(spec.near, spec.far))
        X_WC = camera_pose(spec)
        sensor = builder.AddNamedSystem(spec.name, RgbdSensor(world_id, RigidTransform(X_WC), color, depth))
        builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
        sensors.append(sensor)
        cams.append(CameraModel(spec.name, info, X_WC))
    return sensors, cams


def robot_render_labels(plant: MultibodyPlant, scene_graph: SceneGraph, instances) -> list[int]:
    """Render-label values of every perception geometry on the given model instances' bodies."""
    inspector = scene_graph.model_inspector()
    labels = set()
    for inst in instances:
        for bi in plant.GetBodyIndices(inst):
            frame_id = plant.GetBodyFrameIdIfExists(bi)
            if frame_id is None:
                continue
            for gid in inspector.GetGeometries(frame_id, Role.kPerception):
                props = inspector.GetPerceptionProperties(gid)
                if props.HasProperty("label", "id"):
                    labels.add(int(props.GetProperty("label", "id")))
    return sorted(labels)


def build_station(scenario: Scenario, *, meshcat: Meshcat | None = None, cameras: bool = True) -> Station:
    """Build the station diagram described by ``scenario``.

    Args:
        scenario: the scenario (see :mod:`manip_system.sim.scenario`).
        meshcat: when given, the scene is drawn there (illustration geometry).
        cameras: add the RGB-D cameras and perception (disable for pure physics tests).

    Returns:
        A :class:`Station`; call ``station.diagram.CreateDefaultContext()`` to simulate it.
    """
    builder = DiagramBuilder()
    c = scenario.contact
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=scenario.time_step,
            discrete_contact_approximation=c.approximation,
            contact_model=c.model,
        ),
        builder,
    )
    plant.set_name("plant")
    parser = models.make_parser(plant)
    robot = models.add_iiwa_and_wsg(plant, parser)
    _add_table(plant, scenario)
    instances, object_models = {}, {}
    for spec in scenario.objects:
        instances[spec.name], object_models[spec.name] = _add_object(plant, parser, spec, scenario)
    plant.Finalize()
    plant.SetDefaultPositions(robot.iiwa, np.asarray(scenario.q0))
    wsg_open = scenario.wsg_opening / 2
    plant.SetDefaultPositions(robot.wsg, np.array([-wsg_open, wsg_open]))

    # iiwa: inverse dynamics position control on a 7-DoF plant with the gripper welded.
    controller_plant = models.make_controller_plant()
    nq = controller_plant.num_positions()
    ctrl = builder.AddNamedSystem(
        "iiwa.controller",
        InverseDynamicsController(
            controller_plant, [IIWA_KP] * nq, [IIWA_KI] * nq, [IIWA_KD] * nq, has_reference_acceleration=False
        ),
    )
    builder.Connect(plant.get_state_output_port(robot.iiwa), ctrl.get_input_port_estimated_state())
    builder.Connect(ctrl.get_output_port_control(), plant.get_actuation_input_port(robot.iiwa))
    iiwa_cmd = builder.AddNamedSystem("iiwa.position_input", PassThrough(nq))
    interp = builder.AddNamedSystem(
        "iiwa.desired_state", StateInterpolatorWithDiscreteDerivative(nq, scenario.time_step, True)
    )
    builder.Connect(iiwa_cmd.get_output_port(), interp.get_input_port())
    builder.Connect(interp.get_output_port(), ctrl.get_input_port_desired_state())
    builder.ExportInput(iiwa_cmd.get_input_port(), "iiwa.position")
    builder.ExportOutput(iiwa_cmd.get_output_port(), "iiwa.position_commanded")
    demux = builder.AddNamedSystem("iiwa.state_demux", Demultiplexer([nq, nq]))
    builder.Connect(plant.get_state_output_port(robot.iiwa), demux.get_input_port())
    builder.ExportOutput(demux.get_output_port(0), "iiwa.position_measured")
    builder.ExportOutput(demux.get_output_port(1), "iiwa.velocity_estimated")
    builder.ExportOutput(plant.get_state_output_port(robot.iiwa), "iiwa.state_estimated")

    # WSG: Drake's position controller with a force limit.
    wsg_ctrl = builder.AddNamedSystem(
        "wsg.controller", SchunkWsgPositionController(kp_command=WSG_KP, kd_command=WSG_KD)
    )
    wsg_state = builder.AddNamedSystem("wsg.state_converter", MakeMultibodyStateToWsgStateSystem())
    builder.Connect(plant.get_state_output_port(robot.wsg), wsg_state.get_input_port())
    builder.Connect(plant.get_state_output_port(robot.wsg), wsg_ctrl.get_state_input_port())
    builder.Connect(wsg_ctrl.get_generalized_force_output_port(), plant.get_actuation_input_port(robot.wsg))
    builder.ExportInput(wsg_ctrl.get_desired_position_input_port(), "wsg.position")
    builder.ExportInput(wsg_ctrl.get_force_limit_input_port(), "wsg.force_limit")
    builder.ExportOutput(wsg_state.get_output_port(), "wsg.state_measured")
    builder.ExportOutput(wsg_ctrl.get_grip_force_output_port(), "wsg.force_measured")

    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")

    perception, cams = None, []
    if cameras and scenario.cameras:
        sensors, cams = _add_cameras(builder, scene_graph, scenario)
        labels = robot_render_labels(plant, scene_graph, [robot.iiwa, robot.wsg])
        gripper = robot_render_labels(plant, scene_graph, [robot.wsg])
        perception = builder.AddNamedSystem(
            "perception", ScenePerception(cams, labels, scenario.perception, gripper_labels=gripper)
        )
        for sensor, cam in zip(sensors, cams):
            n = cam.name
            builder.Connect(sensor.depth_image_32F_output_port(), perception.GetInputPort(f"{n}.depth_image"))
            builder.Connect(sensor.color_image_output_port(), perception.GetInputPort(f"{n}.rgb_image"))
            builder.Connect(sensor.label_image_output_port(), perception.GetInputPort(f"{n}.label_image"))
            builder.ExportOutput(sensor.color_image_output_port(), f"{n}.rgb_image")
            builder.ExportOutput(sensor.depth_image_32F_output_port(), f"{n}.depth_image")
            builder.ExportOutput(sensor.label_image_output_port(), f"{n}.label_image")
            builder.ExportOutput(perception.GetOutputPort(f"{n}.point_cloud"), f"{n}.point_cloud")
        builder.ExportOutput(perception.GetOutputPort("scene_point_cloud"), "scene_point_cloud")

    visualizer = None
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder, scene_graph, meshcat, MeshcatVisualizerParams(role=Role.kIllustration, prefix="station")
        )
    diagram = builder.Build()
    diagram.set_name(f"station[{scenario.name}]")
    return Station(
        diagram=diagram,
        plant=plant,
        scene_graph=scene_graph,
        robot=robot,
        objects=instances,
        object_models=object_models,
        cameras=cams,
        perception=perception,
        scenario=scenario,
        meshcat=meshcat,
        visualizer=visualizer,
    )

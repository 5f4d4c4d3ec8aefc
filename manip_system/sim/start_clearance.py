"""Whether the robot, in a scenario's start configuration, clears the scenario's objects.

A sampled support pose can put part of the support where the robot starts: in one of the 500
evaluation scenes (mug, all combined, seed 622) a raised, tilted hanger with a long peg had its peg
18.6 mm inside the gripper at the home configuration. Such a scene is not a task. The robot is
parsed once per process (about a second); each check registers the objects' primitive shapes in a
fresh context of that diagram and asks SceneGraph for the signed distances (milliseconds).
"""

from __future__ import annotations

import functools
from collections.abc import Iterable

import numpy as np
from pydrake.geometry import GeometryInstance, ProximityProperties
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from manip_system.sim import models
from manip_system.sim.scenario import ObjectSpec, Scenario


@functools.lru_cache(maxsize=4)
def _robot_at(q0: tuple[float, ...], wsg_opening: float):
    """A diagram of the iiwa and WSG alone, posed at ``q0`` with the fingers ``wsg_opening`` apart."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    robot = models.add_iiwa_and_wsg(plant, models.make_parser(plant))
    plant.Finalize()
    plant.SetDefaultPositions(robot.iiwa, np.asarray(q0))
    plant.SetDefaultPositions(robot.wsg, np.array([-wsg_opening / 2, wsg_opening / 2]))
    return builder.Build(), plant, scene_graph


def robot_start_contacts(scenario: Scenario, specs: Iterable[ObjectSpec], distance: float = 0.0) -> list[str]:
    """Names of the objects among ``specs`` that the robot at ``scenario.q0`` comes within
    ``distance`` [m] of (0: touches or penetrates), by their primitive parts at their poses.

    Objects without primitive parts (from model files) are not checked.
    """
    from manip_system.sim.station import make_object

    diagram, plant, scene_graph = _robot_at(tuple(float(q) for q in scenario.q0), float(scenario.wsg_opening))
    context = diagram.CreateDefaultContext()
    sg_context = scene_graph.GetMyMutableContextFromRoot(context)
    owner = {}
    for spec in specs:
        obj = make_object(spec, scenario)
        if not hasattr(obj, "parts"):
            continue
        X_WO = spec.pose.matrix()
        for part in obj.parts():
            instance = GeometryInstance(RigidTransform(X_WO @ part.X_OP), part.shape(), f"{spec.name}/{part.name}")
            instance.set_proximity_properties(ProximityProperties())
            gid = scene_graph.RegisterGeometry(sg_context, plant.get_source_id(), scene_graph.world_frame_id(),
                                               instance)
            owner[gid] = spec.name
    query = scene_graph.get_query_output_port().Eval(sg_context)
    hits = set()
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(distance):
        a, b = owner.get(pair.id_A), owner.get(pair.id_B)
        if (a is None) != (b is None):  # one object part and one robot geometry
            hits.add(a or b)
    return sorted(hits)


"""The pick-stage grasp cloud O_e: points on the WSG's own surfaces, in the gripper frame G.

It is computed from the gripper's collision boxes at a given finger opening, so it is the same for
every pick of a task (the reference method also conditions its pick model on a fixed gripper cloud).
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Box, Role, SceneGraph
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from manip_system.core.frames import X_BG
from manip_system.core.types import PointCloud
from manip_system.sim.conversions import to_matrix

#: Colour of the gripper's points (the WSG is dark grey).
GRIPPER_RGB = (0.3, 0.3, 0.32)


def _box_surface(size: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniform on the surface of an axis-aligned box of ``size`` centred at 0."""
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]])
    face = rng.choice(3, size=n, p=areas / areas.sum())
    p = (rng.uniform(size=(n, 3)) - 0.5) * size
    sign = rng.choice([-1.0, 1.0], size=n)
    p[np.arange(n), face] = sign * size[face] / 2
    return p


def gripper_cloud(
    plant: MultibodyPlant,
    scene_graph: SceneGraph,
    wsg: ModelInstanceIndex,
    opening: float,
    *,
    num_points: int = 400,
    seed: int = 0,
) -> PointCloud:
    """Points on the WSG's collision boxes with the fingers ``opening`` apart, in G.

    Args:
        plant: a finalized plant holding the WSG model instance ``wsg``.
        scene_graph: its SceneGraph.
        opening: finger separation [m].
        num_points: total points, spread over the boxes in proportion to their surface area.
        seed: fixes the sample.
    """
    context = plant.CreateDefaultContext()
    plant.GetJointByName("left_finger_sliding_joint", wsg).set_translation(context, -opening / 2)
    plant.GetJointByName("right_finger_sliding_joint", wsg).set_translation(context, opening / 2)
    inspector = scene_graph.model_inspector()
    X_WB = to_matrix(plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("body", wsg)))
    X_GW = np.linalg.inv(X_WB @ X_BG)
    boxes = []
    for bi in plant.GetBodyIndices(wsg):
        body = plant.get_body(bi)
        X_WBody = to_matrix(plant.EvalBodyPoseInWorld(context, body))
        for gid in inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(bi), Role.kProximity):
            shape = inspector.GetShape(gid)
            if isinstance(shape, Box):
                X_GS = X_GW @ X_WBody @ to_matrix(inspector.GetPoseInFrame(gid))
                boxes.append((np.array([shape.width(), shape.depth(), shape.height()]), X_GS))
    if not boxes:
        raise ValueError("the gripper has no box collision geometry to sample")
    rng = np.random.default_rng(seed)
    areas = np.array([2 * (s[0] * s[1] + s[1] * s[2] + s[0] * s[2]) for s, _ in boxes])
    counts = np.floor(num_points * areas / areas.sum()).astype(int)
    counts[np.argmax(areas)] += num_points - counts.sum()
    pts = [(_box_surface(s, k, rng) @ X[:3, :3].T + X[:3, 3]) for (s, X), k in zip(boxes, counts) if k > 0]
    xyz = np.concatenate(pts)
    return PointCloud(xyz, np.tile(GRIPPER_RGB, (len(xyz), 1)), "G")

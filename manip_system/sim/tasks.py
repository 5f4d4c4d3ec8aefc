"""Task scene distributions: where the task objects, targets and distractors go, per split.

``sample_task_scenario(task, seed, split)`` turns a task's base scenario (``diagrams/TASK.yaml``) into
one episode's scenario: object instances drawn from their family's seen or unseen parameter range,
object and target poses drawn from the split's ranges, and clutter distractors. The same seed gives
the same scenario. A raised or tilted support stands on a pedestal, static boxes welded to the world
that reach from the table top to the support's underside; a support pose that would meet the robot
where it starts is drawn again (:mod:`manip_system.sim.start_clearance`). ``object_file`` replaces
the task's grasped object with a model file (SDF, URDF, OBJ, ...).

Splits (as in the paper's Table 1):
- ``default``: the demonstration distribution;
- ``unseen_instances``: object parameters from the families' unseen ranges;
- ``unseen_poses``: object and target poses outside the demonstration ranges, including raised
  and tilted supports, each carried by a pedestal (see :func:`pedestal_geometry`);
- ``unseen_clutter``: distractors of kinds absent from the demonstrations;
- ``all_combined``: all three at once.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from manip_system.sim.scenario import ObjectSpec, Pose, Scenario, load_scenario

SPLITS = ("default", "unseen_instances", "unseen_poses", "unseen_clutter", "all_combined")
TASKS = ("mug_on_hanger", "bottle_on_tray")
#: The grasped object and the fixed target of each task (names in the task's scenario).
TASK_OBJECTS = {"mug_on_hanger": ("mug", "hanger"), "bottle_on_tray": ("bottle", "tray")}
#: WSG opening before a grasp [m]: a rim grasp keeps the inner finger clear of the mug's far wall.
GRASP_OPENING = {"mug_on_hanger": 0.07, "bottle_on_tray": 0.09}
#: Lift of every pick [m].
LIFT_HEIGHT = 0.15
#: Where G shows a held object to the cameras (world frame, metres): high above the middle of the
#: table, so the grasp-cloud crop holds nothing but the gripper and the object.
INSPECTION_POINT = (0.45, 0.0, 0.45)
#: Distractor kinds in demonstrations, and the kinds only the unseen-clutter split uses.
SEEN_CLUTTER = ("box", "can")
UNSEEN_CLUTTER = ("sphere",)
#: Colour of the pedestals under raised or tilted supports (slate blue; the table is (0.62, 0.52, 0.42)).
PEDESTAL_RGBA = (0.30, 0.36, 0.52, 1.0)
#: A tilted support is raised, where needed, so that its underside's lowest corner is this far above
#: the table [m]: it then rests on its pedestal, never partly inside the table.
MIN_SUPPORT_CLEARANCE = 0.01
#: How far the pedestal's cap and column stay inside the edges of the support's underside [m].
PEDESTAL_CAP_INSET, PEDESTAL_COLUMN_INSET = 0.008, 0.015
#: How deep the column's top reaches into the cap [m] (the boxes overlap, so there is no gap).
PEDESTAL_OVERLAP = 0.003
#: Below this height [m], a support that is not tilted stands on the table itself.
RAISED_THRESHOLD = 0.001
#: Tilts below this [rad] count as level (the column alone carries the support).
TILT_THRESHOLD = 1e-4
#: Gap between a model-file object's lowest point and the table when it is placed [m].
FILE_OBJECT_DROP = 0.001


@dataclass(frozen=True)
class PoseRange:
    """Uniform ranges of a planar pose: centre x, y [m], yaw [rad], plus height and tilt [m, rad]."""

    x: tuple[float, float]
    y: tuple[float, float]
    yaw: tuple[float, float]
    z: tuple[float, float] = (0.0, 0.0)
    tilt: float = 0.0

    def sample(self, rng: np.random.Generator) -> Pose:
        roll, pitch = rng.uniform(-self.tilt, self.tilt, size=2) if self.tilt > 0 else (0.0, 0.0)
        return Pose(
            xyz=(float(rng.uniform(*self.x)), float(rng.uniform(*self.y)), float(rng.uniform(*self.z))),
            rpy=(float(roll), float(pitch), float(rng.uniform(*self.yaw))),
        )


@dataclass(frozen=True)
class TaskLayout:
    """Where a task's grasped object and target go, in the demonstration and the unseen-pose splits."""

    object_default: PoseRange
    target_default: PoseRange
    object_unseen: PoseRange
    target_unseen: PoseRange


LAYOUTS = {
    # The hanger's peg points along its -x after the base yaw; a yaw near pi turns it to face the robot.
    "mug_on_hanger": TaskLayout(
        object_default=PoseRange(x=(0.48, 0.62), y=(-0.30, -0.16), yaw=(-np.pi, np.pi)),
        target_default=PoseRange(x=(0.58, 0.68), y=(0.16, 0.28), yaw=(np.pi - 0.35, np.pi + 0.35)),
        object_unseen=PoseRange(x=(0.40, 0.70), y=(-0.38, -0.10), yaw=(-np.pi, np.pi)),
        target_unseen=PoseRange(
            x=(0.55, 0.70), y=(0.12, 0.32), yaw=(np.pi - 0.6, np.pi + 0.6), z=(0.0, 0.08), tilt=0.15
        ),
    ),
    "bottle_on_tray": TaskLayout(
        object_default=PoseRange(x=(0.46, 0.60), y=(-0.30, -0.16), yaw=(-np.pi, np.pi)),
        target_default=PoseRange(x=(0.50, 0.62), y=(0.16, 0.28), yaw=(-0.3, 0.3)),
        object_unseen=PoseRange(x=(0.40, 0.68), y=(-0.38, -0.10), yaw=(-np.pi, np.pi)),
        target_unseen=PoseRange(x=(0.48, 0.66), y=(0.12, 0.32), yaw=(-0.8, 0.8), z=(0.0, 0.08), tilt=0.12),
    ),
}

#: Where distractors may go: the free table area between and beside the task objects.
CLUTTER_RANGE = PoseRange(x=(0.35, 0.75), y=(-0.42, 0.42), yaw=(-np.pi, np.pi))


def inspection_pose(X_WG: np.ndarray) -> np.ndarray:
    """The pose of G that shows a held object to the cameras: at :data:`INSPECTION_POINT`, pointing
    down, keeping the gripper's current heading about the vertical."""
    x = np.array([X_WG[0, 0], X_WG[1, 0], 0.0])
    x = x / np.linalg.norm(x) if np.linalg.norm(x) > 1e-6 else np.array([1.0, 0.0, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    X = np.eye(4)
    X[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    X[:3, 3] = INSPECTION_POINT
    return X


def _clearance_ok(p: np.ndarray, others: list[np.ndarray], min_distance: float) -> bool:
    return all(np.linalg.norm(p[:2] - q[:2]) >= min_distance for q in others)


# -- pedestals under raised and tilted supports ----------------------------------------------------
def support_half_extents(spec: ObjectSpec, scenario: Scenario) -> tuple[float, float]:
    """Half sizes (x, y) [m] of a support's underside: a rectangle centred on its object frame's
    origin, in O's xy plane (the hanger's base and the tray's plate both have O at the centre of
    their bottom face).

    Raises:
        ValueError: ``spec`` is not a hanger or a tray.
    """
    from manip_system.sim.objects import Hanger, Tray
    from manip_system.sim.station import make_object

    obj = make_object(spec, scenario)
    if isinstance(obj, Hanger):
        return obj.base_length / 2, obj.base_width / 2
    if isinstance(obj, Tray):
        return obj.length / 2, obj.width / 2
    raise ValueError(f"object {spec.name!r} ({spec.family}) is not a support (hanger or tray)")


#: Least gap [m] between a distractor's footprint and its support's (the tray or hanger base seen
#: from above, pedestal included). Drawn only 16 cm from the support's centre, a distractor could
#: start inside it: at bottle all-combined seed 616 a sphere sat wedged between the tray's plate,
#: two rims and the pedestal, and simulating it took 8 times as long as its neighbours' scenes.
CLUTTER_SUPPORT_GAP = 0.01


def support_footprint(spec: ObjectSpec, scenario: Scenario) -> np.ndarray:
    """``[4, 2]`` the corners (in order around it) of a support's underside projected on the table's
    plane (the pedestal under a raised support lies inside it)."""
    corners = _corners(support_half_extents(spec, scenario))[[0, 1, 3, 2]]
    X = spec.pose.matrix()
    return (corners @ X[:3, :3].T + X[:3, 3])[:, :2]


def footprint_distance(polygon: np.ndarray, p_xy) -> float:
    """Distance [m] from the point ``p_xy`` to the convex polygon ``[N, 2]`` (0 inside it)."""
    p = np.asarray(p_xy, dtype=np.float64)
    a, b = polygon, np.roll(polygon, -1, axis=0)
    edge, rel = b - a, p - a
    cross = edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0]
    if np.all(cross >= 0) or np.all(cross <= 0):
        return 0.0
    t = np.clip(np.einsum("ij,ij->i", rel, edge) / np.einsum("ij,ij->i", edge, edge), 0.0, 1.0)
    return float(np.min(np.linalg.norm(rel - t[:, None] * edge, axis=1)))


def clutter_radius(spec: ObjectSpec, scenario: Scenario) -> float:
    """Radius [m] of the circle about a distractor's origin that holds its footprint on the table."""
    from manip_system.sim.station import make_object

    return make_object(spec, scenario).footprint_radius


def _corners(half_xy: tuple[float, float], inset: float = 0.0) -> np.ndarray:
    """``[4, 3]`` corners (z = 0) of a rectangle of half sizes ``half_xy`` shrunk by ``inset``."""
    hx, hy = half_xy[0] - inset, half_xy[1] - inset
    return np.array([[sx * hx, sy * hy, 0.0] for sx in (-1, 1) for sy in (-1, 1)])


def _tilt(R_WO: np.ndarray) -> float:
    """Angle [rad] between a frame's +z and the world's +z."""
    return float(np.arccos(np.clip(R_WO[2, 2], -1.0, 1.0)))


def lift_above_table(pose: Pose, half_xy: tuple[float, float], table_top: float) -> Pose:
    """``pose`` of a support, raised if it is tilted and its underside's lowest corner lies less than
    :data:`MIN_SUPPORT_CLEARANCE` above the table (unchanged otherwise)."""
    X = pose.matrix()
    if _tilt(X[:3, :3]) < TILT_THRESHOLD:
        return pose
    lowest = float(np.min(_corners(half_xy) @ X[:3, :3].T[:, 2] + X[2, 3]))
    lift = table_top + MIN_SUPPORT_CLEARANCE - lowest
    if lift <= 0:
        return pose
    return Pose((pose.xyz[0], pose.xyz[1], pose.xyz[2] + lift), pose.rpy)


@dataclass(frozen=True)
class PedestalGeometry:
    """The static boxes that carry a raised or tilted support.

    A column stands on the table, upright and turned with the support's heading; under a tilted
    support a cap with the support's orientation lies on top of it, the cap's top face on the
    support's underside and the column's top :data:`PEDESTAL_OVERLAP` inside the cap. Under a level
    support the column alone reaches the underside.

    Attributes:
        X_W_column: ``[4, 4]`` pose of the centre of the column's bottom face (+z up).
        column_size: the column's (x, y, z) sizes [m].
        X_W_cap: ``[4, 4]`` pose of the centre of the cap's bottom face, axes of the support's O;
            None under a level support.
        cap_size: the cap's (x, y, z) sizes [m], or None.
    """

    X_W_column: np.ndarray
    column_size: tuple[float, float, float]
    X_W_cap: np.ndarray | None = None
    cap_size: tuple[float, float, float] | None = None


def pedestal_geometry(
    X_WO: np.ndarray, half_xy: tuple[float, float], table_top: float = 0.0
) -> PedestalGeometry | None:
    """The pedestal under a support whose underside is the rectangle ``half_xy`` in the xy plane of
    its frame O, or None when the support stands on the table (level and no higher than
    :data:`RAISED_THRESHOLD`).

    Args:
        X_WO: ``[4, 4]`` pose of the support's frame O in W.
        half_xy: half sizes (x, y) of the underside [m].
        table_top: height of the table's top face [m].

    Raises:
        ValueError: the underside is (partly) below the table top, or too small for the insets.
    """
    X_WO = np.asarray(X_WO, dtype=float)
    R, p = X_WO[:3, :3], X_WO[:3, 3]
    if min(half_xy) <= PEDESTAL_COLUMN_INSET + 0.005:
        raise ValueError(f"support underside {half_xy} m is too small for a pedestal")
    tilted = _tilt(R) >= TILT_THRESHOLD
    lowest = float(np.min((_corners(half_xy) @ R.T)[:, 2] + p[2])) - table_top
    if lowest < -1e-9:
        raise ValueError(f"support's underside reaches {-lowest * 1000:.1f} mm into the table")
    if not tilted and lowest <= RAISED_THRESHOLD:
        return None
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    c, s = np.cos(yaw), np.sin(yaw)
    X_W_column = np.eye(4)
    X_W_column[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    X_W_column[:3, 3] = (p[0], p[1], table_top)
    col_xy = 2 * (half_xy[0] - PEDESTAL_COLUMN_INSET), 2 * (half_xy[1] - PEDESTAL_COLUMN_INSET)
    if not tilted:
        return PedestalGeometry(X_W_column, (*col_xy, p[2] - table_top))
    # Column top corners, in W at the table's height; the underside plane over them.
    n = R[:, 2]
    top = _corners(half_xy, PEDESTAL_COLUMN_INSET) @ X_W_column[:3, :3].T + X_W_column[:3, 3]
    under_z = p[2] - ((top[:, 0] - p[0]) * n[0] + (top[:, 1] - p[1]) * n[1]) / n[2]
    height = float(under_z.min() - PEDESTAL_OVERLAP - table_top)
    if height <= 0:
        raise ValueError(f"support's underside is {lowest * 1000:.1f} mm above the table: no room for a column")
    top[:, 2] = table_top + height
    thickness = float(np.max(-(top - p) @ n) + PEDESTAL_OVERLAP)
    X_W_cap = X_WO.copy()
    X_W_cap[:3, 3] = p - thickness * n
    cap_xy = 2 * (half_xy[0] - PEDESTAL_CAP_INSET), 2 * (half_xy[1] - PEDESTAL_CAP_INSET)
    return PedestalGeometry(X_W_column, (*col_xy, height), X_W_cap, (*cap_xy, thickness))


def pedestal_specs(support: str, geometry: PedestalGeometry) -> list[ObjectSpec]:
    """The scenario objects of ``geometry``: boxes welded to the world, named ``SUPPORT_pedestal``
    (the column) and ``SUPPORT_pedestal_cap``, coloured :data:`PEDESTAL_RGBA`.

    Their object frames are the boxes' bottom-face centres (a clutter box's frame), so they are
    posed at ``X_W_column`` and ``X_W_cap``. The planner's collision model treats them as fixtures
    (every welded non-robot body is one) and the cameras see them.
    """
    out = []
    boxes = [("pedestal", geometry.X_W_column, geometry.column_size)]
    if geometry.X_W_cap is not None:
        boxes.append(("pedestal_cap", geometry.X_W_cap, geometry.cap_size))
    for suffix, X, size in boxes:
        dims = tuple(float(d) for d in size)
        params: dict[str, Any] = {"dims": dims, "rgba": PEDESTAL_RGBA, "mass": 600.0 * float(np.prod(dims))}
        out.append(ObjectSpec(name=f"{support}_{suffix}", family="box", fixed=True, params=params,
                              pose=Pose.from_matrix(X)))
    return out


# -- supports clear of the robot's start ------------------------------------------------------------
#: Redraws of a support pose that meets the robot at its start before the scene is refused.
MAX_TARGET_REDRAWS = 20


def _target_clear_of_robot(spec: ObjectSpec, base: Scenario, target_range: PoseRange, seed: int) -> ObjectSpec:
    """``spec`` lifted to rest on the table (or its pedestal), its pose redrawn from ``target_range``
    while the robot at its start configuration would touch it (``start_clearance``). Redraws use
    their own random stream, so a scene that needs none is drawn exactly as before.

    Raises:
        ValueError: no clear pose in :data:`MAX_TARGET_REDRAWS` redraws.
    """
    from manip_system.sim.start_clearance import robot_start_contacts

    half = support_half_extents(spec, base)
    pose = spec.pose
    for k in range(MAX_TARGET_REDRAWS + 1):
        if k:
            pose = target_range.sample(np.random.default_rng((seed, k)))
        lifted = replace(spec, pose=lift_above_table(pose, half, base.table.top_z))
        if not robot_start_contacts(base, [lifted]):
            return lifted
    raise ValueError(f"no pose of {spec.name!r} clear of the robot's start in {MAX_TARGET_REDRAWS} redraws "
                     f"(seed {seed}); widen the pose range or move the robot's start")


# -- task objects from model files -----------------------------------------------------------------
def check_object_file(path: str | Path) -> Path:
    """Resolve ``path`` and check that Drake loads it as one free rigid body with collision geometry.

    Args:
        path: filesystem path (relative to the working folder) or ``package://`` URL of an SDF,
            URDF, MJCF or DMD model, or of a mesh (.obj, .gltf, .glb, .vtk).

    Returns:
        The absolute path of the file.

    Raises:
        FileNotFoundError: the file does not exist (the message names it).
        ValueError: the file cannot be loaded, holds no single free body, or has no collision
            geometry (the message names the file and says why).
    """
    from manip_system.sim.objects import resolve_model_path

    resolved = resolve_model_path(str(path))
    _scratch_body(resolved)
    return resolved


def _scratch_body(path: Path):
    """Parse ``path`` into a scratch plant: (plant, scene graph, body); errors name the file."""
    from pydrake.geometry import Role
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from manip_system.sim.objects import ModelFileObject

    try:
        obj = ModelFileObject(path=str(path))
        plant, scene_graph = AddMultibodyPlantSceneGraph(DiagramBuilder(), 0.0)
        instance = obj.add_to_plant(plant, "object")
        plant.Finalize()
    except (RuntimeError, ValueError, IndexError) as e:
        raise ValueError(f"object file {str(path)!r} cannot be loaded: {e}") from e
    bodies = plant.GetBodyIndices(instance)
    if len(bodies) != 1:
        raise ValueError(f"object file {str(path)!r} holds {len(bodies)} bodies; a task object is one rigid body")
    body = plant.get_body(bodies[0])
    if not body.is_floating_base_body():
        raise ValueError(f"object file {str(path)!r}: its body is welded, so it cannot be picked up")
    frame = plant.GetBodyFrameIdIfExists(body.index())
    if frame is None or not scene_graph.model_inspector().GetGeometries(frame, Role.kProximity):
        raise ValueError(f"object file {str(path)!r} has no collision geometry")
    return plant, scene_graph, body


def _lowest_point(shape, X_WS: np.ndarray) -> float:
    """Lowest world z [m] of a Drake shape posed at ``X_WS``."""
    from pydrake.geometry import Box, Capsule, Convex, Cylinder, Ellipsoid, Mesh, Sphere

    R, z = X_WS[:3, :3], X_WS[2, 3]
    if isinstance(shape, Sphere):
        return z - shape.radius()
    if isinstance(shape, Box):
        return z - 0.5 * float(np.abs(R[2]) @ [shape.width(), shape.depth(), shape.height()])
    if isinstance(shape, Ellipsoid):
        return z - float(np.linalg.norm(R[2] * [shape.a(), shape.b(), shape.c()]))
    if isinstance(shape, (Cylinder, Capsule)):
        r, h, cz = shape.radius(), shape.length(), abs(R[2, 2])
        rim = r if isinstance(shape, Capsule) else r * np.sqrt(max(0.0, 1.0 - cz * cz))
        return z - 0.5 * h * cz - rim
    if isinstance(shape, (Mesh, Convex)):
        hull = shape.GetConvexHull()
        v = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
        return float(np.min(v @ R[2]) + z)
    raise ValueError(f"cannot find the lowest point of a {type(shape).__name__}")


def rest_on_table(path: Path, pose: Pose, table_top: float) -> Pose:
    """``pose`` of the model file's body with its height set so that its collision geometry's lowest
    point lies :data:`FILE_OBJECT_DROP` above the table (x, y and orientation kept)."""
    from pydrake.geometry import Role

    plant, scene_graph, body = _scratch_body(path)
    inspector = scene_graph.model_inspector()
    X_WO = pose.matrix()
    X_WO[2, 3] = 0.0
    lowest = min(
        _lowest_point(inspector.GetShape(g), X_WO @ inspector.GetPoseInFrame(g).GetAsMatrix4())
        for g in inspector.GetGeometries(plant.GetBodyFrameIdIfExists(body.index()), Role.kProximity)
    )
    return Pose((pose.xyz[0], pose.xyz[1], table_top + FILE_OBJECT_DROP - lowest), pose.rpy)


def sample_task_scenario(
    task: str,
    seed: int,
    split: str = "default",
    *,
    base: Scenario | None = None,
    num_clutter: tuple[int, int] = (0, 2),
    object_file: str | Path | None = None,
) -> Scenario:
    """One episode's scenario for ``task`` drawn from ``split``.

    Args:
        task: "mug_on_hanger" or "bottle_on_tray".
        seed: fixes every draw (instances, poses, distractors).
        split: one of :data:`SPLITS`.
        base: the scenario to start from (default: ``diagrams/TASK.yaml``).
        num_clutter: inclusive range of the number of distractors.
        object_file: a model file (SDF/URDF/OBJ/..., see ``ModelFileObject``) that replaces the
            task's grasped object. It keeps the object's name and its sampled planar pose (x, y,
            yaw), and is lifted to rest on the table; it is used at the file's own size and mass.

    Returns:
        The scenario; its grasped object and target keep the names of :data:`TASK_OBJECTS`. A
        raised or tilted target is followed by its pedestal objects (:func:`pedestal_specs`).

    Raises:
        FileNotFoundError: ``object_file`` does not exist (the message names it).
        ValueError: ``object_file`` cannot be loaded as one free rigid body (the message names it),
            or no target pose clear of the robot's start was found (:data:`MAX_TARGET_REDRAWS`).
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    file_path = check_object_file(object_file) if object_file is not None else None
    base = base or load_scenario(task)
    rng = np.random.default_rng(seed)
    unseen_inst = split in ("unseen_instances", "all_combined")
    unseen_pose = split in ("unseen_poses", "all_combined")
    unseen_clutter = split in ("unseen_clutter", "all_combined")
    layout = LAYOUTS[task]
    obj_name, target_name = TASK_OBJECTS[task]
    obj_range = layout.object_unseen if unseen_pose else layout.object_default
    target_range = layout.target_unseen if unseen_pose else layout.target_default
    instance_split = "unseen" if unseen_inst else "seen"

    objects = []
    for spec in base.objects:
        if spec.name == obj_name:
            pose = obj_range.sample(rng)
        elif spec.name == target_name:
            pose = target_range.sample(rng)
        else:
            objects.append(spec)
            continue
        spec = replace(spec, seed=int(rng.integers(2**31)), split=instance_split, pose=pose)
        if spec.name == obj_name and file_path is not None:
            spec = replace(spec, family="file", file=str(file_path), params={},
                           pose=rest_on_table(file_path, pose, base.table.top_z))
        elif spec.name == target_name:
            spec = _target_clear_of_robot(spec, base, target_range, seed)
        objects.append(spec)
    placed = [np.asarray(o.pose.xyz) for o in objects]
    target = next(o for o in objects if o.name == target_name)
    footprint = support_footprint(target, base)
    kinds = UNSEEN_CLUTTER if unseen_clutter else SEEN_CLUTTER
    n = int(rng.integers(num_clutter[0], num_clutter[1] + 1))
    for i in range(n):
        for _ in range(50):
            pose = CLUTTER_RANGE.sample(rng)
            if not _clearance_ok(np.asarray(pose.xyz), placed, 0.16):
                continue
            kind = kinds[int(rng.integers(len(kinds)))]
            spec = ObjectSpec(name=f"clutter{i}", family=kind, seed=int(rng.integers(2**31)), pose=pose)
            if footprint_distance(footprint, pose.xyz[:2]) >= clutter_radius(spec, base) + CLUTTER_SUPPORT_GAP:
                break
        else:
            continue
        placed.append(np.asarray(pose.xyz))
        objects.append(spec)
    geometry = pedestal_geometry(target.pose.matrix(), support_half_extents(target, base), base.table.top_z)
    if geometry is not None:
        objects += pedestal_specs(target_name, geometry)
    return replace(base, name=f"{task}/{split}/{seed}", objects=tuple(objects))

"""Task scene distributions: where the task objects, targets and distractors go, per split.

``sample_task_scenario(task, seed, split)`` turns a task's base scenario (``diagrams/TASK.yaml``) into
one episode's scenario: object instances drawn from their family's seen or unseen parameter range,
object and target poses drawn from the split's ranges, and clutter distractors. The same seed gives
the same scenario.

Splits (as in the paper's Table 1):
- ``default``: the demonstration distribution;
- ``unseen_instances``: object parameters from the families' unseen ranges;
- ``unseen_poses``: object and target poses outside the demonstration ranges, including raised
  and tilted supports;
- ``unseen_clutter``: distractors of kinds absent from the demonstrations;
- ``all_combined``: all three at once.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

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


def sample_task_scenario(
    task: str,
    seed: int,
    split: str = "default",
    *,
    base: Scenario | None = None,
    num_clutter: tuple[int, int] = (0, 2),
) -> Scenario:
    """One episode's scenario for ``task`` drawn from ``split``.

    Args:
        task: "mug_on_hanger" or "bottle_on_tray".
        seed: fixes every draw (instances, poses, distractors).
        split: one of :data:`SPLITS`.
        base: the scenario to start from (default: ``diagrams/TASK.yaml``).
        num_clutter: inclusive range of the number of distractors.

    Returns:
        The scenario; its grasped object and target keep the names of :data:`TASK_OBJECTS`.
    """
    if task not in TASKS:
        raise ValueError(f"task must be one of {TASKS}, got {task!r}")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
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
        objects.append(
            replace(spec, seed=int(rng.integers(2**31)), split=instance_split, pose=pose)
        )
    placed = [np.asarray(o.pose.xyz) for o in objects]
    kinds = UNSEEN_CLUTTER if unseen_clutter else SEEN_CLUTTER
    n = int(rng.integers(num_clutter[0], num_clutter[1] + 1))
    for i in range(n):
        for _ in range(50):
            pose = CLUTTER_RANGE.sample(rng)
            if _clearance_ok(np.asarray(pose.xyz), placed, 0.16):
                break
        else:
            continue
        placed.append(np.asarray(pose.xyz))
        kind = kinds[int(rng.integers(len(kinds)))]
        objects.append(ObjectSpec(name=f"clutter{i}", family=kind, seed=int(rng.integers(2**31)), pose=pose))
    return replace(base, name=f"{task}/{split}/{seed}", objects=tuple(objects))

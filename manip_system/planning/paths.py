"""Joint-space paths between key poses, collision-checked at a bounded end-effector step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manip_system.planning.collision import Collision, CollisionModel, ObstacleCloud

#: Joint step [rad] of the fine sampling used to measure end-effector motion (4.8 mm at 1.2 m).
FINE_STEP = 0.004


@dataclass(frozen=True)
class PathCheck:
    """Result of checking a piecewise-linear joint path.

    Attributes:
        collision: the first collision (None when the path is free).
        q_at: ``[7]`` configuration of the first collision (None when free).
        checked: ``[M, 7]`` configurations that were checked, in order.
        max_ee_step: largest gripper-origin distance [m] between consecutive checked configurations.
    """

    collision: Collision | None
    q_at: np.ndarray | None
    checked: np.ndarray
    max_ee_step: float

    @property
    def free(self) -> bool:
        return self.collision is None


def densify(model: CollisionModel, waypoints: np.ndarray, resolution: float) -> tuple[np.ndarray, float]:
    """Configurations along a piecewise-linear joint path whose gripper origins are <= ``resolution`` apart.

    Args:
        model: gives the forward kinematics.
        waypoints: ``[K, 7]`` rad.
        resolution: largest gripper-origin motion [m] between returned configurations.

    Returns:
        (``[M, 7]`` configurations including both ends, largest step actually obtained [m]).
    """
    wp = np.asarray(waypoints, dtype=np.float64)
    fine = [wp[:1]]
    for a, b in zip(wp[:-1], wp[1:]):
        n = max(1, int(np.ceil(np.abs(b - a).max() / FINE_STEP)))
        fine.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    q = np.vstack(fine)
    p = model.p_WG_batch(q)
    keep, last = [0], 0
    for i in range(1, len(q)):
        if np.linalg.norm(p[i] - p[last]) > resolution and i - 1 > last:
            keep.append(i - 1)
            last = i - 1
    if keep[-1] != len(q) - 1:
        keep.append(len(q) - 1)
    idx = np.array(keep)
    steps = np.linalg.norm(np.diff(p[idx], axis=0), axis=1) if len(idx) > 1 else np.zeros(1)
    return q[idx], float(steps.max(initial=0.0))


def check_path(
    model: CollisionModel,
    waypoints: np.ndarray,
    *,
    cloud: ObstacleCloud | None,
    resolution: float,
    width: float | None = None,
    check_held: bool = True,
    held_free_near: np.ndarray | None = None,
    held_free_radius: float = 0.0,
) -> PathCheck:
    """Collision-check a piecewise-linear joint path at ``resolution`` of gripper motion.

    Args:
        model: the collision model.
        waypoints: ``[K, 7]`` rad.
        cloud: scene-cloud obstacles.
        resolution: largest gripper-origin step [m] between checked configurations.
        width: finger separation [m].
        check_held: check the attached object.
        held_free_near: ``[3]`` point in W (a contact pose): within ``held_free_radius`` of it the held
            object is not checked (it touches its support while grasped or placed).
        held_free_radius: metres.

    Returns:
        A :class:`PathCheck`.
    """
    qs, max_step = densify(model, waypoints, resolution)
    for q in qs:
        held = check_held
        if held and held_free_near is not None:
            held = np.linalg.norm(model.X_WG(q)[:3, 3] - held_free_near) > held_free_radius
        hit = model.check(q, cloud=cloud, width=width, check_held=held)
        if hit is not None:
            return PathCheck(hit, q, qs, max_step)
    return PathCheck(None, None, qs, max_step)

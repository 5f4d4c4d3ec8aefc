"""Joint-space paths between key poses, collision-checked at a bounded end-effector step, and a
KinematicTrajectoryOptimization fallback for when straight segments and via poses are blocked."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.inverse_kinematics import MinimumDistanceLowerBoundConstraint
from pydrake.planning import KinematicTrajectoryOptimization
from pydrake.solvers import SnoptSolver, Solve
from pydrake.trajectories import BsplineTrajectory

from manip_system.planning.collision import Collision, CollisionModel, ObstacleCloud
from manip_system.planning.timing import path_spline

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
    """Configurations along a joint path whose gripper origins are <= ``resolution`` apart.

    The path is the one the trajectory follows (:func:`timing.path_spline`): straight segments
    between two waypoints, the cubic spline through more.

    Args:
        model: gives the forward kinematics.
        waypoints: ``[K, 7]`` rad.
        resolution: largest gripper-origin motion [m] between returned configurations.

    Returns:
        (``[M, 7]`` configurations including both ends, largest step actually obtained [m]).
    """
    wp, ss, spline = path_spline(waypoints)
    if spline is None or len(wp) == 2:
        fine = [wp[:1]]
        for a, b in zip(wp[:-1], wp[1:]):
            n = max(1, int(np.ceil(np.abs(b - a).max() / FINE_STEP)))
            fine.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
        q = np.vstack(fine)
    else:
        # The spline's joint speed |dq/ds| can exceed the chord's: sample s finely and refine where needed.
        s = np.linspace(0.0, ss[-1], 2 * int(np.ceil(ss[-1] / FINE_STEP)) + 2)
        q = spline(s)
        while np.abs(np.diff(q, axis=0)).max() > FINE_STEP and len(s) < 200000:
            s = np.linspace(0.0, ss[-1], 2 * len(s))
            q = spline(s)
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


def optimize_path(
    model: CollisionModel,
    q_a: np.ndarray,
    q_b: np.ndarray,
    *,
    width: float | None = None,
    q_guess_mid: np.ndarray | None = None,
    num_control_points: int = 10,
    num_distance_samples: int = 40,
    num_waypoints: int = 30,
) -> np.ndarray | None:
    """A curved rest-to-rest joint path around fixtures with Drake's KinematicTrajectoryOptimization.

    B-spline in the plant's positions (all but the arm fixed), path-length and duration costs, joint
    position and velocity limits, and ``MinimumDistanceLowerBoundConstraint`` (fixtures and robot links,
    twice ``config.min_distance``, for margin between the samples) at ``num_distance_samples`` path
    parameters. The scene cloud is not in the
    optimisation: the caller checks the result against it.

    Args:
        model: the collision model.
        q_a, q_b: ``[7]`` start and end arm configurations [rad].
        width: finger separation [m].
        q_guess_mid: ``[7]`` a configuration the initial guess bends through (e.g. a raised pose).
        num_control_points: B-spline control points.
        num_distance_samples: path parameters with a distance constraint.
        num_waypoints: samples of the optimised path returned.

    Returns:
        ``[num_waypoints, 7]`` arm waypoints from q_a to q_b (a cubic spline through them is the path),
        or None when the optimisation fails.
    """
    plant = model.plant
    n = plant.num_positions()
    qa, qb = model.full_positions(q_a, width), model.full_positions(q_b, width)
    kto = KinematicTrajectoryOptimization(n, num_control_points)
    kto.AddDurationCost(1.0)
    kto.AddPathLengthCost(1.0)
    lo, hi = plant.GetPositionLowerLimits().copy(), plant.GetPositionUpperLimits().copy()
    others = np.setdiff1d(np.arange(n), model.arm_q_index)
    lo[others] = hi[others] = qa[others]
    kto.AddPositionBounds(lo, hi)
    # Bounds on dq/dt, one per position: a free body in the plant (7 positions, 6 velocities) makes
    # the plant's velocity limits the wrong size; the non-arm coordinates are held fixed anyway.
    v_max = np.full(n, 10.0)
    v_max[model.arm_q_index] = [
        min(10.0, float(j.velocity_upper_limits()[0])) for j in model.arm_joints
    ]
    kto.AddVelocityBounds(-v_max, v_max)
    kto.AddDurationConstraint(0.2, 20.0)
    zero = np.zeros(n)
    kto.AddPathPositionConstraint(qa, qa, 0.0)
    kto.AddPathPositionConstraint(qb, qb, 1.0)
    kto.AddPathVelocityConstraint(zero, zero, 0.0)
    kto.AddPathVelocityConstraint(zero, zero, 1.0)
    bend = np.zeros(n)
    if q_guess_mid is not None:
        bend = model.full_positions(q_guess_mid, width) - 0.5 * (qa + qb)
    u = np.linspace(0.0, 1.0, num_control_points)
    cps = [(qa + (qb - qa) * ui + bend * np.sin(np.pi * ui)).reshape(n, 1) for ui in u]
    kto.SetInitialGuess(BsplineTrajectory(kto.basis(), cps))
    constraint = MinimumDistanceLowerBoundConstraint(
        plant, 2.0 * max(model.config.min_distance, 0.005), model.plant_context, None, 0.02
    )
    for si in np.linspace(0.0, 1.0, num_distance_samples):
        kto.AddPathPositionConstraint(constraint, si)
    solver = SnoptSolver()
    result = solver.Solve(kto.prog()) if solver.available() else Solve(kto.prog())
    if not result.is_success():
        return None
    traj = kto.ReconstructTrajectory(result)
    ts = np.linspace(traj.start_time(), traj.end_time(), num_waypoints)
    wp = np.array([traj.value(t).ravel()[model.arm_q_index] for t in ts])
    wp[0], wp[-1] = q_a, q_b
    return wp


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
    """Collision-check a joint path at ``resolution`` of gripper motion.

    Args:
        model: the collision model.
        waypoints: ``[K, 7]`` rad (two: a straight segment; more: the cubic spline through them).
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

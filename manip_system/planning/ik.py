"""Inverse kinematics of the gripper frame G with Drake's InverseKinematics, with typed failures.

Each solve: position box and orientation cone on G, joint limits, a quadratic cost that keeps the arm
near the nominal (current) configuration, and several seeds. A solve without the minimum-distance
constraint runs first because it is cheap (a few ms); if its answer collides, the solve is repeated
with ``MinimumDistanceLowerBoundConstraint`` (fixtures and robot links), and every answer is checked
against the scene cloud. When nothing works, relaxed problems tell why: collision, joint limit or
unreachable.

Two answers are known without searching, and given at once: a target whose wrist centre lies
beyond the arm's reach is unreachable, and a target at which the gripper (or the held object)
itself is in a fixture or the cloud, deeper than the tolerances let it move, collides in every
answer. Either gives the result the whole search would (tests/planning/test_ik.py).
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import SnoptSolver, Solve, SolverOptions

from manip_system.planning.collision import Collision, CollisionModel, ObstacleCloud
from manip_system.planning.poses import validate_pose

#: A typical ready configuration of the iiwa (elbow up, gripper down in front), rad.
Q_READY = np.array([0.0, 0.3, 0.0, -1.6, 0.0, 1.2, 0.0])


class RejectReason(enum.Enum):
    """Why a target or a candidate was rejected."""

    UNREACHABLE = "unreachable"
    COLLISION = "collision"
    JOINT_LIMIT = "joint_limit"
    PATH_BLOCKED = "path_blocked"
    TIMING_FAILED = "timing_failed"
    TIME_BUDGET = "time_budget"  #: not tried: the candidate budget was spent on earlier ones
    UNLIKE_DEMOS = "unlike_demonstrations"  #: not tried: the proposal looks unlike every demonstration
    NO_FIXTURE = "no_fixture"  #: planned, not executed: the held object would be let go touching no fixture


@dataclass(frozen=True)
class IkResult:
    """Outcome of one IK target.

    Attributes:
        success: True when ``q`` reaches the target and is collision-free.
        q: ``[7]`` arm configuration [rad] (None on failure).
        reason: why it failed (None on success).
        detail: a human-readable explanation of the failure.
        collision: the collision found, for COLLISION failures.
        position_error: |p_WG(q) - p_target| [m] (nan on failure).
        angle_error: rotation angle between R_WG(q) and the target [rad] (nan on failure).
        seconds: wall time of the whole solve.
    """

    success: bool
    q: np.ndarray | None
    reason: RejectReason | None = None
    detail: str = ""
    collision: Collision | None = None
    position_error: float = float("nan")
    angle_error: float = float("nan")
    seconds: float = 0.0


def _snopt_options(major_iterations: int) -> SolverOptions:
    options = SolverOptions()
    options.SetOption(SnoptSolver.id(), "Major iterations limit", int(major_iterations))
    return options


class IkSolver:
    """Solves gripper-pose IK on a :class:`CollisionModel`'s plant.

    Args:
        model: the collision model (its plant, context and margins are used).
        rng_seed: seed of the random seeds added after the fixed ones.
    """

    def __init__(self, model: CollisionModel, rng_seed: int | None = None):
        self.model = model
        self.config = model.config
        plant = model.plant
        self._solver = SnoptSolver() if SnoptSolver().available() else None
        self._options = _snopt_options(self.config.ik_major_iterations)
        self._distance_options = _snopt_options(self.config.ik_distance_major_iterations)
        rng = np.random.default_rng(model.config.seed if rng_seed is None else rng_seed)
        span = 0.6 * np.minimum(-model.q_lower, model.q_upper)
        self._random_seeds = rng.uniform(-span, span, size=(16, 7))
        # Reach: the wrist centre (link 6's origin, on the axes of joints 6 and 7, so fixed in G) is
        # farthest from the shoulder (joint 2's origin) with the arm straight (q = 0).
        shoulder = plant.GetFrameByName("iiwa_link_2", model.iiwa)
        wrist = plant.GetFrameByName("iiwa_link_6", model.iiwa)
        X_GW = np.linalg.inv(model.X_WG(np.zeros(7)))
        self._p_W_shoulder = shoulder.CalcPoseInWorld(model.plant_context).translation().copy()
        p_W_wrist = wrist.CalcPoseInWorld(model.plant_context).translation()
        #: The wrist centre in G [m].
        self.p_G_wrist = X_GW[:3, :3] @ p_W_wrist + X_GW[:3, 3]
        #: The farthest the wrist centre gets from the shoulder [m].
        self.max_reach = float(np.linalg.norm(p_W_wrist - self._p_W_shoulder))

    def seeds(self, X_WG: np.ndarray, q_nominal: np.ndarray) -> list[np.ndarray]:
        """Seeds in the order tried: nominal, ready pose turned towards the target, random ones."""
        facing = Q_READY.copy()
        facing[0] = np.clip(np.arctan2(X_WG[1, 3], X_WG[0, 3]), self.model.q_lower[0], self.model.q_upper[0])
        out = [np.asarray(q_nominal, dtype=np.float64), facing, Q_READY.copy()]
        out += list(self._random_seeds)
        return out[: max(self.config.num_seeds, 1)]

    def _program(self, X_WG: np.ndarray, q_nominal: np.ndarray, width: float | None, *,
                 min_distance: bool, joint_limits: bool) -> InverseKinematics:
        m, cfg = self.model, self.config
        plant = m.plant
        q_fixed = m.full_positions(q_nominal, width)
        ik = InverseKinematics(plant, m.plant_context, with_joint_limits=joint_limits)
        p_WG = X_WG[:3, 3]
        tol = cfg.position_tolerance
        ik.AddPositionConstraint(
            m.gripper_body.body_frame(), m.X_BG.translation(), plant.world_frame(), p_WG - tol, p_WG + tol
        )
        ik.AddOrientationConstraint(
            m.gripper_body.body_frame(), m.X_BG.rotation(), plant.world_frame(),
            RigidTransform(X_WG).rotation(), cfg.orientation_tolerance,
        )
        if min_distance and cfg.min_distance > 0:
            ik.AddMinimumDistanceLowerBoundConstraint(cfg.min_distance, 0.02)
        prog, q = ik.prog(), ik.q()
        others = np.setdiff1d(np.arange(plant.num_positions()), m.arm_q_index)
        if len(others):
            prog.AddBoundingBoxConstraint(q_fixed[others], q_fixed[others], q[others])
        prog.AddQuadraticErrorCost(np.eye(7), np.asarray(q_nominal), q[m.arm_q_index])
        self._q_fixed = q_fixed
        return ik

    def _solve(self, ik: InverseKinematics, seed: np.ndarray, options: SolverOptions | None = None
               ) -> np.ndarray | None:
        q0 = self._q_fixed.copy()
        q0[self.model.arm_q_index] = seed
        prog = ik.prog()
        options = self._options if options is None else options
        result = self._solver.Solve(prog, q0, options) if self._solver else Solve(prog, q0)
        if not result.is_success():
            return None
        return result.GetSolution(ik.q())[self.model.arm_q_index]

    def errors(self, q: np.ndarray, X_WG: np.ndarray) -> tuple[float, float]:
        """(position error [m], rotation angle [rad]) of the gripper at ``q`` to the target ``X_WG``."""
        X = self.model.X_WG(q)
        dp = float(np.linalg.norm(X[:3, 3] - X_WG[:3, 3]))
        c = (np.trace(X[:3, :3].T @ X_WG[:3, :3]) - 1.0) / 2.0
        return dp, float(np.arccos(np.clip(c, -1.0, 1.0)))

    def solve(
        self,
        X_WG: np.ndarray,
        q_nominal: np.ndarray,
        *,
        cloud: ObstacleCloud | None = None,
        width: float | None = None,
        check_held: bool = True,
    ) -> IkResult:
        """Solve for an arm configuration that puts G at ``X_WG`` without collisions.

        Args:
            X_WG: ``[4, 4]`` target pose of G in W.
            q_nominal: ``[7]`` configuration to stay close to (the current one) [rad].
            cloud: scene-cloud obstacles to check the answer against.
            width: finger separation [m] during this pose.
            check_held: check the attached object too.

        Returns:
            An :class:`IkResult`; failures are typed, never raised.

        Raises:
            ValueError: for a NaN/non-rigid ``X_WG`` or a bad ``q_nominal``.
        """
        t0 = time.perf_counter()
        X_WG = validate_pose(X_WG)
        q_nominal = np.asarray(q_nominal, dtype=np.float64)
        if q_nominal.shape != (7,) or not np.all(np.isfinite(q_nominal)):
            raise ValueError(f"q_nominal must be a finite [7] vector, got {q_nominal!r}")

        def fail(reason: RejectReason, detail: str, collision: Collision | None = None) -> IkResult:
            return IkResult(False, None, reason, detail, collision, seconds=time.perf_counter() - t0)

        reach = float(np.linalg.norm(X_WG[:3, :3] @ self.p_G_wrist + X_WG[:3, 3] - self._p_W_shoulder))
        if reach > self.max_reach + self._tolerated_motion(float(np.linalg.norm(self.p_G_wrist))):
            return fail(RejectReason.UNREACHABLE, f"the wrist centre would be {reach:.3f} m from the shoulder, "
                                                  f"beyond the arm's {self.max_reach:.3f} m reach")
        seeds = self.seeds(X_WG, q_nominal)
        # Two answers put G within twice the tolerances of each other: a hit of the gripper or the
        # held object deeper than that motion recurs in every answer, so no other seed can help.
        slack = 2.0 * self._tolerated_motion(self.model.gripper_reach)

        def collides(hit: Collision) -> IkResult:
            return fail(RejectReason.COLLISION, f"every IK solution collides ({hit.describe()})", hit)

        # 1) cheap solve without distance constraints.
        ik = self._program(X_WG, q_nominal, width, min_distance=False, joint_limits=True)
        found, hits = [], []
        for s in seeds:
            q = self._solve(ik, s)
            if q is None:
                continue
            hit = self.model.check(q, cloud=cloud, width=width, check_held=check_held)
            if hit is None:
                return self._ok(q, X_WG, t0)
            found.append(q)
            hits.append(hit)
            if self.model.fixed_by_pose(hit, slack):
                return collides(hits[0])
        if not found:
            ik_free = self._program(X_WG, q_nominal, width, min_distance=False, joint_limits=False)
            if any(self._solve(ik_free, s) is not None for s in seeds[:2]):
                return fail(RejectReason.JOINT_LIMIT, "reachable only outside the iiwa joint limits")
            return fail(RejectReason.UNREACHABLE, "no IK solution for the gripper pose")
        # 2) Drake geometry in the way: re-solve with the minimum-distance constraint (the cloud is
        # not in that constraint, so cloud-only collisions are not retried).
        if any(h.kind in ("self", "fixture") for h in hits):
            ik = self._program(X_WG, q_nominal, width, min_distance=True, joint_limits=True)
            for s in found[:2] + seeds[1:]:
                q = self._solve(ik, s, self._distance_options)
                if q is None:
                    continue
                hit = self.model.check(q, cloud=cloud, width=width, check_held=check_held)
                if hit is None:
                    return self._ok(q, X_WG, t0)
                hits.append(hit)
                if self.model.fixed_by_pose(hit, slack):
                    break
        return collides(hits[0])

    def _tolerated_motion(self, distance: float) -> float:
        """The most [m] a point ``distance`` from G moves between G at a target and an answer
        within the position box and the orientation tolerance."""
        return np.sqrt(3.0) * self.config.position_tolerance + self.config.orientation_tolerance * distance

    def _ok(self, q: np.ndarray, X_WG: np.ndarray, t0: float) -> IkResult:
        dp, da = self.errors(q, X_WG)
        return IkResult(True, q, position_error=dp, angle_error=da, seconds=time.perf_counter() - t0)

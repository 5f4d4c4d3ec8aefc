"""Plans: timed joint trajectories with gripper actions, their key poses, and typed rejections."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from manip_system.planning.collision import Collision
from manip_system.planning.ik import RejectReason
from manip_system.planning.paths import PathCheck
from manip_system.planning.timing import TimedPath

_PLAN_UIDS = itertools.count(1)


@dataclass(frozen=True)
class KeyPose:
    """A solved key pose.

    Attributes:
        name: "pregrasp", "grasp", "lift", "preplace", "place", "retreat", or a via point.
        X_WG: ``[4, 4]`` target pose of G in W.
        q: ``[7]`` arm configuration reaching it [rad].
    """

    name: str
    X_WG: np.ndarray
    q: np.ndarray


@dataclass(frozen=True)
class GripperAction:
    """A gripper command issued at a plan time.

    Attributes:
        time: plan time [s] at which it is commanded.
        width: commanded finger separation [m].
        force: force limit [N].
    """

    time: float
    width: float
    force: float


@dataclass(frozen=True)
class PlanSegment:
    """One rest-to-rest motion of a plan.

    Attributes:
        name: e.g. "transit", "approach", "lift", "transport", "place", "retreat".
        t_start: plan time [s] when it starts.
        path: the timed joint trajectory.
        check: the collision check of its geometric path.
    """

    name: str
    t_start: float
    path: TimedPath
    check: PathCheck

    @property
    def t_end(self) -> float:
        return self.t_start + self.path.duration


@dataclass(frozen=True)
class Plan:
    """A complete timed pick or place motion of the arm and gripper.

    ``uid`` is unique per plan within a process (and survives copies), so a system receiving plans
    through a port can tell a new plan from a copy of the current one.

    Attributes:
        stage: "pick" or "place".
        key_poses: the solved key poses, in order.
        segments: the motions, in time order (the arm holds still between them while the gripper acts).
        gripper: gripper actions, in time order.
        duration: total time [s].
        held_object_xyz_G: ``[N, 3]`` points of the grasped object in G after this plan (pick), or empty.
        info: timings and diagnostics.
    """

    stage: str
    key_poses: tuple[KeyPose, ...]
    segments: tuple[PlanSegment, ...]
    gripper: tuple[GripperAction, ...]
    duration: float
    held_object_xyz_G: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    info: dict = field(default_factory=dict)
    uid: int = field(default_factory=lambda: next(_PLAN_UIDS))

    def __deepcopy__(self, memo) -> Plan:
        # Plans are read-only; Drake copies abstract values (ports, state) often, so share them.
        return self

    @property
    def q_start(self) -> np.ndarray:
        return self.segments[0].path.sample(0.0)[0]

    @property
    def q_end(self) -> np.ndarray:
        return self.segments[-1].path.waypoints[-1].copy()

    def key_pose(self, name: str) -> KeyPose:
        """The key pose called ``name``."""
        for k in self.key_poses:
            if k.name == name:
                return k
        raise KeyError(f"plan has no key pose {name!r} (has {[k.name for k in self.key_poses]})")

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Commanded arm position, velocity, acceleration ``[7]`` each at plan time ``t`` [s]."""
        for seg in self.segments:
            if t < seg.t_end:
                return seg.path.sample(max(0.0, t - seg.t_start))
        return self.q_end, np.zeros(7), np.zeros(7)

    def segment_index(self, t: float) -> int:
        """Index of the segment running at plan time ``t`` (a dwell belongs to the segment before it)."""
        k = 0
        for i, seg in enumerate(self.segments):
            if seg.t_start <= t:
                k = i
        return k

    def sample_grid(self, dt: float = 1e-3) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sample the whole plan every ``dt`` s: (t ``[T]``, q, qd, qdd each ``[T, 7]``)."""
        ts = np.arange(0.0, self.duration + 0.5 * dt, dt)
        q, qd, qdd = (np.zeros((len(ts), 7)) for _ in range(3))
        for i, t in enumerate(ts):
            q[i], qd[i], qdd[i] = self.sample(float(t))
        return ts, q, qd, qdd

    def gripper_command(self, t: float) -> tuple[float, float]:
        """(finger separation [m], force limit [N]) commanded at plan time ``t``."""
        width, force = self.gripper[0].width, self.gripper[0].force
        for a in self.gripper:
            if a.time <= t:
                width, force = a.width, a.force
        return width, force


@dataclass(frozen=True)
class Rejection:
    """Why a target (or candidate) got no plan.

    Attributes:
        reason: the typed reason.
        where: the key pose or segment at fault ("grasp", "approach", ...).
        detail: a human-readable explanation.
        collision: the collision, when there is one.
        index: candidate index (for filtered candidates), else -1.
    """

    reason: RejectReason
    where: str
    detail: str
    collision: Collision | None = None
    index: int = -1

    def describe(self) -> str:
        return f"candidate {self.index}: {self.reason.value} at {self.where}: {self.detail}"


@dataclass(frozen=True)
class FilterResult:
    """Outcome of filtering ranked candidates.

    Attributes:
        plan: the plan of the first feasible candidate (None when none is).
        index: its index in the candidate list (-1 when none).
        rejections: one per rejected candidate, in order.
        seconds: wall time of the whole filter.
    """

    plan: Plan | None
    index: int
    rejections: tuple[Rejection, ...]
    seconds: float

    @property
    def success(self) -> bool:
        return self.plan is not None

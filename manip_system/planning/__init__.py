"""IK, collision checking, trajectories (toppra) and online smoothing (ruckig) (pydrake; never torch)."""

from manip_system.planning.collision import Collision, CollisionModel, ObstacleCloud
from manip_system.planning.config import PlannerConfig
from manip_system.planning.executor import PlanExecutor
from manip_system.planning.ik import IkResult, IkSolver, RejectReason
from manip_system.planning.limits import JointLimits, iiwa14_limits
from manip_system.planning.paths import PathCheck, check_path, densify, optimize_path
from manip_system.planning.planner import Planner
from manip_system.planning.plans import (
    FilterResult,
    GripperAction,
    KeyPose,
    Plan,
    PlanSegment,
    Rejection,
)
from manip_system.planning.timing import TimedPath, TimingError, time_parameterize

__all__ = [
    "Collision", "CollisionModel", "FilterResult", "GripperAction", "IkResult", "IkSolver", "JointLimits",
    "KeyPose", "ObstacleCloud", "PathCheck", "check_path", "densify", "optimize_path", "Plan", "PlanExecutor", "PlanSegment", "Planner", "PlannerConfig",
    "Rejection", "RejectReason", "TimedPath", "TimingError", "iiwa14_limits", "time_parameterize",
]

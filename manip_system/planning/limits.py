"""Joint limits of the KUKA LBR iiwa 14 (``shared/facts/robot_parameters.md``), in radians and seconds.

The jerk limit is not published with the model; :data:`IIWA14_MAX_JERK` is our choice (ten times the
acceleration limit, i.e. a full acceleration ramp in 0.1 s) and is configurable wherever it is used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Position limits, symmetric: ``[7]`` rad.
IIWA14_POSITION_LIMIT = np.array([2.96706, 2.09440, 2.96706, 2.09440, 2.96706, 2.09440, 3.05433])
#: Velocity limits ``[7]`` rad/s.
IIWA14_MAX_VELOCITY = np.array([1.48353, 1.48353, 1.74533, 1.30900, 2.26893, 2.35619, 2.35619])
#: Acceleration limits ``[7]`` rad/s^2.
IIWA14_MAX_ACCELERATION = np.array([8.57, 8.57, 8.74, 11.36, 12.23, 15.72, 15.72])
#: Default jerk limits ``[7]`` rad/s^3 (our choice, see module docstring).
IIWA14_MAX_JERK = 10.0 * IIWA14_MAX_ACCELERATION

for _a in (IIWA14_POSITION_LIMIT, IIWA14_MAX_VELOCITY, IIWA14_MAX_ACCELERATION, IIWA14_MAX_JERK):
    _a.setflags(write=False)


@dataclass(frozen=True)
class JointLimits:
    """Symmetric kinematic limits of an n-joint arm.

    Attributes:
        position: ``[n]`` rad, joints stay in ``[-position, position]``.
        velocity: ``[n]`` rad/s.
        acceleration: ``[n]`` rad/s^2.
        jerk: ``[n]`` rad/s^3 (used by the online smoother only).
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def __post_init__(self) -> None:
        n = None
        for name in ("position", "velocity", "acceleration", "jerk"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.ndim != 1:
                raise ValueError(f"JointLimits.{name} must be a 1-D array, got shape {arr.shape}")
            n = arr.shape[0] if n is None else n
            if arr.shape[0] != n:
                raise ValueError(f"JointLimits.{name} has {arr.shape[0]} entries, expected {n}")
            if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
                raise ValueError(f"JointLimits.{name} must be finite and positive, got {arr}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def num_joints(self) -> int:
        return int(self.position.shape[0])

    def scaled(self, speed_fraction: float) -> JointLimits:
        """Limits for a slower motion: velocity times f, acceleration times f², jerk times f³.

        Args:
            speed_fraction: f in (0, 1].
        """
        f = float(speed_fraction)
        if not 0.0 < f <= 1.0:
            raise ValueError(f"speed_fraction must be in (0, 1], got {speed_fraction}")
        return JointLimits(self.position, self.velocity * f, self.acceleration * f * f, self.jerk * f**3)


def iiwa14_limits(jerk: np.ndarray | None = None) -> JointLimits:
    """The iiwa 14 limits from the facts file, with an optional jerk limit ``[7]`` rad/s^3."""
    return JointLimits(
        IIWA14_POSITION_LIMIT,
        IIWA14_MAX_VELOCITY,
        IIWA14_MAX_ACCELERATION,
        IIWA14_MAX_JERK if jerk is None else np.asarray(jerk, dtype=np.float64),
    )

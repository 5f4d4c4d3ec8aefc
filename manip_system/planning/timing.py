"""Time-optimal parameterisation of joint paths with toppra under velocity and acceleration limits."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint

from manip_system.planning.limits import JointLimits

logging.getLogger("toppra").setLevel(logging.WARNING)

#: Sampling period used to verify (and if needed slow down) a parameterised trajectory [s].
VERIFY_DT = 1e-3


class TimingError(RuntimeError):
    """toppra could not parameterise a path."""


@dataclass(frozen=True)
class TimedPath:
    """A rest-to-rest trajectory through joint waypoints.

    Attributes:
        waypoints: ``[K, n]`` rad, the geometric path (piecewise cubic spline through them; a straight
            line for K = 2).
        duration: seconds.
        time_scale: factor >= 1 by which toppra's time was stretched so that 1 kHz samples respect the
            limits exactly.
    """

    waypoints: np.ndarray
    duration: float
    time_scale: float
    _traj: object = None

    def sample(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at times ``t`` (scalar or ``[T]``) -> each ``[n]`` or ``[T, n]``."""
        t_arr = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration)
        scalar = t_arr.ndim == 0
        t_arr = np.atleast_1d(t_arr)
        n = self.waypoints.shape[1]
        if self._traj is None:
            q = np.repeat(self.waypoints[-1:], len(t_arr), 0)
            qd = qdd = np.zeros((len(t_arr), n))
        else:
            k = self.time_scale
            s = t_arr / k
            q = self._traj(s)
            qd = self._traj(s, 1) / k
            qdd = self._traj(s, 2) / (k * k)
            end = t_arr >= self.duration
            if np.any(end):  # exact end state
                q[end], qd[end], qdd[end] = self.waypoints[-1], 0.0, 0.0
        if scalar:
            return q[0], qd[0], qdd[0]
        return q, qd, qdd


def time_parameterize(
    waypoints: np.ndarray, limits: JointLimits, speed_fraction: float = 1.0, *, grid_points: int = 100
) -> TimedPath:
    """Time-optimal rest-to-rest trajectory along a joint path.

    Args:
        waypoints: ``[K, n]`` joint positions [rad], K >= 2 (consecutive duplicates are dropped).
        limits: joint velocity and acceleration limits.
        speed_fraction: f in (0, 1]: velocity limits times f, acceleration limits times f².
        grid_points: minimum number of toppra grid points.

    Returns:
        The :class:`TimedPath`; sampled at 1 kHz it stays within the (scaled) limits.

    Raises:
        ValueError: bad shapes or non-finite waypoints.
        TimingError: toppra failed.
    """
    wp = np.asarray(waypoints, dtype=np.float64)
    if wp.ndim != 2 or wp.shape[0] < 1 or wp.shape[1] != limits.num_joints:
        raise ValueError(f"waypoints must be [K, {limits.num_joints}], got shape {wp.shape}")
    if not np.all(np.isfinite(wp)):
        raise ValueError("waypoints contain NaN or infinite values")
    keep = np.concatenate([[True], np.linalg.norm(np.diff(wp, axis=0), axis=1) > 1e-9])
    wp = wp[keep]
    if len(wp) < 2:
        return TimedPath(wp, 0.0, 1.0, None)
    lim = limits.scaled(speed_fraction)
    # Path parameter: cumulative joint-space length (well-conditioned for toppra).
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
    path = toppra.SplineInterpolator(ss, wp, bc_type="clamped" if len(wp) > 2 else "not-a-knot")
    constraints = [
        toppra.constraint.JointVelocityConstraint(np.stack([-lim.velocity, lim.velocity], 1)),
        toppra.constraint.JointAccelerationConstraint(np.stack([-lim.acceleration, lim.acceleration], 1)),
    ]
    algo = toppra.algorithm.TOPPRA(
        constraints, path, parametrizer="ParametrizeConstAccel", gridpt_min_nb_points=grid_points
    )
    traj = algo.compute_trajectory(0.0, 0.0)
    if traj is None:
        raise TimingError("toppra failed to parameterise the path")
    t_end = float(traj.path_interval[1])
    ts = np.arange(0.0, t_end, VERIFY_DT)
    ratio_v = np.max(np.abs(traj(ts, 1)) / lim.velocity)
    ratio_a = np.max(np.abs(traj(ts, 2)) / lim.acceleration)
    scale = max(1.0, float(ratio_v), float(np.sqrt(ratio_a))) * (1.0 + 1e-6)
    return TimedPath(wp, t_end * scale, scale, traj)

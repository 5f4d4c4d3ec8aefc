"""Time-optimal parameterisation of joint paths with toppra under velocity and acceleration limits."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint
from scipy.interpolate import CubicSpline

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
        waypoints: ``[K, n]`` rad, the geometric path (cubic spline through them in the cumulative
            joint-space length; a straight line for K = 2).
        duration: seconds.
        time_scale: factor >= 1 by which toppra's time was stretched so that 1 kHz samples respect the
            limits exactly.
    """

    waypoints: np.ndarray
    duration: float
    time_scale: float
    _spline: CubicSpline | None = None
    _grid: tuple | None = None  # toppra's (t_i, s_i, sd_i, sdd_i) of its constant-acceleration intervals

    def sample(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration at times ``t`` (scalar or ``[T]``) -> each ``[n]`` or ``[T, n]``."""
        t_arr = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration)
        scalar = t_arr.ndim == 0
        t_arr = np.atleast_1d(t_arr)
        n = self.waypoints.shape[1]
        if self._spline is None:
            q = np.repeat(self.waypoints[-1:], len(t_arr), 0)
            qd = qdd = np.zeros((len(t_arr), n))
        else:
            k = self.time_scale
            q, qd, qdd = _evaluate(self._spline, self._grid, t_arr / k)
            qd, qdd = qd / k, qdd / (k * k)
            end = t_arr >= self.duration
            if np.any(end):  # exact end state
                q[end], qd[end], qdd[end] = self.waypoints[-1], 0.0, 0.0
        if scalar:
            return q[0], qd[0], qdd[0]
        return q, qd, qdd


def _evaluate(spline: CubicSpline, grid: tuple, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, qd, qdd of the toppra constant-acceleration parameterisation at toppra times ``ts`` ``[T]``."""
    t_i, s_i, sd_i, sdd_i = grid
    idx = np.clip(np.searchsorted(t_i, ts, side="right") - 1, 0, len(sdd_i) - 1)
    dt = ts - t_i[idx]
    sdd = sdd_i[idx]
    sd = sd_i[idx] + dt * sdd
    s = np.minimum(s_i[idx] + dt * sd_i[idx] + 0.5 * dt * dt * sdd, s_i[-1])
    dq, ddq = spline(s, 1), spline(s, 2)
    return spline(s), dq * sd[:, None], ddq * (sd * sd)[:, None] + dq * sdd[:, None]


def path_spline(waypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray, CubicSpline]:
    """The geometric path through joint waypoints, as used by both timing and collision checking.

    Args:
        waypoints: ``[K, n]`` rad (consecutive duplicates are dropped).

    Returns:
        (kept waypoints ``[K', n]``, path parameter at each ``[K']`` (cumulative joint-space length),
        the cubic spline q(s): clamped for K' > 2, the straight line for K' = 2).
    """
    wp = np.asarray(waypoints, dtype=np.float64)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(wp, axis=0), axis=1) > 1e-9])
    wp = wp[keep]
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
    if len(wp) < 2:
        return wp, ss, None
    return wp, ss, CubicSpline(ss, wp, bc_type="clamped" if len(wp) > 2 else "not-a-knot")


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
    wp, ss, spline = path_spline(wp)
    lim = limits.scaled(speed_fraction)
    if spline is None:
        return TimedPath(wp, 0.0, 1.0)
    path = toppra.SplineInterpolator(ss, wp, bc_type="clamped" if len(wp) > 2 else "not-a-knot")
    constraints = [
        toppra.constraint.JointVelocityConstraint(np.stack([-lim.velocity, lim.velocity], 1)),
        toppra.constraint.JointAccelerationConstraint(np.stack([-lim.acceleration, lim.acceleration], 1)),
    ]
    algo = toppra.algorithm.TOPPRA(
        constraints, path, parametrizer="ParametrizeConstAccel", gridpt_min_nb_points=grid_points
    )
    algo.compute_parameterization(0.0, 0.0)
    data = algo.problem_data
    if data.return_code != toppra.algorithm.ParameterizationReturnCode.Ok or data.sd_vec is None:
        raise TimingError(f"toppra failed to parameterise the path ({data.return_code})")
    s_i = np.asarray(data.gridpoints, dtype=np.float64)
    sd_i = np.sqrt(np.maximum(np.asarray(data.sd_vec, dtype=np.float64) ** 2, 0.0))
    ds = np.diff(s_i)
    sdd_i = 0.5 * (sd_i[1:] ** 2 - sd_i[:-1] ** 2) / ds
    t_i = np.concatenate([[0.0], np.cumsum(2.0 * ds / (sd_i[:-1] + sd_i[1:]))])
    grid = (t_i, s_i, sd_i, sdd_i)
    t_end = float(t_i[-1])
    _, qd, qdd = _evaluate(spline, grid, np.arange(0.0, t_end, VERIFY_DT))
    ratio_v = np.max(np.abs(qd) / lim.velocity)
    ratio_a = np.max(np.abs(qdd) / lim.acceleration)
    scale = max(1.0, float(ratio_v), float(np.sqrt(ratio_a))) * (1.0 + 1e-6)
    return TimedPath(wp, t_end * scale, scale, spline, grid)

"""toppra parameterisation: limits at 1 kHz, speed fraction, exact end points."""

from __future__ import annotations

import numpy as np
import pytest

from manip_system.planning.limits import JointLimits, iiwa14_limits
from manip_system.planning.timing import time_parameterize


@pytest.mark.parametrize("fraction", [1.0, 0.5])
@pytest.mark.parametrize("num_waypoints", [2, 4])
def test_trajectory_respects_limits_at_1khz(fraction, num_waypoints):
    rng = np.random.default_rng(num_waypoints)
    wp = rng.uniform(-1.5, 1.5, (num_waypoints, 7))
    lim = iiwa14_limits()
    traj = time_parameterize(wp, lim, fraction)
    ts = np.arange(0.0, traj.duration, 1e-3)
    q, qd, qdd = traj.sample(ts)
    assert np.max(np.abs(qd) / (fraction * lim.velocity)) <= 1.01
    assert np.max(np.abs(qdd) / (fraction**2 * lim.acceleration)) <= 1.01
    # Time-optimal: some joint actually uses (almost) its limit.
    assert np.max(np.abs(qd) / (fraction * lim.velocity)) > 0.9 or np.max(np.abs(qdd) / lim.acceleration) > 0.9 * fraction**2
    q_end, qd_end, _ = traj.sample(traj.duration)
    np.testing.assert_allclose(q_end, wp[-1], atol=1e-9)
    np.testing.assert_allclose(traj.sample(0.0)[0], wp[0], atol=1e-9)
    assert np.abs(qd_end).max() < 1e-9 and np.abs(qd[0]).max() < 1e-6


def test_half_speed_takes_longer():
    wp = np.stack([np.zeros(7), np.full(7, 0.8)])
    fast = time_parameterize(wp, iiwa14_limits(), 1.0).duration
    slow = time_parameterize(wp, iiwa14_limits(), 0.5).duration
    assert 1.8 * fast < slow < 2.2 * fast


def test_straight_path_stays_on_the_line():
    wp = np.stack([np.zeros(7), np.linspace(0.1, 1.0, 7)])
    traj = time_parameterize(wp, iiwa14_limits(), 1.0)
    q, _, _ = traj.sample(np.linspace(0, traj.duration, 50))
    s = q @ wp[1] / (wp[1] @ wp[1])
    np.testing.assert_allclose(q, s[:, None] * wp[1], atol=1e-9)


def test_degenerate_and_bad_input():
    traj = time_parameterize(np.zeros((2, 7)), iiwa14_limits(), 1.0)
    assert traj.duration == 0.0
    with pytest.raises(ValueError, match="waypoints"):
        time_parameterize(np.zeros((3, 6)), iiwa14_limits())
    with pytest.raises(ValueError, match="NaN"):
        time_parameterize(np.full((2, 7), np.nan), iiwa14_limits())
    with pytest.raises(ValueError, match="speed_fraction"):
        time_parameterize(np.eye(7)[:2], iiwa14_limits(), 0.0)
    with pytest.raises(ValueError, match="velocity"):
        JointLimits(np.ones(7), -np.ones(7), np.ones(7), np.ones(7))

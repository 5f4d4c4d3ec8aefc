"""After a put-back, pick candidates are ranked by whether the failed releases, moved with the new grasp,
are reachable (``SupervisorConfig.regrasp_reach``), with the stack's real IK."""

from __future__ import annotations

import numpy as np
import pytest
from _stubs import idle_mug_stack

from manip_system.systems import SupervisorConfig


def _pose(xyz) -> np.ndarray:
    X = np.diag([1.0, -1.0, -1.0, 1.0])  # z_G down
    X[:3, 3] = xyz
    return X


@pytest.fixture(scope="module")
def stack():
    return idle_mug_stack()


def test_releases_moved_with_a_new_grasp_are_counted_where_the_arm_reaches_them(stack):
    X_grasp = _pose((0.55, -0.25, 0.10))
    X_places = np.stack([_pose((0.60, 0.20, 0.35)), _pose((0.55, 0.15, 0.30))])
    q = np.asarray(stack.station.scenario.q0, dtype=float)
    same = X_grasp
    shifted = X_grasp.copy()
    shifted[:3, 3] += (0.05, 0.0, 0.0)  # 5 cm along the object: both releases move 5 cm
    far = X_grasp.copy()
    far[:3, 3] += (1.2, 0.0, 0.0)  # 1.2 m further along x: both releases out of reach
    counts = stack.supervisor._places_reached(np.stack([same, shifted, far]), ((X_grasp, X_places),), q)
    assert counts.tolist() == [2, 2, 0]
    # Two failed searches add up.
    twice = stack.supervisor._places_reached(np.stack([same, far]), ((X_grasp, X_places),) * 2, q)
    assert twice.tolist() == [4, 0]


def test_regrasp_reach_is_off_by_default_and_must_not_be_negative():
    assert SupervisorConfig().regrasp_reach == 0
    with pytest.raises(ValueError, match="regrasp_reach"):
        SupervisorConfig(regrasp_reach=-1)

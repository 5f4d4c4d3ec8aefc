"""Rigid poses for the learning tests: 4x4 matrices from a rotation vector and a position, and
points moved by them."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def pose(rotvec, p) -> np.ndarray:
    """``[4, 4]`` pose turning by ``rotvec`` [rad] and moving to ``p`` [m]."""
    X = np.eye(4)
    X[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    X[:3, 3] = p
    return X


def move(X: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """``xyz [N, 3]`` moved by the pose ``X``."""
    return xyz @ X[:3, :3].T + X[:3, 3]

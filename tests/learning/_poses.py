"""Rigid poses for the learning tests: 4x4 matrices from a rotation vector and a position,
points moved by them, and the angle between two lines."""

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


def line_angle(u: np.ndarray, v: np.ndarray) -> float:
    """Degrees between the lines along ``u`` and ``v`` (either way)."""
    return float(np.degrees(np.arccos(min(1.0, abs(float(u @ v)) / np.linalg.norm(u) / np.linalg.norm(v)))))

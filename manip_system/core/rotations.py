"""Rotations of directions and poses, numpy only: one place for the learned release refinement
(``learning/``) and the supervisor's release geometry (``systems/``), which both turn poses about
lines and points."""

from __future__ import annotations

import numpy as np


def rotation_about(direction: np.ndarray, angle: float) -> np.ndarray:
    """``[3, 3]`` rotation by ``angle`` [rad] about the unit ``direction`` (Rodrigues)."""
    u = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def rotation_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[3, 3]``: the least rotation taking the unit ``a`` onto the unit ``b`` (the identity where
    they are parallel to 1e-12, or opposite)."""
    v, c = np.cross(a, b), float(np.clip(a @ b, -1.0, 1.0))
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def rotated_about_point(X: np.ndarray, R: np.ndarray, point: np.ndarray) -> np.ndarray:
    """``[4, 4]``: the pose ``X`` followed by the rotation ``R [3, 3]`` about ``point [3]`` (both in
    the frame ``X`` is expressed in)."""
    out = np.array(X, dtype=np.float64)
    out[:3, :3] = R @ out[:3, :3]
    out[:3, 3] = R @ (out[:3, 3] - point) + point
    return out

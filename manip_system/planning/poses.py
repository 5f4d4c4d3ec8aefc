"""Validation of target poses and the key poses of grasp and place plans (numpy 4x4, frame names X_AB)."""

from __future__ import annotations

import numpy as np

from manip_system.planning.config import PlannerConfig

#: Tolerance on ``R^T R = I`` and ``det R = 1`` for a pose to count as rigid.
RIGID_TOLERANCE = 1e-6


def validate_pose(X: np.ndarray, name: str = "X_WG") -> np.ndarray:
    """Check that ``X`` is a finite rigid transform and return it as float64 with R re-orthonormalised.

    Args:
        X: ``[4, 4]`` homogeneous pose (or a Drake RigidTransform).
        name: what to call it in error messages.

    Returns:
        ``[4, 4]`` float64 copy whose rotation is exactly orthonormal.

    Raises:
        ValueError: wrong shape, NaN/inf entries, bottom row not (0, 0, 0, 1), or a rotation that is not
            orthonormal with determinant +1 (within 1e-6).
    """
    if hasattr(X, "GetAsMatrix4"):
        X = X.GetAsMatrix4()
    X = np.array(X, dtype=np.float64)
    if X.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 pose, got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name} contains NaN or infinite entries")
    if not np.allclose(X[3], (0.0, 0.0, 0.0, 1.0), atol=RIGID_TOLERANCE):
        raise ValueError(f"{name} is not homogeneous: bottom row is {X[3]}, expected [0, 0, 0, 1]")
    R = X[:3, :3]
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > RIGID_TOLERANCE or np.linalg.det(R) < 0:
        raise ValueError(
            f"{name} is not a rigid transform: |R^T R - I| = {err:.2e}, det R = {np.linalg.det(R):.4f}"
        )
    u, _, vt = np.linalg.svd(R)
    X[:3, :3] = u @ vt
    X[3] = (0.0, 0.0, 0.0, 1.0)
    return X


def validate_poses(X: np.ndarray, name: str = "X_WG") -> np.ndarray:
    """Validate a batch of poses ``[K, 4, 4]`` (K >= 1); see :func:`validate_pose`."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim == 2:
        X = X[None]
    if X.ndim != 3 or X.shape[1:] != (4, 4):
        raise ValueError(f"{name} must be [K, 4, 4], got shape {X.shape}")
    if X.shape[0] == 0:
        raise ValueError(f"{name} is empty: need at least one candidate pose")
    return np.stack([validate_pose(x, f"{name}[{i}]") for i, x in enumerate(X)])


def translate_in_G(X_WG: np.ndarray, dz: float) -> np.ndarray:
    """The pose moved by ``dz`` metres along its own +z_G axis (negative backs off)."""
    X = np.array(X_WG, dtype=np.float64)
    X[:3, 3] += dz * X[:3, 2]
    return X


def translate_in_W(X_WG: np.ndarray, p_W: np.ndarray) -> np.ndarray:
    """The pose moved by the world vector ``p_W`` ``[3]`` metres."""
    X = np.array(X_WG, dtype=np.float64)
    X[:3, 3] += np.asarray(p_W, dtype=np.float64)
    return X


def pick_key_poses(X_WG: np.ndarray, config: PlannerConfig) -> dict[str, np.ndarray]:
    """Pre-grasp, grasp and lift poses of a pick at grasp ``X_WG`` (already validated)."""
    return {
        "pregrasp": translate_in_G(X_WG, -config.pregrasp_offset),
        "grasp": np.array(X_WG),
        "lift": translate_in_W(X_WG, (0.0, 0.0, config.lift_height)),
    }


def place_key_poses(X_WG: np.ndarray, config: PlannerConfig) -> dict[str, np.ndarray]:
    """Pre-place, place and retreat poses of a place at gripper pose ``X_WG`` (already validated)."""
    if config.place_approach == "world_z":
        preplace = translate_in_W(X_WG, (0.0, 0.0, config.preplace_offset))
    else:
        preplace = translate_in_G(X_WG, -config.preplace_offset)
    return {
        "preplace": preplace,
        "place": np.array(X_WG),
        "retreat": translate_in_G(X_WG, -config.retreat_offset),
    }

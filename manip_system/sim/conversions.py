"""The one place where Drake types become numpy arrays and back (poses, point clouds)."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.perception import BaseField, Fields
from pydrake.perception import PointCloud as DrakePointCloud

from manip_system.core.types import PointCloud


def to_matrix(X: RigidTransform) -> np.ndarray:
    """A Drake RigidTransform as a 4x4 float64 matrix."""
    return np.array(X.GetAsMatrix4(), dtype=np.float64)


def to_rigid_transform(X: np.ndarray) -> RigidTransform:
    """A 4x4 homogeneous matrix as a Drake RigidTransform (the rotation is re-orthonormalised).

    Raises:
        ValueError: if ``X`` is not 4x4, not finite, or its rotation is far from orthonormal.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.shape != (4, 4) or not np.all(np.isfinite(X)):
        raise ValueError(f"a pose must be a finite 4x4 matrix, got shape {X.shape}")
    R = X[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ValueError("the pose's rotation block is not a proper rotation")
    return RigidTransform(RotationMatrix.ProjectToRotationMatrix(R), X[:3, 3])


def drake_to_cloud(pc: DrakePointCloud, frame: str = "W") -> PointCloud:
    """A Drake PointCloud (xyz, optional rgb) as a core PointCloud, dropping non-finite points."""
    xyz = np.asarray(pc.xyzs()).T.astype(np.float64)
    if pc.has_rgbs():
        rgb = np.asarray(pc.rgbs()).T.astype(np.float64) / 255.0
    else:
        rgb = np.full_like(xyz, 0.5)
    keep = np.all(np.isfinite(xyz), axis=1)
    return PointCloud(xyz[keep], rgb[keep], frame)


def cloud_to_drake(cloud: PointCloud) -> DrakePointCloud:
    """A core PointCloud as a Drake PointCloud with xyz and rgb fields."""
    pc = DrakePointCloud(len(cloud), Fields(BaseField.kXYZs | BaseField.kRGBs))
    if len(cloud):
        pc.mutable_xyzs()[:] = cloud.xyz.T.astype(np.float32)
        pc.mutable_rgbs()[:] = np.clip(np.round(cloud.rgb.T * 255.0), 0, 255).astype(np.uint8)
    return pc

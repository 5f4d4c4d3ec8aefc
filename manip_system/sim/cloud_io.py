"""Reading and writing point clouds as .ply files (Open3D), so clouds captured elsewhere can be used."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d

from manip_system.core.types import PointCloud


def write_ply(cloud: PointCloud, path: str | Path) -> Path:
    """Write ``cloud`` (xyz in metres, rgb in [0, 1]) to a binary .ply file and return its path."""
    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise ValueError(f"point cloud files must end in .ply: {path}")
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(cloud.xyz)
    pcd.colors = o3d.utility.Vector3dVector(cloud.rgb)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_point_cloud(str(path), pcd, write_ascii=False):
        raise OSError(f"could not write {path}")
    return path


def read_ply(path: str | Path, frame: str = "W") -> PointCloud:
    """Read a .ply point cloud; points without colour get grey.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file holds no points or non-finite coordinates.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"point cloud file not found: {path}")
    pcd = o3d.io.read_point_cloud(str(path))
    xyz = np.asarray(pcd.points, dtype=np.float64)
    if xyz.shape[0] == 0:
        raise ValueError(f"{path} holds no points (or is not a .ply point cloud)")
    rgb = np.asarray(pcd.colors, dtype=np.float64) if pcd.has_colors() else np.full_like(xyz, 0.5)
    return PointCloud(xyz, np.clip(rgb, 0.0, 1.0), frame)

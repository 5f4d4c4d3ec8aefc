"""The floor: the support surface (the table top, z = ``floor_z`` in W) that nothing passes through.

The scene cloud is cropped just above the table (``PerceptionConfig.crop_min``), so the learned
models never see it: a bi-equivariant model cannot tell a release standing on a raised tray from
its mirror image hanging under the tray's plate, gripper and all through the table. Whoever knows
where the table is (the station's scenario, the offline bench) can rule such poses out with
:func:`floor_clear`; the learned model itself stays equivariant and blind to it.
Numpy only.
"""

from __future__ import annotations

import numpy as np

#: How far under the floor a grasp-cloud point may reach before its pose counts as through it [m]
#: (the clouds' noise and voxels are a few millimetres).
FLOOR_MARGIN = 0.01


def floor_clear(X_WG: np.ndarray, grasp_xyz_G: np.ndarray, floor_z: float | None,
                margin: float = FLOOR_MARGIN) -> np.ndarray:
    """``[K]`` bool: whether the grasp cloud ``grasp_xyz_G [M, 3]`` (in G) placed at each pose
    ``X_WG [K, 4, 4]`` stays above the floor: no point lower than ``margin`` [m] under
    ``floor_z`` [m]; all True without a floor or a cloud."""
    X_WG = np.asarray(X_WG, dtype=np.float64).reshape(-1, 4, 4)
    grasp_xyz_G = np.asarray(grasp_xyz_G, dtype=np.float64).reshape(-1, 3)
    if floor_z is None or len(grasp_xyz_G) == 0:
        return np.ones(len(X_WG), dtype=bool)
    low = np.min(np.einsum("kj,mj->km", X_WG[:, 2, :3], grasp_xyz_G), axis=1) + X_WG[:, 2, 3]
    return low >= floor_z - margin


def check_floor(floor_z: float | None) -> float | None:
    """``floor_z`` as a float, or None; a ValueError for anything else."""
    if floor_z is None:
        return None
    if isinstance(floor_z, bool) or not isinstance(floor_z, (int, float, np.floating, np.integer)) \
            or not np.isfinite(floor_z):
        raise ValueError(f"floor_z must be a finite height [m] or None, got {floor_z!r}")
    return float(floor_z)

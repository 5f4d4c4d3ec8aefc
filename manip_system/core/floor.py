"""The floor: the support surface (the table top) that nothing passes through.

The scene cloud is cropped just above the table (``PerceptionConfig.crop_min``), so the learned
models never see it: a bi-equivariant model cannot tell a release standing on a raised tray from
its mirror image hanging under the tray's plate, gripper and all through the table. Poses through
the floor are ruled out with :func:`floor_clear`. The floor is either a height ``floor_z`` in W
(the table top, from whoever knows it: the station's scenario, the offline bench) or a
:class:`Floor`, any plane (the one :func:`manip_system.learning.support.support_plane` finds in
the scene cloud itself, which moves with the scene).
Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: How far under the floor a grasp-cloud point may reach before its pose counts as through it [m]
#: (the clouds' noise and voxels are a few millimetres).
FLOOR_MARGIN = 0.01


@dataclass(frozen=True)
class Floor:
    """The plane ``normal · x = offset`` in W, ``normal`` (unit) pointing up into the scene.

    Attributes:
        normal: ``[3]`` unit normal.
        offset: the plane's signed distance from W's origin along ``normal`` [m].
        margin: how far under the plane a grasp-cloud point may reach before its pose counts as
            through it [m] (:func:`floor_clear`).
    """

    normal: np.ndarray
    offset: float
    margin: float = FLOOR_MARGIN

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or not np.isfinite(self.offset) \
                or not np.isfinite(self.margin) or self.margin < 0:
            raise ValueError(f"Floor needs a finite [3] normal, offset and margin >= 0, got {self!r}")
        norm = float(np.linalg.norm(n))
        if abs(norm - 1.0) > 1e-6:
            raise ValueError(f"Floor.normal must be a unit vector, got length {norm:.6f}")
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "offset", float(self.offset))
        object.__setattr__(self, "margin", float(self.margin))

    @staticmethod
    def horizontal(z: float, margin: float = FLOOR_MARGIN) -> Floor:
        """The level floor at height ``z`` in W [m] (normal +z)."""
        return Floor(np.array([0.0, 0.0, 1.0]), z, margin)

    def height(self, xyz: np.ndarray) -> np.ndarray:
        """``[N]`` signed heights [m] of ``xyz [N, 3]`` above the plane."""
        return np.asarray(xyz, dtype=np.float64) @ self.normal - self.offset


def as_floor(floor: Floor | float | None, margin: float = FLOOR_MARGIN) -> Floor | None:
    """``floor`` as a :class:`Floor`: a height [m] is the level floor there with ``margin``."""
    if floor is None or isinstance(floor, Floor):
        return floor
    return Floor.horizontal(float(floor), margin)


def floor_clear(X_WG: np.ndarray, grasp_xyz_G: np.ndarray, floor: Floor | float | None,
                margin: float = FLOOR_MARGIN) -> np.ndarray:
    """``[K]`` bool: whether the grasp cloud ``grasp_xyz_G [M, 3]`` (in G) placed at each pose
    ``X_WG [K, 4, 4]`` stays above the floor: no point more than the margin [m] under it. The floor
    is a :class:`Floor` (with its own margin) or a height [m] in W (with ``margin``); all True
    without a floor or a cloud."""
    X_WG = np.asarray(X_WG, dtype=np.float64).reshape(-1, 4, 4)
    grasp_xyz_G = np.asarray(grasp_xyz_G, dtype=np.float64).reshape(-1, 3)
    floor = as_floor(floor, margin)
    if floor is None or len(grasp_xyz_G) == 0:
        return np.ones(len(X_WG), dtype=bool)
    n_G = np.einsum("i,kij->kj", floor.normal, X_WG[:, :3, :3])  # the normal in each G
    low = np.min(np.einsum("kj,mj->km", n_G, grasp_xyz_G), axis=1) + X_WG[:, :3, 3] @ floor.normal
    return low >= floor.offset - floor.margin


def check_floor(floor: Floor | float | None) -> Floor | float | None:
    """``floor`` as a float height or a :class:`Floor`, or None; a ValueError for anything else."""
    if floor is None or isinstance(floor, Floor):
        return floor
    if isinstance(floor, bool) or not isinstance(floor, (int, float, np.floating, np.integer)) \
            or not np.isfinite(floor):
        raise ValueError(f"floor_z must be a finite height [m], a Floor or None, got {floor!r}")
    return float(floor)

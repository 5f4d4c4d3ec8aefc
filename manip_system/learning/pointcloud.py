"""Torch point clouds for the learned model, validated at the boundary.

A :class:`PointCloud` holds ``xyz`` ``[N, 3]`` in metres and ``rgb`` ``[N, 3]`` in [0, 1], both on the
same device and of the same floating dtype. Scene clouds are expressed in the world frame W, grasp
clouds in the gripper frame G (see :mod:`manip_system.core.frames`).

>>> import torch
>>> pc = PointCloud(torch.zeros(4, 3), torch.full((4, 3), 0.5))
>>> len(pc), pc.dtype
(4, torch.float32)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from manip_system.core import types as core_types


def _as_tensor(x: object, name: str) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        return x
    try:
        a = np.asarray(x)
    except Exception as e:
        raise ValueError(
            f"PointCloud.{name} must be a tensor or array, got {type(x).__name__}"
        ) from e
    if a.dtype.kind not in "fiub":
        raise ValueError(f"PointCloud.{name} must hold numbers, got dtype {a.dtype}")
    return torch.as_tensor(a if a.dtype.kind == "f" else a.astype(np.float32))


@dataclass(frozen=True)
class PointCloud:
    """A coloured point cloud as torch tensors.

    Attributes:
        xyz: ``[N, 3]`` float positions in metres (N >= 1). Arrays and nested lists are converted
            (floating arrays keep their precision, others become float32).
        rgb: ``[N, 3]`` float colours in [0, 1], stored with the dtype and device of ``xyz``.

    Raises:
        ValueError: wrong shapes, an empty cloud, non-finite coordinates or colours outside [0, 1].
    """

    xyz: torch.Tensor
    rgb: torch.Tensor

    def __post_init__(self) -> None:
        xyz, rgb = _as_tensor(self.xyz, "xyz"), _as_tensor(self.rgb, "rgb")
        object.__setattr__(self, "xyz", xyz)
        object.__setattr__(self, "rgb", rgb)
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise ValueError(f"PointCloud.xyz must be [N, 3], got shape {tuple(xyz.shape)}")
        if xyz.shape[0] == 0:
            raise ValueError("PointCloud is empty: xyz has 0 points (need at least 1)")
        if tuple(rgb.shape) != tuple(xyz.shape):
            raise ValueError(
                f"PointCloud.rgb must be [N, 3] like xyz {tuple(xyz.shape)}, got {tuple(rgb.shape)}"
            )
        if not xyz.is_floating_point():
            raise ValueError(f"PointCloud.xyz must be a floating tensor, got {xyz.dtype}")
        if rgb.dtype != xyz.dtype or rgb.device != xyz.device:
            rgb = rgb.to(dtype=xyz.dtype, device=xyz.device)
            object.__setattr__(self, "rgb", rgb)
        if not bool(torch.isfinite(xyz).all()):
            raise ValueError("PointCloud.xyz contains NaN or infinite coordinates")
        if not bool(torch.isfinite(rgb).all()) or bool((rgb < 0).any()) or bool((rgb > 1).any()):
            raise ValueError(
                "PointCloud.rgb must be finite and in [0, 1], got values in "
                f"[{float(rgb.min()):.3g}, {float(rgb.max()):.3g}]"
            )

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @property
    def dtype(self) -> torch.dtype:
        return self.xyz.dtype

    @property
    def device(self) -> torch.device:
        return self.xyz.device

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> PointCloud:
        """Return the cloud on ``device`` with floating dtype ``dtype`` (unchanged where None)."""
        return PointCloud(
            self.xyz.to(device=device, dtype=dtype), self.rgb.to(device=device, dtype=dtype)
        )

    def transformed(self, X_AF: torch.Tensor) -> PointCloud:
        """Return the cloud re-expressed in frame A given the pose ``X_AF`` ``[4, 4]`` of its frame F."""
        if tuple(X_AF.shape) != (4, 4):
            raise ValueError(f"X_AF must be [4, 4], got {tuple(X_AF.shape)}")
        X_AF = X_AF.to(self.xyz)
        return PointCloud(self.xyz @ X_AF[:3, :3].T + X_AF[:3, 3], self.rgb)

    def permuted(self, index: torch.Tensor) -> PointCloud:
        """Return the points reordered (or selected) by ``index`` ``[M]``."""
        return PointCloud(self.xyz[index], self.rgb[index])

    @staticmethod
    def from_numpy(
        xyz: np.ndarray | core_types.PointCloud,
        rgb: np.ndarray | None = None,
        *,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> PointCloud:
        """Build from arrays ``xyz`` ``[N, 3]``, ``rgb`` ``[N, 3]`` or from a core (numpy) PointCloud.

        Args:
            xyz: positions in metres, or a :class:`manip_system.core.types.PointCloud`.
            rgb: colours in [0, 1]; required unless ``xyz`` is a core PointCloud.
            dtype: floating dtype of the result.
            device: torch device of the result.

        Returns:
            The validated torch cloud.
        """
        if isinstance(xyz, core_types.PointCloud):
            if rgb is not None:
                raise ValueError("rgb must be None when converting a core PointCloud")
            xyz, rgb = xyz.xyz, xyz.rgb
        if rgb is None:
            raise ValueError("PointCloud.from_numpy needs rgb [N, 3] with the xyz array")
        return PointCloud(
            torch.as_tensor(np.asarray(xyz), dtype=dtype, device=device),
            torch.as_tensor(np.asarray(rgb), dtype=dtype, device=device),
        )

    def to_numpy(self, frame: str = "W") -> core_types.PointCloud:
        """Return a float64 :class:`manip_system.core.types.PointCloud` in ``frame``."""
        return core_types.PointCloud(
            self.xyz.detach().cpu().double().numpy(),
            self.rgb.detach().cpu().double().numpy(),
            frame,
        )

"""Plain numpy data types shared by every layer."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class PointCloud:
    """A coloured point cloud in one named frame.

    Attributes:
        xyz: ``[N, 3]`` float64 positions in metres, in ``frame``.
        rgb: ``[N, 3]`` float64 colours in [0, 1].
        frame: name of the frame the points are expressed in ("W" for scene clouds,
            "G" for grasp clouds).
    """

    xyz: np.ndarray
    rgb: np.ndarray
    frame: str = "W"

    def __post_init__(self) -> None:
        xyz = np.asarray(self.xyz, dtype=np.float64)
        rgb = np.asarray(self.rgb, dtype=np.float64)
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise ValueError(f"PointCloud.xyz must be [N, 3], got shape {xyz.shape}")
        if rgb.shape != xyz.shape:
            raise ValueError(f"PointCloud.rgb must be [N, 3] like xyz {xyz.shape}, got {rgb.shape}")
        if not np.all(np.isfinite(xyz)):
            raise ValueError("PointCloud.xyz contains NaN or infinite coordinates")
        if rgb.size and (np.nanmin(rgb) < 0.0 or np.nanmax(rgb) > 1.0 or not np.all(np.isfinite(rgb))):
            raise ValueError("PointCloud.rgb must be finite and in [0, 1]")
        object.__setattr__(self, "xyz", xyz)
        object.__setattr__(self, "rgb", rgb)

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @staticmethod
    def empty(frame: str = "W") -> PointCloud:
        return PointCloud(np.zeros((0, 3)), np.zeros((0, 3)), frame)

    def transformed(self, X_AF: np.ndarray, frame: str) -> PointCloud:
        """Return the cloud re-expressed in frame A, given the pose ``X_AF`` of this cloud's frame F."""
        X_AF = np.asarray(X_AF, dtype=np.float64)
        if X_AF.shape != (4, 4):
            raise ValueError(f"X_AF must be 4x4, got {X_AF.shape}")
        return PointCloud(self.xyz @ X_AF[:3, :3].T + X_AF[:3, 3], self.rgb, frame)

    def select(self, mask_or_index: np.ndarray) -> PointCloud:
        return PointCloud(self.xyz[mask_or_index], self.rgb[mask_or_index], self.frame)


@dataclass(frozen=True)
class PoseProposals:
    """Ranked candidate gripper poses from a proposer, best first.

    Attributes:
        X_WG: ``[K, 4, 4]`` candidate poses of the gripper frame G in the world W.
        scores: ``[K]`` higher is better; sorted in decreasing order.
        stage: "pick" or "place".
        info: free-form timings and diagnostics.
    """

    X_WG: np.ndarray
    scores: np.ndarray
    stage: str = "pick"
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        X = np.asarray(self.X_WG, dtype=np.float64)
        s = np.asarray(self.scores, dtype=np.float64)
        if X.ndim != 3 or X.shape[1:] != (4, 4):
            raise ValueError(f"PoseProposals.X_WG must be [K, 4, 4], got {X.shape}")
        if s.shape != (X.shape[0],):
            raise ValueError(f"PoseProposals.scores must be [K] with K={X.shape[0]}, got {s.shape}")
        if len(s) > 1 and np.any(np.diff(s) > 0):
            raise ValueError("PoseProposals.scores must be sorted best first (non-increasing)")
        object.__setattr__(self, "X_WG", X)
        object.__setattr__(self, "scores", s)

    def __len__(self) -> int:
        return int(self.X_WG.shape[0])

    def take(self, index, scores=None) -> PoseProposals:
        """The candidates at ``index`` (ints, in the given order, which must keep the scores
        non-increasing, e.g. a subsequence); per-candidate ``info`` entries (lists, tuples or arrays
        of length K) follow them, the rest is copied. ``scores`` (one per index, non-increasing)
        replaces the taken candidates' scores, for a new ranking."""
        idx = np.asarray(index, dtype=np.int64).reshape(-1)
        K = len(self)
        info = {k: ([v[i] for i in idx] if isinstance(v, (list, tuple, np.ndarray)) and len(v) == K else v)
                for k, v in self.info.items()}
        return PoseProposals(self.X_WG[idx], self.scores[idx] if scores is None else scores, self.stage, info)

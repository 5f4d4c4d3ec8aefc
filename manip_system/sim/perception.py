"""From RGB-D images to a fused, cleaned scene point cloud in the world frame.

Each camera's depth pixels are back-projected into W; pixels whose render label belongs to the robot
or the gripper (grown by a small margin) are dropped, so the cloud never shows the robot. The fused
cloud is cropped to the workspace, voxel-downsampled and cleaned of stray edge points with Open3D's
statistical outlier removal.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from pydrake.common.value import AbstractValue
from pydrake.perception import PointCloud as DrakePointCloud
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F, ImageLabel16I, ImageRgba8U

from manip_system.core.types import PointCloud
from manip_system.sim.conversions import cloud_to_drake
from manip_system.sim.scenario import PerceptionConfig


@dataclass(frozen=True)
class CameraModel:
    """What back-projection needs of one camera: intrinsics and its pose X_WC in the world."""

    name: str
    info: CameraInfo
    X_WC: np.ndarray


@dataclass(frozen=True)
class GraspCrop:
    """A box fixed in the gripper frame G at pose ``X_WG``: what a grasp-cloud observation keeps.

    Attributes:
        X_WG: ``[4, 4]`` pose of G in W.
        lower, upper: box corners in G [m]; the default holds the WSG (back to 15 cm behind the
            pads) and a held object reaching up to 26 cm beyond them along +z_G and 13 cm sideways.
    """

    X_WG: np.ndarray
    lower: tuple[float, float, float] = (-0.13, -0.13, -0.16)
    upper: tuple[float, float, float] = (0.13, 0.13, 0.26)

    def contains(self, xyz_W: np.ndarray) -> np.ndarray:
        """``[N]`` bool: which world points lie in the box."""
        X_GW = np.linalg.inv(self.X_WG)
        p = xyz_W @ X_GW[:3, :3].T + X_GW[:3, 3]
        return np.all((p >= np.asarray(self.lower)) & (p <= np.asarray(self.upper)), axis=1)


def _grow(mask: np.ndarray, pixels: int) -> np.ndarray:
    """Dilate a boolean image by ``pixels`` in the 8-neighbourhood."""
    out = mask.copy()
    for _ in range(pixels):
        m = out.copy()
        m[1:, :] |= out[:-1, :]
        m[:-1, :] |= out[1:, :]
        m[:, 1:] |= out[:, :-1]
        m[:, :-1] |= out[:, 1:]
        out = m
    return out


def back_project(
    depth: np.ndarray,
    rgb: np.ndarray,
    camera: CameraModel,
    keep: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a depth image into world-frame points.

    Args:
        depth: ``[H, W]`` depth along the camera's +z [m]; inf or 0 where nothing was seen.
        rgb: ``[H, W, 3+]`` uint8 colours.
        camera: intrinsics and X_WC.
        keep: optional ``[H, W]`` boolean mask of pixels to use.

    Returns:
        ``(xyz [N, 3] in W, rgb [N, 3] in [0, 1])``.
    """
    info = camera.info
    h, w = depth.shape
    valid = np.isfinite(depth) & (depth > 0)
    if keep is not None:
        valid &= keep
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(np.float64)
    x = (u - info.center_x()) * z / info.focal_x()
    y = (v - info.center_y()) * z / info.focal_y()
    p_C = np.stack([x, y, z], axis=1)
    X = camera.X_WC
    p_W = p_C @ X[:3, :3].T + X[:3, 3]
    colors = rgb[v, u, :3].astype(np.float64) / 255.0
    return p_W, colors


def clean_cloud(xyz: np.ndarray, rgb: np.ndarray, config: PerceptionConfig) -> PointCloud:
    """Crop to the workspace, voxel-downsample and remove statistical outliers."""
    lo, hi = np.asarray(config.crop_min), np.asarray(config.crop_max)
    inside = np.all((xyz >= lo) & (xyz <= hi), axis=1)
    xyz, rgb = xyz[inside], rgb[inside]
    if len(xyz) == 0:
        return PointCloud.empty("W")
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(xyz)
    pcd.colors = o3d.utility.Vector3dVector(rgb)
    if config.voxel_size > 0:
        pcd = pcd.voxel_down_sample(config.voxel_size)
    if config.outlier_neighbors > 0 and len(pcd.points) > config.outlier_neighbors:
        pcd, _ = pcd.remove_statistical_outlier(config.outlier_neighbors, config.outlier_std_ratio)
    return PointCloud(
        np.asarray(pcd.points, dtype=np.float64),
        np.clip(np.asarray(pcd.colors, dtype=np.float64), 0.0, 1.0),
        "W",
    )


class ScenePerception(LeafSystem):
    """Turns the cameras' depth, colour and label images into point clouds in the world frame.

    Input ports, per camera ``NAME``: ``NAME.depth_image`` (ImageDepth32F), ``NAME.rgb_image``
    (ImageRgba8U), ``NAME.label_image`` (ImageLabel16I).
    Output ports: ``NAME.point_cloud`` per camera (raw, robot removed, world frame) and
    ``scene_point_cloud`` (fused and cleaned), all Drake ``PointCloud`` with xyz and rgb.
    Images are rendered only when one of these outputs is evaluated.
    """

    def __init__(
        self,
        cameras: Sequence[CameraModel],
        robot_labels: Sequence[int],
        config: PerceptionConfig,
        *,
        gripper_labels: Sequence[int] = (),
    ) -> None:
        super().__init__()
        self._cameras = list(cameras)
        self._robot_labels = np.array(sorted(set(int(v) for v in robot_labels)), dtype=np.int32)
        # The arm without the gripper: what a grasp-cloud observation removes.
        self._arm_labels = np.setdiff1d(self._robot_labels, np.asarray(gripper_labels, dtype=np.int32))
        self._config = config
        self._ports = {}
        for cam in self._cameras:
            self._ports[cam.name] = (
                self.DeclareAbstractInputPort(f"{cam.name}.depth_image", AbstractValue.Make(ImageDepth32F())),
                self.DeclareAbstractInputPort(f"{cam.name}.rgb_image", AbstractValue.Make(ImageRgba8U())),
                self.DeclareAbstractInputPort(f"{cam.name}.label_image", AbstractValue.Make(ImageLabel16I())),
            )
            self.DeclareAbstractOutputPort(
                f"{cam.name}.point_cloud",
                lambda: AbstractValue.Make(DrakePointCloud()),
                lambda context, output, cam=cam: output.set_value(
                    cloud_to_drake(PointCloud(*self.camera_points(context, cam.name), "W"))
                ),
            )
        self.DeclareAbstractOutputPort(
            "scene_point_cloud",
            lambda: AbstractValue.Make(DrakePointCloud()),
            lambda context, output: output.set_value(cloud_to_drake(self.scene_cloud(context))),
        )

    @property
    def config(self) -> PerceptionConfig:
        return self._config

    @property
    def robot_labels(self) -> np.ndarray:
        """Render labels of the arm and gripper, whose pixels never reach the scene cloud."""
        return self._robot_labels.copy()

    def camera_points(self, context, name: str, *, keep_gripper: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """World-frame ``(xyz, rgb)`` seen by camera ``name``, robot pixels removed, not cleaned.

        With ``keep_gripper`` only the arm's pixels are removed (for grasp-cloud observations).
        """
        cam = next(c for c in self._cameras if c.name == name)
        depth_port, rgb_port, label_port = self._ports[name]
        depth = np.asarray(depth_port.Eval(context).data)[..., 0]
        rgb = np.asarray(rgb_port.Eval(context).data)
        label = np.asarray(label_port.Eval(context).data)[..., 0]
        removed = np.isin(label, self._arm_labels if keep_gripper else self._robot_labels)
        keep = ~_grow(removed, self._config.robot_margin_px)
        return back_project(depth, rgb, cam, keep)

    def _fused(self, context, keep_gripper: bool = False) -> tuple[np.ndarray, np.ndarray]:
        parts = [self.camera_points(context, c.name, keep_gripper=keep_gripper) for c in self._cameras]
        xyz = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, 3))
        rgb = np.concatenate([p[1] for p in parts]) if parts else np.zeros((0, 3))
        return xyz, rgb

    def scene_cloud(self, context, *, exclude: GraspCrop | None = None) -> PointCloud:
        """The fused, cropped, downsampled and cleaned scene cloud (core PointCloud, frame W).

        Args:
            exclude: drop the points inside this box around the gripper (the held object).
        """
        xyz, rgb = self._fused(context)
        if exclude is not None:
            keep = ~exclude.contains(xyz)
            xyz, rgb = xyz[keep], rgb[keep]
        return clean_cloud(xyz, rgb, self._config)

    def grasp_cloud(self, context, crop: GraspCrop) -> PointCloud:
        """The gripper and whatever it holds, as the cameras see it, in the gripper frame G.

        The arm's pixels are removed, the points inside ``crop`` (a box fixed in G) are kept,
        downsampled and cleaned like the scene cloud, and expressed in G.
        """
        xyz, rgb = self._fused(context, keep_gripper=True)
        inside = crop.contains(xyz)
        X_GW = np.linalg.inv(crop.X_WG)
        p_G = xyz[inside] @ X_GW[:3, :3].T + X_GW[:3, 3]
        big = 1e3  # the crop already bounds the points; no workspace crop in G
        cfg = PerceptionConfig(
            crop_min=(-big, -big, -big), crop_max=(big, big, big), voxel_size=self._config.voxel_size,
            outlier_neighbors=self._config.outlier_neighbors, outlier_std_ratio=self._config.outlier_std_ratio,
        )
        cloud = clean_cloud(p_G, rgb[inside], cfg)
        return PointCloud(cloud.xyz, cloud.rgb, "G")

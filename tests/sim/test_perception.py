"""The fused scene cloud: near every object's surface, never on the robot, finite, coloured; .ply IO."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from manip_system.core.types import PointCloud
from manip_system.sim.cloud_io import read_ply, write_ply
from manip_system.sim.conversions import drake_to_cloud
from manip_system.sim.perception import back_project, clean_cloud
from manip_system.sim.scenario import PerceptionConfig
from manip_system.sim.station import build_station
from manip_system.sim.tasks import sample_task_scenario


@pytest.fixture(scope="module", params=["mug_on_hanger", "bottle_on_tray"])
def observed(request):
    station = build_station(sample_task_scenario(request.param, seed=3))
    context = station.diagram.CreateDefaultContext()
    cloud = drake_to_cloud(station.diagram.GetOutputPort("scene_point_cloud").Eval(context))
    return station, context, cloud


def _distances_to_instances(station, context, xyz, instances, threshold=0.05):
    """For every point, the smallest signed distance to any proximity geometry of ``instances``."""
    query = station.diagram.GetOutputPort("query_object").Eval(context)
    inspector = query.inspector()
    plant = station.plant
    wanted = {int(i) for i in instances}
    best = np.full(len(xyz), np.inf)
    for k, p in enumerate(xyz):
        try:
            results = query.ComputeSignedDistanceToPoint(p, threshold)
        except RuntimeError:
            # Drake cannot measure points near the iiwa's wrist meshes; they do not count as on an object.
            continue
        for d in results:
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(d.id_G))
            if body is not None and int(body.model_instance()) in wanted:
                best[k] = min(best[k], d.distance)
    return best


def test_cloud_is_finite_coloured_and_cropped(observed) -> None:
    station, _, cloud = observed
    assert len(cloud) > 500
    assert np.all(np.isfinite(cloud.xyz))
    assert cloud.rgb.min() >= 0.0 and cloud.rgb.max() <= 1.0
    cfg = station.scenario.perception
    assert np.all(cloud.xyz >= np.asarray(cfg.crop_min) - 1e-9)
    assert np.all(cloud.xyz <= np.asarray(cfg.crop_max) + 1e-9)
    # Voxel downsampling: no two points closer than a fraction of the voxel.
    from scipy.spatial import cKDTree

    d, _ = cKDTree(cloud.xyz).query(cloud.xyz, k=2)
    assert np.median(d[:, 1]) > 0.5 * cfg.voxel_size


def test_cloud_covers_every_object_surface(observed) -> None:
    station, context, cloud = observed
    for name, instance in station.objects.items():
        dist = _distances_to_instances(station, context, cloud.xyz, [instance])
        near = np.abs(dist) < 0.005
        assert near.sum() >= 20, f"only {near.sum()} points within 5 mm of {name}"


def test_cloud_has_no_robot_points(observed) -> None:
    from manip_system.planning.collision import CollisionModel

    station, context, cloud = observed
    # The planner's sphere model of the arm and gripper (it bounds every link, wrist meshes included,
    # which Drake's point-distance query cannot measure).
    model = CollisionModel(
        station.diagram, station.plant, station.scene_graph, iiwa=station.robot.iiwa, wsg=station.robot.wsg
    )
    near = model.robot_points_mask(cloud.xyz, np.asarray(station.scenario.q0), pad=0.01)
    assert not near.any(), f"{near.sum()} points within 1 cm of the robot's bounding spheres"
    # The check itself sees robot points: the WSG body's origin (inside its palm) is flagged.
    from manip_system.core.frames import X_GB

    probe = (model.X_WG(np.asarray(station.scenario.q0)) @ X_GB)[:3, 3]
    assert model.robot_points_mask(probe[None], np.asarray(station.scenario.q0), pad=0.01).all()
    # The robot is in view of the cameras, so the removal is doing real work.
    assert any(
        np.isin(
            np.asarray(station.diagram.GetOutputPort(f"{c.name}.label_image").Eval(context).data),
            station.perception.robot_labels,
        ).any()
        for c in station.cameras
    )


def test_back_projection_of_a_plane() -> None:
    from pydrake.systems.sensors import CameraInfo

    from manip_system.sim.perception import CameraModel

    info = CameraInfo(64, 48, 0.8)
    X_WC = np.eye(4)
    X_WC[:3, 3] = (0.1, 0.2, 0.3)
    depth = np.full((48, 64), 0.7, dtype=np.float32)
    depth[0, 0] = np.inf
    rgb = np.zeros((48, 64, 4), dtype=np.uint8)
    rgb[..., 0] = 255
    xyz, colors = back_project(depth, rgb, CameraModel("c", info, X_WC))
    assert xyz.shape == (48 * 64 - 1, 3)
    assert np.allclose(xyz[:, 2], 0.3 + 0.7)
    assert np.allclose(colors, [1.0, 0.0, 0.0])
    # The image centre ray is the optical axis.
    centre = np.abs(xyz[:, :2] - (0.1, 0.2)).sum(axis=1).min()
    assert centre < 0.7 * 1.0 / info.focal_x()


def test_clean_cloud_removes_an_outlier_and_downsamples() -> None:
    rng = np.random.default_rng(0)
    xyz = np.column_stack([rng.uniform(0.4, 0.6, 4000), rng.uniform(-0.1, 0.1, 4000), np.full(4000, 0.05)])
    xyz = np.vstack([xyz, [[0.5, 0.0, 0.4]]])  # a stray point far above the patch
    cloud = clean_cloud(xyz, np.full_like(xyz, 0.5), PerceptionConfig(voxel_size=0.01))
    assert np.all(cloud.xyz[:, 2] < 0.1)
    assert 300 < len(cloud) < 500  # a 20 x 20 cm patch at 1 cm voxels


def test_ply_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    cloud = PointCloud(rng.normal(size=(100, 3)), rng.uniform(size=(100, 3)))
    back = read_ply(write_ply(cloud, tmp_path / "c.ply"))
    assert np.allclose(back.xyz, cloud.xyz, atol=1e-6)
    assert np.allclose(back.rgb, cloud.rgb, atol=1 / 255 + 1e-6)
    with pytest.raises(FileNotFoundError, match="nope.ply"):
        read_ply(tmp_path / "nope.ply")
    with pytest.raises(ValueError, match=".ply"):
        write_ply(cloud, tmp_path / "c.txt")

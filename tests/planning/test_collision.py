"""Collision model: sphere covers, fixtures, cloud obstacles, held objects, targets inside obstacles."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import Box, Cylinder
from pydrake.math import RigidTransform, RollPitchYaw

from manip_system.planning.benchmark import box_surface_points
from manip_system.planning.benchmark import grasp_at as grasp
from manip_system.planning.collision import (
    FixtureDistance,
    ObstacleCloud,
    shape_to_spheres,
    voxel_downsample,
)
from manip_system.planning.ik import RejectReason
from manip_system.planning.paths import check_path, densify


def _inside_some_sphere(points, centres, radii):
    d = np.linalg.norm(points[:, None] - centres[None], axis=2)
    return np.all(np.any(d <= radii[None] + 1e-9, axis=1))


@pytest.mark.parametrize("shape", [Box(0.146, 0.0725, 0.05), Box(0.012, 0.082, 0.02), Cylinder(0.1, 0.29)])
def test_spheres_contain_the_shape(shape):
    X = RigidTransform(RollPitchYaw(0.3, -0.2, 0.5), [0.1, -0.2, 0.3])
    centres, radii = shape_to_spheres(shape, X)
    rng = np.random.default_rng(0)
    if isinstance(shape, Box):
        half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
        p_S = rng.uniform(-half, half, (2000, 3))
        corners = np.array(np.meshgrid(*[[-h, h] for h in half])).reshape(3, -1).T
        p_S = np.vstack([p_S, corners])
    else:
        r, z = shape.radius() * np.sqrt(rng.uniform(0, 1, 2000)), rng.uniform(-0.145, 0.145, 2000)
        th = rng.uniform(0, 2 * np.pi, 2000)
        p_S = np.stack([r * np.cos(th), r * np.sin(th), z], 1)
    p_B = p_S @ X.rotation().matrix().T + X.translation()
    assert _inside_some_sphere(p_B, centres, radii)


def test_fixture_distance_of_a_box():
    X = np.eye(4)
    X[:3, 3] = (1.0, 0.0, 0.0)
    fd = FixtureDistance([(Box(0.2, 0.2, 0.2), X)])
    d = fd(np.array([[1.0, 0.0, 0.0], [1.3, 0.0, 0.0], [1.0, 0.0, 0.15], [1.2, 0.2, 0.1]]))
    np.testing.assert_allclose(d, [-0.1, 0.2, 0.05, np.sqrt(0.1**2 + 0.1**2)], atol=1e-12)


def test_voxel_downsample_keeps_one_point_per_voxel():
    xyz = np.random.default_rng(1).uniform(0, 0.1, (5000, 3))
    out = voxel_downsample(xyz, 0.05)
    assert out.shape == (8, 3)


def test_free_configuration_and_cloud_collision(fresh_planner, q_start):
    m = fresh_planner.model
    assert m.check(q_start) is None
    X = m.X_WG(q_start)
    p = X[:3, 3]
    # A small box between the open fingers is no collision; the same box at the palm is.
    between = ObstacleCloud(box_surface_points(p, (0.04, 0.04, 0.04), 0.005), 0.01)
    assert m.check(q_start, cloud=between) is None
    palm = ObstacleCloud(box_surface_points(p - 0.13 * X[:3, 2], (0.04, 0.04, 0.04), 0.005), 0.01)
    hit = m.check(q_start, cloud=palm)
    assert hit is not None and hit.kind == "cloud" and hit.body == "body"
    far = ObstacleCloud(box_surface_points(p + [0, 0, 0.4], (0.04, 0.04, 0.04), 0.005), 0.01)
    assert m.check(q_start, cloud=far) is None


def test_target_inside_fixture_is_rejected_with_reason(fresh_planner, q_start, post):
    centre = np.array(post[0])
    out = fresh_planner.plan_pick(grasp(centre[0], centre[1], 0.3), q_start)
    assert out.reason is RejectReason.COLLISION
    assert out.where in ("grasp", "pregrasp")
    assert out.collision is not None and "fixture" in out.collision.kind


def test_target_inside_cloud_obstacle_is_rejected_with_reason(fresh_planner, q_start):
    cloud = box_surface_points((0.5, -0.2, 0.1), (0.2, 0.2, 0.2), 0.01)
    out = fresh_planner.plan_pick(grasp(0.5, -0.2, 0.19), q_start, cloud_xyz_W=cloud)
    assert out.reason is RejectReason.COLLISION and out.where == "grasp"
    assert "scene cloud" in out.detail


def test_held_object_collides_with_fixture(fresh_planner):
    m = fresh_planner.model
    res = fresh_planner.ik.solve(grasp(0.55, 0.2, 0.25, np.pi / 2), np.zeros(7) + [0, 0.3, 0, -1.6, 0, 1.2, 0])
    assert res.success
    assert m.check(res.q) is None
    # A 10 cm long object sticking out along +y_W (towards the post) from the gripper.
    xs = np.linspace(0.0, 0.15, 16)
    m.attach_object(np.stack([xs, np.zeros_like(xs), np.zeros_like(xs)], 1))  # along x_G = +y_W
    hit = m.check(res.q)
    assert hit is not None and hit.kind == "held_fixture"
    assert m.check(res.q, check_held=False) is None
    m.detach_object()
    assert m.check(res.q) is None


def test_path_checks_are_at_most_one_centimetre_apart(fresh_planner, q_start):
    m = fresh_planner.model
    q_b = q_start + np.array([0.8, 0.3, -0.4, 0.5, 0.6, -0.5, 1.0])
    qs, step = densify(m, np.stack([q_start, q_b]), 0.01)
    p = m.p_WG_batch(qs)
    assert np.linalg.norm(np.diff(p, axis=0), axis=1).max() <= 0.01 + 1e-12
    assert step <= 0.01
    assert len(qs) > 20
    chk = check_path(m, np.stack([q_start, q_b]), cloud=None, resolution=0.01)
    assert chk.free and chk.max_ee_step <= 0.01


def test_bad_cloud_input_raises():
    with pytest.raises(ValueError, match="NaN"):
        ObstacleCloud(np.array([[0.0, np.nan, 0.0]]), 0.01)
    with pytest.raises(ValueError, match=r"\[N, 3\]"):
        ObstacleCloud(np.zeros((4, 2)), 0.01)


def test_held_object_collides_with_the_arm(fresh_planner, q_start):
    m = fresh_planner.model
    X_WG = m.X_WG(q_start)
    # A long rod from the gripper back towards the robot base (along world -x): it reaches the elbow links.
    p_W = X_WG[:3, 3] + np.linspace(0.0, 1.0, 40)[:, None] * (np.array([0.0, 0.0, 0.45]) - X_WG[:3, 3])
    X_GW = np.linalg.inv(X_WG)
    m.attach_object(p_W @ X_GW[:3, :3].T + X_GW[:3, 3])
    hit = m.check(q_start)
    m.detach_object()
    assert hit is not None and hit.kind == "held_self" and hit.other.startswith("iiwa_link_")

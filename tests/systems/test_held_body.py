"""The held mug's body fitted as a cylinder (synthetic clouds), and the supervisor setting aside a
release that would run the peg through it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _stubs import idle_mug_stack

from manip_system.core.rotations import rotation_about
from manip_system.core.types import PointCloud, PoseProposals
from manip_system.planning.plans import Plan, Rejection
from manip_system.sim.objects import Mug
from manip_system.systems import SupervisorConfig
from manip_system.systems import supervisor as sup_mod
from manip_system.systems.full_stack import default_supervisor_config
from manip_system.systems.held_body import (
    BODY_MARGIN,
    Body,
    Hole,
    fit_body,
    fit_hole,
    hang_slide,
    line_distance,
    peg_through_body,
    thread_on_peg,
    threaded,
)
from manip_system.systems.release_seat import beyond_fingers
from manip_system.systems.release_turns import Axis
from manip_system.systems.supervisor import SupervisorState

RNG = np.random.default_rng(5)
RADIUS = 0.04


def _mug_G(tilt_deg: float = 8.0, half_view: bool = True, n: int = 700) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mug held at its rim, as a partial cloud in G: the body's side (radius 4 cm, 3 to 10 cm
    beyond the pads, its axis tilted ``tilt_deg`` from z_G about x_G and 4 cm off G's origin along
    y_G), seen from one side only with ``half_view``, plus a handle: a bar 6 to 7 cm from the axis.
    Returns (points, axis point, axis direction)."""
    R = rotation_about(np.array([1.0, 0.0, 0.0]), np.radians(tilt_deg))
    origin = np.array([0.0, -RADIUS, 0.0])
    phi = RNG.uniform(-np.pi / 2, np.pi / 2, n) if half_view else RNG.uniform(0, 2 * np.pi, n)
    z = RNG.uniform(0.03, 0.10, n)
    side = np.stack([RADIUS * np.cos(phi), RADIUS * np.sin(phi), z], axis=1)
    bar = np.stack([RNG.uniform(0.06, 0.07, 80), RNG.uniform(-0.006, 0.006, 80), RNG.uniform(0.04, 0.09, 80)], axis=1)
    pts = np.concatenate([side, bar]) + RNG.normal(0.0, 0.0007, (n + 80, 3))
    return pts @ R.T + origin, origin, R[:, 2]


@pytest.mark.parametrize("tilt_deg,half_view", [(0.0, False), (8.0, True), (15.0, True)])
def test_the_body_axis_and_radius_are_found(tilt_deg, half_view) -> None:
    pts, p, u = _mug_G(tilt_deg, half_view)
    body = fit_body(pts)
    assert body is not None
    angle = np.degrees(np.arccos(min(1.0, abs(float(body.direction @ u)))))
    assert angle < 4.0, angle
    assert line_distance(body.point, body.direction, p, u) < 0.004
    assert abs(body.radius - RADIUS) < 0.003, body.radius
    assert body.inliers > 0.6


def test_no_body_from_too_few_points_or_a_flat_patch() -> None:
    assert fit_body(_mug_G()[0][:30]) is None
    flat = np.stack([RNG.uniform(-0.05, 0.05, 500), RNG.uniform(-0.05, 0.05, 500), np.full(500, 0.05)], axis=1)
    assert fit_body(flat) is None  # no circle of a mug's radius holds most of a plane's points


def test_line_distance_and_the_peg_in_body_radii() -> None:
    assert line_distance(np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 0.0, 0.3]), np.array([0, 1.0, 0])) == \
        pytest.approx(0.3)
    assert line_distance(np.zeros(3), np.array([1.0, 0, 0]), np.array([5.0, 0.2, 0]), np.array([1.0, 0, 0])) == \
        pytest.approx(0.2)
    pts, _, _ = _mug_G(0.0, False)
    body = fit_body(pts)
    X = np.eye(4)
    X[:3, 3] = (0.5, 0.0, 0.3)
    axis_W = X[:3, :3] @ body.point + X[:3, 3]
    # a peg along x_W through the body's axis, and one through the handle's hole (1.6 radii out)
    assert peg_through_body(body, X, axis_W + [0, 0, 0.06], np.array([1.0, 0, 0])) < 0.1
    hole = axis_W + [0.0, 0.0, 0.06] + [0.0, 1.6 * body.radius, 0.0]
    assert peg_through_body(body, X, hole, np.array([1.0, 0, 0])) == pytest.approx(1.6, abs=0.1)


def test_the_body_test_and_the_slides_are_set_for_the_mug_only_and_checked() -> None:
    assert SupervisorConfig().place_min_body_radii is None
    assert default_supervisor_config("mug_on_hanger").place_min_body_radii == 0.5
    assert default_supervisor_config("bottle_on_tray").place_min_body_radii is None
    assert default_supervisor_config("mug_on_hanger").place_slides_m == (0.01, -0.01, 0.02, -0.02)
    assert default_supervisor_config("bottle_on_tray").place_slides_m == ()
    with pytest.raises(ValueError, match="place_min_body_radii"):
        SupervisorConfig(place_min_body_radii=0.0)


@pytest.fixture(scope="module")
def stack():
    return idle_mug_stack()


def test_a_release_with_the_peg_through_the_body_is_planned_last(stack, monkeypatch) -> None:
    """A peg along x_W: the first candidate holds the mug with its axis crossing the peg's, the
    second 1.6 body radii beside it (the handle's hole). The second is planned first; alone, the
    first is still planned, after the set-aside search."""
    held_G, _, _ = _mug_G(0.0, True)
    body = fit_body(beyond_fingers(held_G, margin=0.02))
    peg_point, peg_dir = np.array([0.5, -0.2, 0.35]), np.array([1.0, 0.0, 0.0])
    down = np.diag([1.0, -1.0, -1.0, 1.0])

    def release(offset: float) -> np.ndarray:
        X = down.copy()
        X[:3, 3] = peg_point + [0.0, offset, 0.0] - down[:3, :3] @ body.point  # body axis through it
        return X

    monkeypatch.setattr(sup_mod, "peg_axis", lambda X, held, scene, **kw: Axis(peg_point, peg_dir, 40))
    planned = []

    def plan_place(X_WG, q_current, **kw):
        planned.append(round(float(X_WG[1, 3]), 4))
        return Plan("place", (), (), (), 1.0)

    monkeypatch.setattr(stack.planner, "plan_place", plan_place)
    monkeypatch.setattr(stack.supervisor, "config", dataclasses.replace(
        stack.supervisor.config, place_max_inside=None, place_min_body_radii=0.5, place_down_cone_deg=None,
        place_thread_hole=False))
    pick = Plan("pick", (), (), (), 0.0, held_object_xyz_G=held_G)
    scene = RNG.uniform((0.3, -0.4, 0.0), (0.6, -0.1, 0.01), (200, 3))
    s = SupervisorState(pick_plan=pick, scene=PointCloud(scene, np.full_like(scene, 0.5), frame="W"),
                        grasp=PointCloud(held_G, np.full_like(held_G, 0.5), frame="G"))
    context = stack.supervisor.GetMyContextFromRoot(stack.context)
    X = np.stack([release(0.0), release(1.6 * body.radius)])
    assert peg_through_body(body, X[0], peg_point, peg_dir) < 0.1
    assert peg_through_body(body, X[1], peg_point, peg_dir) == pytest.approx(1.6, abs=0.05)
    plan, index, _, rejections, _ = stack.supervisor._plan_place(context, s, PoseProposals(X, np.array([1.0, 0.9]),
                                                                                          "place", {}))
    assert isinstance(plan, Plan) and index == 1
    assert planned == [pytest.approx(X[1, 1, 3], abs=1e-4)]  # the first was never planned
    assert len(rejections) == 1 and isinstance(rejections[0], Rejection) and rejections[0].index == 0
    assert "body radii" in rejections[0].detail and rejections[0].where == "placing_motion"
    planned.clear()
    plan, index, _, _, _ = stack.supervisor._plan_place(context, s, PoseProposals(X[:1], np.ones(1), "place", {}))
    assert isinstance(plan, Plan) and index == 0 and planned == [pytest.approx(X[0, 1, 3], abs=1e-4)]


def _mug_cloud_G(mug: Mug, phi: float, view_O: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A grasp cloud in G of ``mug`` held by the rim grasp at azimuth ``phi``, tilted 6 degrees in
    the fingers: the body's side and the handle's tube where they face one of two cameras, along
    ``view_O`` (in O) and 90 degrees from it about z_O, 0.7 mm of noise, and the fingers' and
    palm's points. Returns (points, X_GH)."""
    z = rng.uniform(0.0, mug.height, 3000)
    a = rng.uniform(0.0, 2 * np.pi, 3000)
    n_side = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    side = mug.radius * n_side + np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    line = mug.handle_centreline()
    k = rng.integers(0, len(line) - 1, 450)  # points in proportion to the areas
    t = rng.uniform(0.0, 1.0, 450)[:, None]
    c = line[k] * (1 - t) + line[k + 1] * t
    tangent = line[k + 1] - line[k]
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    n_bar = np.cross(tangent, rng.normal(size=(450, 3)))
    n_bar /= np.linalg.norm(n_bar, axis=1, keepdims=True)
    bar = c + mug.handle_bar * n_bar
    pts = np.concatenate([side, bar])
    normals = np.concatenate([n_side, n_bar])
    view_2 = np.array([-view_O[1], view_O[0], view_O[2]])
    seen = ((normals @ view_O > 0.1) | (normals @ view_2 > 0.1)) & ~((np.linalg.norm(pts[:, :2], axis=1) < mug.radius - 1e-6) & (pts[:, 2] > 0))
    X_OG = mug.rim_grasp(phi)
    tilt = np.eye(4)
    tilt[:3, :3] = rotation_about(np.array([0.0, 1.0, 0.0]), np.radians(6.0))
    X_GO = tilt @ np.linalg.inv(X_OG)
    obj = pts[seen] @ X_GO[:3, :3].T + X_GO[:3, 3]
    fingers = rng.uniform((-0.03, -0.01, -0.05), (0.03, 0.01, 0.014), (300, 3))
    palm = rng.uniform((-0.07, -0.02, -0.09), (0.07, 0.02, -0.05), (300, 3))
    cloud = np.concatenate([obj + rng.normal(0.0, 0.0007, obj.shape), fingers, palm])
    return cloud, X_GO @ mug.X_OH


@pytest.mark.parametrize("split,seed,phi,view_deg", [("seen", 0, np.pi, 90.0), ("unseen", 1, 2.5, 60.0),
                                                     ("unseen", 2, 3.6, 120.0), ("unseen", 3, np.pi, 45.0)])
def test_the_handle_hole_is_found_in_the_grasp_cloud(split, seed, phi, view_deg) -> None:
    """Seen and unseen mugs, seen from one side (``view_deg`` from the handle's direction, in the
    mug's horizontal plane): the hole's centre within 6 mm, its axis within 6 degrees."""
    rng = np.random.default_rng(seed)
    mug = Mug.sample(rng, split)
    view = np.array([np.cos(np.radians(view_deg)), np.sin(np.radians(view_deg)), 0.2])
    cloud, X_GH = _mug_cloud_G(mug, phi, view / np.linalg.norm(view), rng)
    body = fit_body(beyond_fingers(cloud, margin=0.02))
    assert body is not None
    hole = fit_hole(cloud, body)
    assert hole is not None and hole.num_points >= 8
    assert np.linalg.norm(hole.centre - X_GH[:3, 3]) < 0.006, hole.centre - X_GH[:3, 3]
    angle = np.degrees(np.arccos(min(1.0, abs(float(hole.axis @ X_GH[:3, 2])))))
    assert angle < 6.0, angle


def test_no_hole_without_handle_points() -> None:
    pts, _, _ = _mug_G(0.0, False)
    body_only = pts[:700]  # the side, no bar
    body = fit_body(body_only)
    assert fit_hole(body_only, body) is None


def test_a_threaded_release_puts_the_hole_on_the_peg_by_the_least_motion() -> None:
    body = Body(np.array([0.0, 0.02, 0.05]), np.array([0.0, 0.0, 1.0]), 0.04, 0.9)
    hole = Hole(np.array([0.01, 0.06, 0.05]), np.array([0.0, 0.0, 1.0]), 40, body)
    X = np.eye(4)
    X[:3, :3] = rotation_about(np.array([0.3, -0.5, 0.8]), 2.0)
    X[:3, 3] = (0.4, -0.1, 0.3)
    c, n = X[:3, :3] @ hole.centre + X[:3, 3], X[:3, :3] @ hole.axis
    tilt = rotation_about(np.cross(n, [1.0, 0.0, 0.0]), np.radians(12.0))
    u = tilt @ n  # a peg 12 degrees off the hole's axis, 8 mm beside its centre
    p = c + 0.008 * np.cross(u, [0.0, 0.0, 1.0]) / np.linalg.norm(np.cross(u, [0.0, 0.0, 1.0])) - 0.3 * u
    for direction in (u, -u):  # the peg's sign does not matter
        out = threaded(X, hole, p, direction)
        c2, n2 = out[:3, :3] @ hole.centre + out[:3, 3], out[:3, :3] @ hole.axis
        assert line_distance(p, u, c2, n2) < 1e-9 and np.linalg.norm(np.cross(c2 - p, u)) < 1e-9
        assert abs(float(n2 @ u)) == pytest.approx(1.0, abs=1e-12)
        assert float((c2 - c) @ u) == pytest.approx(0.0, abs=1e-12)  # not moved along the peg
        turn = np.degrees(np.arccos((np.trace(out[:3, :3] @ X[:3, :3].T) - 1) / 2))
        assert turn == pytest.approx(12.0, abs=1e-6)
        np.testing.assert_allclose(out[:3, :3] @ out[:3, :3].T, np.eye(3), atol=1e-12)


def _hole_pose(X_GH: np.ndarray, c_W: np.ndarray, axis_W: np.ndarray) -> np.ndarray:
    """A release ``X_WG`` that puts the hole frame H at ``c_W`` with z_H along ``axis_W`` (x_H, the
    mug's up, as near +z_W as that allows)."""
    z = axis_W / np.linalg.norm(axis_W)
    x = np.array([0.0, 0.0, 1.0]) - z[2] * z
    x /= np.linalg.norm(x)
    X_WH = np.eye(4)
    X_WH[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    X_WH[:3, 3] = c_W
    return X_WH @ np.linalg.inv(X_GH)


@pytest.mark.parametrize("thread", [True, False])
def test_the_supervisor_threads_a_release_on_the_peg_by_the_hole(stack, monkeypatch, thread) -> None:
    """The peg rises at 20 degrees along x_W; the release puts the mug's true hole 15 mm beside it and
    its axis 12 degrees off. Threaded, the planned release has the true hole within 4 mm of the
    peg's axis and its axis within 5 degrees of it; with ``place_thread_hole`` off, the release is
    planned as proposed. A release with the hole's axis 60 degrees off the peg is not threaded."""
    rng = np.random.default_rng(11)
    mug = Mug.sample(rng, "unseen")
    cloud, X_GH = _mug_cloud_G(mug, np.pi, np.array([0.0, 1.0, 0.2]) / np.hypot(1.0, 0.2), rng)
    peg_point, peg_dir = np.array([0.5, -0.2, 0.35]), np.array([np.cos(0.35), 0.0, np.sin(0.35)])
    off = rotation_about(np.array([0.0, 0.0, 1.0]), np.radians(12.0)) @ peg_dir
    X0 = _hole_pose(X_GH, peg_point + 0.06 * peg_dir + [0.0, 0.015, 0.0], off)
    monkeypatch.setattr(sup_mod, "peg_axis", lambda X, held, scene, **kw: Axis(peg_point, peg_dir, 40))
    planned = []

    def plan_place(X_WG, q_current, **kw):
        planned.append(np.array(X_WG))
        return Plan("place", (), (), (), 1.0)

    monkeypatch.setattr(stack.planner, "plan_place", plan_place)
    monkeypatch.setattr(stack.supervisor, "config", dataclasses.replace(
        stack.supervisor.config, place_max_inside=None, place_down_cone_deg=None, place_thread_hole=thread))
    pick = Plan("pick", (), (), (), 0.0, held_object_xyz_G=beyond_fingers(cloud, margin=0.02))
    scene = RNG.uniform((0.3, -0.4, 0.0), (0.6, -0.1, 0.01), (200, 3))
    s = SupervisorState(pick_plan=pick, scene=PointCloud(scene, np.full_like(scene, 0.5), frame="W"),
                        grasp=PointCloud(cloud, np.full_like(cloud, 0.5), frame="G"))
    context = stack.supervisor.GetMyContextFromRoot(stack.context)
    plan, index, _, _, _ = stack.supervisor._plan_place(context, s, PoseProposals(X0[None], np.ones(1), "place", {}))
    assert isinstance(plan, Plan) and index == 0 and len(planned) == 1
    X_WH = planned[0] @ X_GH
    gap = line_distance(peg_point, peg_dir, X_WH[:3, 3], peg_dir)
    angle = np.degrees(np.arccos(min(1.0, abs(float(X_WH[:3, 2] @ peg_dir)))))
    if thread:
        assert gap < 0.004 and angle < 5.0, (gap, angle)
        assert plan.info["thread_m"] == pytest.approx(0.015, abs=0.006)
        planned.clear()
        steep = rotation_about(np.array([0.0, 0.0, 1.0]), np.radians(60.0)) @ peg_dir
        X1 = _hole_pose(X_GH, peg_point + 0.06 * peg_dir + [0.0, 0.015, 0.0], steep)
        stack.supervisor._plan_place(context, s, PoseProposals(X1[None], np.ones(1), "place", {}))
        np.testing.assert_allclose(planned[0], X1, atol=1e-12)
    else:
        np.testing.assert_allclose(planned[0], X0, atol=1e-12)
        assert gap == pytest.approx(0.015, abs=1e-6) and plan.info["thread_m"] == 0.0


def test_threading_is_set_for_the_mug_only() -> None:
    assert SupervisorConfig().place_thread_hole is False
    assert default_supervisor_config("mug_on_hanger").place_thread_hole is True
    assert default_supervisor_config("bottle_on_tray").place_thread_hole is False


def _hanger_points(rng: np.random.Generator, root: np.ndarray, peg_dir: np.ndarray, peg_length: float,
                   post_radius: float = 0.012) -> np.ndarray:
    """A post (a vertical cylinder up to 1.5 cm above ``root``) and a peg of radius 6 mm from its
    axis at ``root`` along ``peg_dir``: points on their surfaces."""
    a = rng.uniform(0.0, 2 * np.pi, 3000)
    post = np.stack([root[0] + post_radius * np.cos(a), root[1] + post_radius * np.sin(a),
                     rng.uniform(0.0, root[2] + 0.015, 3000)], axis=1)
    e1 = np.cross(peg_dir, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(peg_dir, e1)
    t, b = rng.uniform(post_radius, peg_length, 800), rng.uniform(0.0, 2 * np.pi, 800)
    peg = root + t[:, None] * peg_dir + 0.006 * (np.cos(b)[:, None] * e1 + np.sin(b)[:, None] * e2)
    return np.concatenate([post, peg])


def test_a_threaded_release_is_slid_off_the_post_until_the_hanging_body_clears_it() -> None:
    """The hole on a peg that rises at 14 degrees from a post of radius 9 mm (as at mug unseen
    instances 700 and 732, whose mugs, let go 1-6 mm under one body radius from the post's axis,
    swung against the post and off the peg): released 2 mm under a body radius from the post's
    axis, the release is slid up the peg, by at most 3 cm, to where the swinging body clears the
    post; released well clear of it, it stays; with a peg too short to slide along, None."""
    rng = np.random.default_rng(4)
    mug = Mug.sample(rng, "seen")
    cloud, X_GH = _mug_cloud_G(mug, np.pi, np.array([0.0, 1.0, 0.2]) / np.hypot(1.0, 0.2), rng)
    hole = fit_hole(cloud, fit_body(beyond_fingers(cloud, margin=0.02)))
    root, peg_dir = np.array([0.6, 0.0, 0.35]), np.array([np.cos(0.24), 0.0, np.sin(0.24)])
    scene = _hanger_points(rng, root, peg_dir, 0.13, post_radius=0.009)
    for s, slid in ((mug.radius - 0.002, True), (0.009 + mug.radius + 0.02, False)):
        # the true hole s along the peg, then the fitted one on its axis
        X = threaded(_hole_pose(X_GH, root + s * peg_dir, peg_dir), hole, root, peg_dir)
        slide = hang_slide(X, hole, root, peg_dir, scene)
        assert slide is not None
        assert hang_slide(X, hole, root, -peg_dir, scene) == slide  # the peg's sign does not matter
        if slid:
            assert 0.0 < slide <= 0.03, slide
            X_up = X.copy()
            X_up[:3, 3] += slide * peg_dir
            assert hang_slide(X_up, hole, root, peg_dir, scene) == 0.0
        else:
            assert slide == 0.0
    short = _hanger_points(rng, root, peg_dir, mug.radius + 0.008, post_radius=0.009)
    X = threaded(_hole_pose(X_GH, root + (mug.radius - 0.002) * peg_dir, peg_dir), hole, root, peg_dir)
    assert hang_slide(X, hole, root, peg_dir, short) is None


def test_thread_on_peg_finds_the_peg_by_the_hole_threads_and_slides_off_the_post() -> None:
    """A release with the true hole 8 mm beside the peg, 2 mm under a body radius from the post: with
    no peg axis given, the peg is found from the scene points near the fitted hole; the release is
    threaded (the fitted hole on the peg's axis, 8 mm or so moved) and slid up off the post, as
    :func:`threaded` and :func:`hang_slide` do one after the other. A hole 60 degrees off the peg is
    not threaded."""
    rng = np.random.default_rng(4)
    mug = Mug.sample(rng, "seen")
    cloud, X_GH = _mug_cloud_G(mug, np.pi, np.array([0.0, 1.0, 0.2]) / np.hypot(1.0, 0.2), rng)
    hole = fit_hole(cloud, fit_body(beyond_fingers(cloud, margin=BODY_MARGIN)))
    root, peg_dir = np.array([0.6, 0.0, 0.35]), np.array([np.cos(0.24), 0.0, np.sin(0.24)])
    scene = _hanger_points(rng, root, peg_dir, 0.13, post_radius=0.009)
    X = _hole_pose(X_GH, root + (mug.radius - 0.002) * peg_dir + np.array([0.0, 0.008, 0.0]), peg_dir)
    thr = thread_on_peg(X, hole, None, scene)
    assert thr is not None
    assert abs(float(thr.peg.direction @ peg_dir)) > np.cos(np.radians(3.0))
    c = thr.X_WG[:3, :3] @ hole.centre + thr.X_WG[:3, 3]
    assert line_distance(root, peg_dir, c, thr.X_WG[:3, :3] @ hole.axis) < 0.003
    assert 0.004 < thr.thread_m < 0.02 and 0.0 < thr.post_m <= 0.03
    X_thr = threaded(X, hole, thr.peg.point, thr.peg.direction)
    assert thr.post_m == hang_slide(X_thr, hole, thr.peg.point, thr.peg.direction, scene)
    off = _hole_pose(X_GH, root + (mug.radius - 0.002) * peg_dir,
                     rotation_about(np.array([0.0, 0.0, 1.0]), np.radians(60.0)) @ peg_dir)
    assert thread_on_peg(off, hole, None, scene) is None

"""Pick and place plans, the candidate filter, collision-freeness of every plan, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from manip_system.core.types import PoseProposals
from manip_system.planning.benchmark import box_surface_points, make_scene
from manip_system.planning.benchmark import grasp_at as grasp
from manip_system.planning.collision import ObstacleCloud
from manip_system.planning.ik import RejectReason
from manip_system.planning.limits import iiwa14_limits
from manip_system.planning.paths import densify
from manip_system.planning.planner import Planner
from manip_system.planning.plans import Plan

OBJECT_CENTRE = np.array([0.55, -0.15, 0.04])
OBJECT_SIZE = (0.05, 0.05, 0.08)


@pytest.fixture(scope="module")
def scene_cloud() -> np.ndarray:
    rng = np.random.default_rng(3)
    return np.vstack([
        box_surface_points(OBJECT_CENTRE, OBJECT_SIZE, rng=rng),
        box_surface_points((0.55, 0.05, 0.06), (0.08, 0.08, 0.12), rng=rng),  # clutter
        box_surface_points((0.55, -0.1, 0.0), (0.4, 0.6, 0.0), 0.02, rng),  # table top
    ])


def _assert_collision_free(planner, plan: Plan, cloud_xyz, held_xyz_G=None):
    """Re-check every segment at the check resolution, independently of the planner's own checks."""
    m = planner.model
    cloud = planner.obstacle_cloud(cloud_xyz, plan.q_start)
    for seg in plan.segments:
        qs, step = densify(m, seg.path.waypoints, planner.config.check_resolution)
        assert step <= planner.config.check_resolution + 1e-9
        for q in qs:
            hit = m.check(q)  # fixtures and self, always
            assert hit is None, (seg.name, hit.describe())
            if seg.name in ("transit", "transport", "retreat"):
                hit = m.check(q, cloud=cloud, check_held=False)
                assert hit is None, (seg.name, hit.describe())


def test_pick_plan_reaches_key_poses_and_is_collision_free(fresh_planner, q_start, scene_cloud):
    X = grasp(*(OBJECT_CENTRE + [0, 0, 0.02]), 0.2)
    plan = fresh_planner.plan_pick(X, q_start, cloud_xyz_W=scene_cloud)
    assert isinstance(plan, Plan), plan
    assert [k.name for k in plan.key_poses] == ["pregrasp", "grasp", "lift"]
    assert [s.name for s in plan.segments][-2:] == ["approach", "lift"]
    for k in plan.key_poses:
        X_got = fresh_planner.model.X_WG(k.q)
        assert np.linalg.norm(X_got[:3, 3] - k.X_WG[:3, 3]) < 1e-3
    np.testing.assert_allclose(plan.key_pose("pregrasp").X_WG[:3, 3], X[:3, 3] + [0, 0, 0.10], atol=1e-12)
    np.testing.assert_allclose(plan.key_pose("lift").X_WG[:3, 3], X[:3, 3] + [0, 0, 0.10], atol=1e-12)
    np.testing.assert_allclose(plan.q_start, q_start, atol=1e-12)
    # The gripper closes after the approach and the arm holds still while it does.
    t_close = plan.gripper[-1].time
    assert plan.gripper_command(0.0)[0] == pytest.approx(0.107)
    assert plan.gripper_command(t_close + 1e-6)[0] == 0.0
    np.testing.assert_allclose(plan.sample(t_close + 0.2)[0], plan.key_pose("grasp").q, atol=1e-12)
    # The object (about 5 x 5 x 8 cm) was segmented from the cloud and expressed in G.
    obj = plan.held_object_xyz_G
    assert len(obj) > 20 and np.ptp(obj[:, 2]) == pytest.approx(0.06, abs=0.015)
    assert not fresh_planner.model.holding
    _assert_collision_free(fresh_planner, plan, scene_cloud)


def test_plans_respect_limits_at_1khz(fresh_planner, q_start):
    plan = fresh_planner.plan_pick(grasp(0.6, -0.1, 0.1, 0.5), q_start)
    assert isinstance(plan, Plan)
    _, q, qd, qdd = plan.sample_grid(1e-3)
    lim = iiwa14_limits().scaled(fresh_planner.config.speed_fraction)
    assert np.max(np.abs(qd) / lim.velocity) <= 1.01
    assert np.max(np.abs(qdd) / lim.acceleration) <= 1.01
    assert np.abs(np.diff(q, axis=0)).max() <= 1.01 * lim.velocity.max() * 1e-3


def test_place_plan_with_held_object(fresh_planner, q_start, scene_cloud):
    pick = fresh_planner.plan_pick(grasp(*(OBJECT_CENTRE + [0, 0, 0.02])), q_start, cloud_xyz_W=scene_cloud)
    assert isinstance(pick, Plan)
    X_place = grasp(0.45, 0.25, 0.07, 0.4)
    place = fresh_planner.plan_place(X_place, pick.q_end, held_object_xyz_G=pick.held_object_xyz_G,
                                     cloud_xyz_W=scene_cloud)
    assert isinstance(place, Plan), place
    assert [k.name for k in place.key_poses] == ["preplace", "place", "retreat"]
    assert place.gripper[0].width == 0.0 and place.gripper[-1].width == pytest.approx(0.107)
    q_place = place.key_pose("place").q
    assert np.linalg.norm(fresh_planner.model.X_WG(q_place)[:3, 3] - X_place[:3, 3]) < 1e-3
    assert not fresh_planner.model.holding
    _assert_collision_free(fresh_planner, place, scene_cloud)


def test_transport_is_blocked_by_a_wall_of_points_then_detours(fresh_planner, q_start):
    pick_q = fresh_planner.ik.solve(grasp(0.55, -0.3, 0.15), q_start).q
    place = grasp(0.4, 0.2, 0.15)
    # A 20 cm high wall between start and goal: the straight joint path sweeps through it.
    wall = box_surface_points((0.52, 0.0, 0.1), (0.3, 0.02, 0.2), 0.01)
    cloud = ObstacleCloud(wall, 0.01)
    straight = fresh_planner._segment_check("transport", np.stack([pick_q, fresh_planner.ik.solve(place, pick_q).q]),
                                            cloud)
    assert not hasattr(straight, "free")
    assert straight.reason is RejectReason.PATH_BLOCKED
    plan = fresh_planner.plan_place(place, pick_q, cloud=cloud)
    assert isinstance(plan, Plan), plan
    assert plan.info["num_transit_legs"] == 3
    for seg in plan.segments:
        for q in densify(fresh_planner.model, seg.path.waypoints, 0.01)[0]:
            assert fresh_planner.model.check(q, cloud=cloud) is None


def test_filter_returns_first_feasible_with_typed_reasons(fresh_planner):
    scene = make_scene(11)
    res = fresh_planner.filter_candidates(scene["pick"], np.array([0.0, 0.35, 0.0, -1.65, 0.0, 1.15, 0.0]),
                                          cloud_xyz_W=scene["cloud"])
    assert res.success and res.index == 6
    assert len(res.rejections) == 6 and [r.index for r in res.rejections] == list(range(6))
    reasons = {r.reason for r in res.rejections}
    assert reasons <= set(RejectReason) and RejectReason.UNREACHABLE in reasons
    assert reasons & {RejectReason.COLLISION, RejectReason.PATH_BLOCKED}
    for r in res.rejections:
        assert r.where and r.detail and str(r.index) in r.describe()
    far = [r for r in res.rejections if np.linalg.norm(scene["pick"][r.index][:2, 3]) > 1.2]
    assert all(r.reason is RejectReason.UNREACHABLE for r in far)


def test_filter_tries_candidates_in_the_order_given_and_keeps_their_indices(fresh_planner):
    scene = make_scene(11)
    q = np.array([0.0, 0.35, 0.0, -1.65, 0.0, 1.15, 0.0])
    order = [8, 7] + list(range(7)) + list(range(9, len(scene["pick"])))
    res = fresh_planner.filter_candidates(scene["pick"], q, cloud_xyz_W=scene["cloud"], order=order)
    assert res.success and res.index in order
    tried = [r.index for r in res.rejections] + [res.index]
    assert tried == order[: len(tried)]  # in the given order, named by their positions in the input
    with pytest.raises(ValueError, match="permutation"):
        fresh_planner.filter_candidates(scene["pick"], q, order=[0, 0, 1])


def test_filter_accepts_pose_proposals_and_reports_all_rejections(fresh_planner, q_start):
    X = np.stack([grasp(1.7, 0.0, 0.2), grasp(1.6, 0.5, 0.1)])
    res = fresh_planner.filter_candidates(PoseProposals(X, np.array([2.0, 1.0])), q_start)
    assert not res.success and res.index == -1 and res.plan is None
    assert [r.reason for r in res.rejections] == [RejectReason.UNREACHABLE] * 2


def test_filter_bad_input(fresh_planner, q_start):
    with pytest.raises(ValueError, match="empty"):
        fresh_planner.filter_candidates(np.zeros((0, 4, 4)), q_start)
    bad = np.stack([grasp(0.5, 0, 0.1), np.full((4, 4), np.nan)])
    with pytest.raises(ValueError, match=r"candidates\[1\].*NaN"):
        fresh_planner.filter_candidates(bad, q_start)
    sheared = grasp(0.5, 0, 0.1)
    sheared[0, 1] = 0.3
    with pytest.raises(ValueError, match="rigid"):
        fresh_planner.filter_candidates(sheared[None], q_start)
    with pytest.raises(ValueError, match="stage"):
        fresh_planner.filter_candidates(grasp(0.5, 0, 0.1)[None], q_start, stage="drop")
    with pytest.raises(ValueError, match="q_current"):
        fresh_planner.plan_pick(grasp(0.5, 0, 0.1), np.zeros(6))


def test_place_with_world_approach_direction(fresh_planner, q_start):
    pick_q = fresh_planner.ik.solve(grasp(0.55, -0.2, 0.2), q_start).q
    X_place = grasp(0.5, 0.15, 0.15)
    u = np.array([1.0, 0.0, -1.0]) / np.sqrt(2.0)  # slanted, like threading a handle onto a peg
    plan = fresh_planner.plan_place(X_place, pick_q, approach_W=u)
    assert isinstance(plan, Plan), plan
    pre = plan.key_pose("preplace").X_WG
    np.testing.assert_allclose(pre[:3, 3], X_place[:3, 3] - fresh_planner.config.preplace_offset * u, atol=1e-12)
    with pytest.raises(ValueError, match="approach_W"):
        fresh_planner.plan_place(X_place, pick_q, approach_W=np.zeros(3))
    # from further back along the same direction when asked (a handle threaded past a peg's tip)
    far = fresh_planner.plan_place(X_place, pick_q, approach_W=u, preplace_offset=0.16)
    assert isinstance(far, Plan), far
    np.testing.assert_allclose(far.key_pose("preplace").X_WG[:3, 3], X_place[:3, 3] - 0.16 * u, atol=1e-12)
    np.testing.assert_allclose(far.key_pose("place").X_WG, X_place, atol=1e-12)
    for bad in (0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="preplace_offset"):
            fresh_planner.plan_place(X_place, pick_q, approach_W=u, preplace_offset=bad)


def test_a_place_can_lead_in_along_its_approach(fresh_planner, q_start):
    """With ``place_lead_in``, the transport's last leg runs along the placing direction from 5 cm
    further back into the pre-place, in a straight line within a few millimetres."""
    pick_q = fresh_planner.ik.solve(grasp(0.55, -0.2, 0.2), q_start).q
    X_place = grasp(0.5, 0.15, 0.15)
    u = np.array([1.0, 0.0, -1.0]) / np.sqrt(2.0)
    lead = Planner(fresh_planner.model)
    lead.config = dataclasses.replace(fresh_planner.config, place_lead_in=0.05)
    plan = lead.plan_place(X_place, pick_q, approach_W=u)
    assert isinstance(plan, Plan), plan
    last = [seg for seg in plan.segments if seg.name == "transport"][-1]
    X_pre = plan.key_pose("preplace").X_WG
    q_path = last.path.sample(np.linspace(0.0, last.path.duration, 21))[0]
    p = np.stack([fresh_planner.model.X_WG(q)[:3, 3] for q in q_path])
    np.testing.assert_allclose(p[0], X_pre[:3, 3] - 0.05 * u, atol=1e-3)
    np.testing.assert_allclose(p[-1], X_pre[:3, 3], atol=1e-3)
    off = p - p[0]
    assert np.max(np.linalg.norm(off - np.outer(off @ u, u), axis=1)) < 0.005  # along u throughout
    with pytest.raises(ValueError, match="place_lead_in"):
        dataclasses.replace(fresh_planner.config, place_lead_in=-0.01)


def test_a_place_opens_to_the_release_width(fresh_planner, q_start):
    pick_q = fresh_planner.ik.solve(grasp(0.55, -0.2, 0.2), q_start).q
    X_place = grasp(0.5, 0.15, 0.15)
    config = fresh_planner.config
    widths = []
    try:
        for release in (0.0, 0.1):
            fresh_planner.config = dataclasses.replace(config, grasp_width_open=0.09, release_width=release)
            widths.append(fresh_planner.plan_place(X_place, pick_q).gripper[-1].width)
        widths.append(fresh_planner.plan_place(X_place, pick_q, opening=0.08).gripper[-1].width)  # given: it wins
    finally:
        fresh_planner.config = config
    assert widths == pytest.approx([0.09, 0.1, 0.08])
    with pytest.raises(ValueError, match="release_width"):
        dataclasses.replace(config, release_width=0.2)


def test_opening_is_commanded_and_validated(fresh_planner, q_start):
    plan = fresh_planner.plan_pick(grasp(0.6, -0.1, 0.1), q_start, opening=0.04)
    assert isinstance(plan, Plan)
    assert plan.gripper[0].width == 0.04
    with pytest.raises(ValueError, match="opening"):
        fresh_planner.plan_pick(grasp(0.6, -0.1, 0.1), q_start, opening=0.5)


def test_failed_place_pose_is_retried_turned_180(planner, q_start):
    """The flip wrapper: a rejected place pose is retried as X_WG Rz(pi) with the held points turned."""
    from manip_system.planning.planner import Planner
    from manip_system.planning.plans import Rejection

    X = grasp(0.5, 0.1, 0.15, 0.3)
    calls = []

    class OnlyFlipped(Planner):
        def _plan_place_once(self, X_WG, q_current, **kw):
            calls.append((X_WG.copy(), kw["held_object_xyz_G"]))
            if np.allclose(X_WG, X):  # pretend the unturned pose is beyond the wrist limit
                return Rejection(RejectReason.JOINT_LIMIT, "place", "test")
            return super()._plan_place_once(X_WG, q_current, **kw)

    flipper = OnlyFlipped(planner.model)
    held = np.array([[0.01, 0.02, 0.03]])
    plan = flipper.plan_place(X, q_start, held_object_xyz_G=held)
    assert isinstance(plan, Plan) and plan.info["flipped"] is True
    assert len(calls) == 2
    np.testing.assert_allclose(calls[1][0], X @ np.diag([-1.0, -1.0, 1.0, 1.0]))
    np.testing.assert_allclose(calls[1][1], [[-0.01, -0.02, 0.03]])
    X_got = planner.model.X_WG(plan.key_pose("place").q)
    np.testing.assert_allclose(X_got[:3, 0], -X[:3, 0], atol=3e-3)  # closing axis turned, same approach
    np.testing.assert_allclose(X_got[:3, 2], X[:3, 2], atol=3e-3)
    # off (the learned mug's setting: a mug held by its rim turned with the gripper would be let go
    # about two radii away), the rejection stands
    calls.clear()
    no_flip = OnlyFlipped(planner.model)
    no_flip.config = dataclasses.replace(planner.config, try_flipped_place=False)
    out = no_flip.plan_place(X, q_start, held_object_xyz_G=held)
    assert isinstance(out, Rejection) and out.reason is RejectReason.JOINT_LIMIT and len(calls) == 1


@pytest.mark.parametrize("first,second,reported", [
    (("unreachable", "place"), ("joint_limit", "place"), 0),  # both at the pose: the first, no approach helps
    (("unreachable", "place"), ("unreachable", "preplace"), 1),  # the turned pose fails on the approach
    (("path_blocked", "place"), ("unreachable", "place"), 0),  # the placing motion itself: approach-dependent
])
def test_place_rejection_says_whether_an_approach_can_help(planner, q_start, first, second, reported):
    from manip_system.planning.planner import Planner, place_pose_rejection
    from manip_system.planning.plans import Rejection

    given = [Rejection(RejectReason(r), where, "test") for r, where in (first, second)]

    calls: list = []

    class Scripted(Planner):  # the unturned pose fails with the first rejection, the turned one with the second
        def _plan_place_once(self, X_WG, q_current, **kw):
            calls.append(X_WG)
            return given[len(calls) - 1]

    out = Scripted(planner.model).plan_place(grasp(0.5, 0.1, 0.15), q_start)
    assert out is given[reported] and len(calls) == 2
    assert place_pose_rejection(out) == (reported == 0 and first[1] == "place" and first[0] != "path_blocked")


def test_filter_stops_at_the_candidate_budget(fresh_planner):
    scene = make_scene(11)
    q = np.array([0.0, 0.35, 0.0, -1.65, 0.0, 1.15, 0.0])
    config = fresh_planner.config
    try:
        # a budget any failing candidate overruns: only the first is tried
        fresh_planner.config = dataclasses.replace(config, candidate_budget=1e-6)
        res = fresh_planner.filter_candidates(scene["pick"], q, cloud_xyz_W=scene["cloud"])
    finally:
        fresh_planner.config = config
    K = len(scene["pick"])
    assert not res.success and res.index == -1
    assert [r.index for r in res.rejections] == list(range(K))
    assert res.rejections[0].reason is not RejectReason.TIME_BUDGET
    assert all(r.reason is RejectReason.TIME_BUDGET for r in res.rejections[1:])
    assert "candidate_budget" in res.rejections[1].detail
    with pytest.raises(ValueError, match="candidate_budget"):
        dataclasses.replace(config, candidate_budget=-1.0)


def test_pick_candidates_are_centered_between_the_pads(fresh_planner):
    """The pads' region comes from the WSG's own spheres (free space between the fingers at the
    opening, the last 4 cm of the fingers); a cap 1.4 cm off along y_G is centered to within 3 mm."""
    region = fresh_planner.pad_region(0.09)
    assert 0.03 < region.half_x < 0.045 and region.z_range[1] - region.z_range[0] == pytest.approx(0.04)
    assert -0.01 < region.z_range[1] < 0.03  # the fingertips are at G's origin, within a centimetre or two
    rng = np.random.default_rng(1)
    phi, z = rng.uniform(0, 2 * np.pi, 2000), rng.uniform(-0.01, 0.01, 2000)
    cap = np.stack([0.55 + 0.015 * np.cos(phi), 0.015 * np.sin(phi), 0.2 + z], axis=1)
    X = np.tile(np.eye(4), (2, 1, 1))
    X[:, :3, :3] = np.diag([1.0, -1.0, -1.0])
    X[:, :3, 3] = [(0.55, 0.014, 0.2), (0.55, 0.0, 0.2)]
    out, shifts = fresh_planner.center_grasps(X, cap, 0.09)
    np.testing.assert_allclose(out[:, 1, 3], 0.0, atol=0.003)
    assert shifts[0] == pytest.approx(0.014, abs=0.003) and abs(shifts[1]) < 0.003
    config = fresh_planner.config
    try:  # disabled: the candidates come back as they were
        fresh_planner.config = dataclasses.replace(config, grasp_centering=0.0)
        same, zero = fresh_planner.center_grasps(X, cap, 0.09)
    finally:
        fresh_planner.config = config
    np.testing.assert_array_equal(same, X)
    assert not zero.any()
    # what is left off the middle: ~0 once centred, the bound's remainder when it was reached
    res = fresh_planner.centering_residuals(out, cap, 0.09)
    assert np.all(np.abs(res) < 0.003)
    try:
        fresh_planner.config = dataclasses.replace(config, grasp_centering=0.005)
        bounded, shift = fresh_planner.center_grasps(X[:1], cap, 0.09)
    finally:
        fresh_planner.config = config
    assert shift[0] == pytest.approx(0.005)
    assert fresh_planner.centering_residuals(bounded, cap, 0.09)[0] == pytest.approx(0.009, abs=0.003)
    assert not fresh_planner.centering_residuals(X, np.zeros((0, 3)), 0.09).any()


def test_pick_candidates_are_backed_off_a_shoulder_only_when_set(fresh_planner):
    """A cap (r 15 mm, 14 mm tall) and a neck over a shoulder sloping out at 45 degrees: a grasp
    25 mm down closes its tips on the slope and is backed off along -z_G (up) when
    ``grasp_tip_backoff`` is set, until its tips reach no more than 2 mm wider than the cap."""
    rng = np.random.default_rng(2)
    phi, d = rng.uniform(0, 2 * np.pi, 6000), rng.uniform(0.0, 0.06, 6000)
    r = np.where(d < 0.014, 0.015, np.where(d < 0.028, 0.013, np.minimum(0.013 + (d - 0.028), 0.03)))
    top = 0.25
    cloud = np.stack([0.55 + r * np.cos(phi), r * np.sin(phi), top - d], axis=1)
    X = np.eye(4)[None].copy()
    X[0, :3, :3] = np.diag([1.0, -1.0, -1.0])
    X[0, :3, 3] = (0.55, 0.0, top - 0.025)
    same, zero = fresh_planner.back_off_grasps(X, cloud, 0.09)  # off by default
    np.testing.assert_array_equal(same, X)
    assert not zero.any()
    config = fresh_planner.config
    try:
        fresh_planner.config = dataclasses.replace(config, grasp_tip_backoff=0.03)
        out, back = fresh_planner.back_off_grasps(X, cloud, 0.09)
    finally:
        fresh_planner.config = config
    z_tip = fresh_planner.pad_region(0.09).z_range[1]
    assert back[0] > 0.005 and top - out[0, 2, 3] + z_tip < 0.028 + 0.005  # the tips off the slope
    np.testing.assert_allclose(out[0, :2, 3], X[0, :2, 3], atol=1e-12)

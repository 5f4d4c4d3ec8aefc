"""Turning a release about the peg it hangs on: the axis from the clouds, the turned poses, and the
supervisor trying the turns of a candidate that failed at the place pose (a stub planner)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _stubs import idle_mug_stack

from manip_system.core.types import PointCloud, PoseProposals
from manip_system.planning.ik import RejectReason
from manip_system.planning.plans import Plan, Rejection
from manip_system.systems import SupervisorConfig
from manip_system.systems.release_turns import (
    Axis,
    line_near,
    peg_axis,
    refine_axis,
    rotation_about,
    turned,
)
from manip_system.systems.supervisor import SupervisorState

RNG = np.random.default_rng(0)
#: A peg 12 cm long, radius 6 mm, rising at 20 degrees towards +x from (0.6, 0.1, 0.3).
PEG_ROOT = np.array([0.6, 0.1, 0.3])
PEG_DIR = np.array([np.cos(0.35), 0.0, np.sin(0.35)])


def _peg_points(n: int = 400) -> np.ndarray:
    """Points on the upper half of the peg's surface (what cameras above it see)."""
    t = RNG.uniform(0.0, 0.12, n)
    phi = RNG.uniform(0.0, np.pi, n)
    a = np.cross(PEG_DIR, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(PEG_DIR, a)
    return PEG_ROOT + t[:, None] * PEG_DIR + 0.006 * (np.cos(phi)[:, None] * b + np.sin(phi)[:, None] * a)


def _ring_around_peg(X_WG: np.ndarray, at: float = 0.09, n: int = 300) -> np.ndarray:
    """A handle-like band, radius 1.3 cm and 3 cm wide, around the peg at ``at`` along it, in G."""
    a = np.cross(PEG_DIR, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(PEG_DIR, a)
    phi = RNG.uniform(0.0, 2 * np.pi, n)
    t = RNG.uniform(at - 0.015, at + 0.015, n)
    p_W = PEG_ROOT + t[:, None] * PEG_DIR + 0.013 * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)
    X_GW = np.linalg.inv(X_WG)
    return p_W @ X_GW[:3, :3].T + X_GW[:3, 3]


def _release() -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = rotation_about(np.array([1.0, 0.0, 0.0]), np.pi)  # z_G down
    X[:3, 3] = PEG_ROOT + 0.09 * PEG_DIR + np.array([0.0, 0.0, 0.06])
    return X


def _line_distance(p: np.ndarray) -> float:
    d = p - PEG_ROOT
    return float(np.linalg.norm(d - (d @ PEG_DIR) * PEG_DIR))


def test_peg_axis_is_found_where_the_held_ring_meets_the_peg() -> None:
    X = _release()
    axis = peg_axis(X, _ring_around_peg(X), _peg_points())
    assert axis is not None and axis.num_points >= 15
    assert _line_distance(axis.point) < 0.008  # the visible half of the surface: centroid above the axis
    assert np.degrees(np.arccos(abs(axis.direction @ PEG_DIR))) < 5.0


def test_no_axis_on_a_flat_support_or_without_contact() -> None:
    X = _release()
    floor = np.column_stack([RNG.uniform(0.4, 0.8, 2000), RNG.uniform(-0.1, 0.3, 2000), np.full(2000, 0.2)])
    bottle_G = np.column_stack([RNG.uniform(-0.03, 0.03, 300), RNG.uniform(-0.03, 0.03, 300),
                                RNG.uniform(0.0, 0.2, 300)])
    X_low = X.copy()
    X_low[:3, 3] = (0.6, 0.1, 0.405)  # the held points reach down to the floor
    assert peg_axis(X_low, bottle_G, floor) is None  # a patch, not a line
    far = X.copy()
    far[:3, 3] += (0.0, 0.5, 0.0)
    assert peg_axis(far, _ring_around_peg(X), _peg_points()) is None  # touches nothing
    assert peg_axis(X, np.zeros((0, 3)), _peg_points()) is None
    # the same peg along the side of a held block (an edge it leans on), not through it
    side = _ring_around_peg(X)
    X_GW = np.linalg.inv(X)
    off = (PEG_ROOT + 0.09 * PEG_DIR + np.array([0.0, 0.03, 0.0])) @ X_GW[:3, :3].T + X_GW[:3, 3]
    block_G = off + RNG.uniform(-0.015, 0.015, (300, 3))
    assert len(block_G) and peg_axis(X, block_G, _peg_points(), min_surround=0.0) is not None
    assert peg_axis(X, block_G, _peg_points()) is None
    assert peg_axis(X, side, _peg_points()) is not None


def test_an_axis_is_refitted_to_the_whole_peg() -> None:
    """From a few points near the tip an axis 15 degrees off; refitted to the whole peg, within 2."""
    peg = _peg_points()
    tilt = rotation_about(np.array([0.0, 1.0, 0.0]), np.radians(15.0)) @ PEG_DIR
    rough = Axis(PEG_ROOT + 0.09 * PEG_DIR + np.array([0.0, 0.0, 0.004]), -tilt, 20)
    out = refine_axis(rough, peg)
    assert np.degrees(np.arccos(abs(out.direction @ PEG_DIR))) < 2.0
    assert out.direction @ rough.direction > 0  # the sign is kept
    assert _line_distance(out.point) < 0.006 and out.num_points > 300
    # far from any peg, or with nothing around it, it is returned as given
    away = Axis(PEG_ROOT + np.array([0.0, 0.3, 0.0]), PEG_DIR, 20)
    assert refine_axis(away, peg) is away
    assert refine_axis(rough, np.zeros((0, 3))) is rough


def test_turned_poses_rotate_about_the_axis() -> None:
    X = _release()
    axis = peg_axis(X, _ring_around_peg(X), _peg_points())
    out = turned(X, axis, (30.0, -45.0))
    assert out.shape == (2, 4, 4)
    for Y, a in zip(out, (30.0, -45.0)):
        R = Y[:3, :3] @ X[:3, :3].T
        assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) == pytest.approx(abs(a), abs=1e-6)
        np.testing.assert_allclose(R @ axis.direction, axis.direction, atol=1e-9)  # turned about it
        # the axis point keeps its place relative to the turned gripper
        np.testing.assert_allclose(Y[:3, :3].T @ (axis.point - Y[:3, 3]), X[:3, :3].T @ (axis.point - X[:3, 3]),
                                   atol=1e-9)
        np.testing.assert_allclose(Y[:3, :3] @ Y[:3, :3].T, np.eye(3), atol=1e-9)


@pytest.fixture(scope="module")
def stack():
    return idle_mug_stack()


def _sup_context(stack):
    return stack.supervisor.GetMyContextFromRoot(stack.context)


def _state(X_WG: np.ndarray) -> SupervisorState:
    held = _ring_around_peg(X_WG)
    pick = Plan("pick", (), (), (), 0.0, held_object_xyz_G=held)
    peg = _peg_points()
    return SupervisorState(pick_plan=pick, scene=PointCloud(peg, np.full_like(peg, 0.5), frame="W"),
                           grasp=PointCloud(held, np.full_like(held, 0.5), frame="G"))


def _fake_planner(monkeypatch, stack, accept_turn: float | None, first_where: str = "place"):
    """plan_place that rejects every pose but the first candidate turned by ``accept_turn``."""
    X0 = _release()
    calls = []

    def plan_place(X_WG, q_current, **kw):
        R = X_WG[:3, :3] @ X0[:3, :3].T
        angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
        signed = angle * np.sign(rotation_axis(R) @ PEG_DIR) if angle > 1e-6 else 0.0
        calls.append(round(signed, 1))
        # the axis found has either sign: a turn is matched by its size
        if accept_turn is not None and abs(abs(signed) - accept_turn) < 3.0:
            return Plan("place", (), (), (), 1.0)
        where = first_where if angle < 1e-6 else "place"
        return Rejection(RejectReason.UNREACHABLE, where, "no IK solution for the gripper pose")

    monkeypatch.setattr(stack.planner, "plan_place", plan_place)
    return calls


def rotation_axis(R: np.ndarray) -> np.ndarray:
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w / max(np.linalg.norm(w), 1e-12)


def test_supervisor_turns_a_release_that_fails_at_the_place_pose(stack, monkeypatch) -> None:
    X0 = _release()
    other = X0.copy()
    other[:3, 3] += (0.0, 0.3, 0.0)
    proposals = PoseProposals(np.stack([X0, other]), np.array([1.0, 0.5]), "place", {})
    calls = _fake_planner(monkeypatch, stack, accept_turn=30.0)
    plan, index, approach, rejections, turn = stack.supervisor._plan_place(_sup_context(stack), _state(X0), proposals)
    assert isinstance(plan, Plan) and index == 0 and turn == 30.0
    # a turned release is approached along the peg, towards its root (downwards)
    assert abs(approach @ PEG_DIR) > 0.98 and approach[2] < 0, approach
    # as proposed (the first approach fails at the pose: no second), then the turns in order: +15
    # and -15 about the axis found (either sign of the peg's), then the first of 30
    assert calls[0] == 0.0 and np.abs(calls[1:]) == pytest.approx([15.0, 15.0, 30.0], abs=3.0)
    assert calls[1] == pytest.approx(-calls[2], abs=0.5)
    assert [r.index for r in rejections] == [0]  # the turns' failures are not listed


def test_supervisor_turns_nothing_when_the_failure_is_on_the_way(stack, monkeypatch) -> None:
    X0 = _release()
    proposals = PoseProposals(X0[None], np.array([1.0]), "place", {})
    calls = _fake_planner(monkeypatch, stack, accept_turn=15.0, first_where="preplace")
    plan, index, _, rejections, turn = stack.supervisor._plan_place(_sup_context(stack), _state(X0), proposals)
    assert plan is None and index == -1 and turn == 0.0
    assert set(calls) == {0.0}  # only the candidate itself, once per approach direction
    assert all(r.where == "preplace" for r in rejections)


def test_only_the_first_candidates_are_turned(stack, monkeypatch) -> None:
    X0 = _release()
    proposals = PoseProposals(X0[None], np.array([1.0]), "place", {})
    calls = _fake_planner(monkeypatch, stack, accept_turn=15.0)
    monkeypatch.setattr(stack.supervisor, "config",
                        dataclasses.replace(stack.supervisor.config, place_turn_candidates=0))
    plan, index, _, rejections, turn = stack.supervisor._plan_place(_sup_context(stack), _state(X0), proposals)
    assert plan is None and calls == [0.0] and [r.index for r in rejections] == [0]


def test_the_last_turns_come_after_every_candidate_and_only_when_none_has_a_plan(stack, monkeypatch) -> None:
    """With ``place_last_turns_deg``, a first candidate reachable only turned by 75 degrees is planned
    turned once the second candidate, also on the peg, has been searched; with a plan for the second,
    or without the setting, the large turns are never tried."""
    X0 = _release()
    other = X0.copy()
    other[:3, 3] += 0.02 * PEG_DIR  # 2 cm along the peg: the held ring still meets it
    calls = []

    def plan_place(X_WG, q_current, accept_other: bool, **kw):
        R = X_WG[:3, :3] @ X0[:3, :3].T
        angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
        is_other = angle < 1e-6 and np.linalg.norm(X_WG[:3, 3] - other[:3, 3]) < 1e-9
        calls.append("other" if is_other else round(angle))
        if abs(angle - 75.0) < 3.0 or (is_other and accept_other):
            return Plan("place", (), (), (), 1.0)
        return Rejection(RejectReason.UNREACHABLE, "place", "no IK solution for the gripper pose")

    proposals = PoseProposals(np.stack([X0, other]), np.array([1.0, 0.5]), "place", {})
    config = dataclasses.replace(stack.supervisor.config, place_max_inside=None, place_slides_m=(),
                                 place_last_turns_deg=(60.0, -60.0, 75.0, -75.0))
    monkeypatch.setattr(stack.supervisor, "config", config)
    for accept_other, expected in ((False, (0, 75.0)), (True, (1, 0.0))):
        calls.clear()
        monkeypatch.setattr(stack.planner, "plan_place", lambda X, q, a=accept_other, **kw: plan_place(X, q, a, **kw))
        plan, index, _, _, turn = stack.supervisor._plan_place(_sup_context(stack), _state(X0), proposals)
        assert isinstance(plan, Plan) and (index, abs(turn)) == expected, (accept_other, calls)
        assert max(a for a in calls if a != "other") <= 45 if accept_other else calls.index(60) > calls.index("other")
    monkeypatch.setattr(stack.planner, "plan_place", lambda X, q, **kw: plan_place(X, q, False, **kw))
    monkeypatch.setattr(stack.supervisor, "config", dataclasses.replace(config, place_last_turns_deg=()))
    plan, index, _, _, _ = stack.supervisor._plan_place(_sup_context(stack), _state(X0), proposals)
    assert plan is None and index == -1


def test_turns_can_be_switched_off_and_are_checked() -> None:
    assert SupervisorConfig(place_turns_deg=()).place_turns_deg == ()
    assert SupervisorConfig(place_turns_deg=[10, -10]).place_turns_deg == (10.0, -10.0)
    with pytest.raises(ValueError, match="place_turns_deg"):
        SupervisorConfig(place_turns_deg=(0.0,))
    with pytest.raises(ValueError, match="place_turns_deg"):
        SupervisorConfig(place_turns_deg=(200.0,))
    with pytest.raises(ValueError, match="place_last_turns_deg"):
        SupervisorConfig(place_last_turns_deg=(90.0, 0.0))


def test_a_release_on_a_peg_is_approached_along_it_first(stack, monkeypatch) -> None:
    """Un-turned too: the peg's direction comes before the demonstration's (here 90 degrees off it)."""
    X0 = _release()
    approaches = []

    def plan_place(X_WG, q_current, approach_W=None, **kw):
        approaches.append(np.asarray(approach_W, dtype=float))
        return Plan("place", (), (), (), 1.0)

    monkeypatch.setattr(stack.planner, "plan_place", plan_place)
    hint = np.array([0.0, 1.0, 0.0])
    proposals = PoseProposals(X0[None], np.array([1.0]), "place", {"approach_hint_W": hint[None]})
    context = _sup_context(stack)
    plan, index, approach, _, turn = stack.supervisor._plan_place(context, _state(X0), proposals)
    assert isinstance(plan, Plan) and index == 0 and turn == 0.0 and len(approaches) == 1 and plan.info["on_peg"]
    assert abs(approach @ PEG_DIR) > 0.98 and approach[2] < 0, approach
    # switched off (and the approaches off the peg not held back), the demonstration's direction
    # (the cone around it) comes first
    approaches.clear()
    monkeypatch.setattr(stack.supervisor, "config", dataclasses.replace(stack.supervisor.config, place_along_peg=False,
                                                                        place_peg_cone_deg=None))
    _, _, approach, _, _ = stack.supervisor._plan_place(context, _state(X0), proposals)
    assert approach @ hint > np.cos(np.radians(45.0)) and abs(approach @ PEG_DIR) < 0.7, approach


def test_after_the_peg_direction_every_usual_approach_is_still_tried(stack, monkeypatch) -> None:
    X0 = _release()
    approaches = []

    def plan_place(X_WG, q_current, approach_W=None, **kw):
        approaches.append(np.asarray(approach_W, dtype=float))
        return Rejection(RejectReason.PATH_BLOCKED, "preplace", "blocked on the way in")

    monkeypatch.setattr(stack.planner, "plan_place", plan_place)
    proposals = PoseProposals(X0[None], np.array([1.0]), "place", {"approach_hint_W": np.array([[0.0, 1.0, 0.0]])})
    # the usual directions (the cone's best, the fixed set's best): two far from the peg, one along it
    usual = [np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0]), -PEG_DIR]
    monkeypatch.setattr(stack.supervisor, "_approaches", lambda X, s, h, search: list(usual))
    plan, *_ = stack.supervisor._plan_place(_sup_context(stack), _state(X0), proposals)
    assert plan is None and abs(approaches[0] @ PEG_DIR) > 0.98 and approaches[0][2] < 0
    # then every usual one but that within 10 degrees of the peg's, in order
    assert len(approaches) == 3
    np.testing.assert_allclose(np.stack(approaches[1:]), np.stack(usual[:2]), atol=1e-12)


def test_a_release_that_fails_at_the_place_pose_is_slid_along_the_peg_after_the_turns(stack, monkeypatch) -> None:
    """With ``place_slides_m``, after every turn failed: slid 1 cm each way, then 2 cm (accepted)."""
    X0 = _release()
    moves = []

    def plan_place(X_WG, q_current, **kw):
        turned_by = float(np.degrees(np.arccos(np.clip((np.trace(X_WG[:3, :3] @ X0[:3, :3].T) - 1) / 2, -1, 1))))
        shift = X_WG[:3, 3] - X0[:3, 3]
        along = float(shift @ PEG_DIR) if turned_by < 1e-6 else 0.0
        moves.append((round(turned_by), round(100 * along, 1)))
        if turned_by < 1e-6 and abs(np.linalg.norm(shift) - 0.02) < 1e-9:
            # along the peg's axis as found in the clouds (within a few degrees of the true one)
            assert abs(along) > 0.0195 and np.linalg.norm(shift - along * PEG_DIR) < 0.002
            return Plan("place", (), (), (), 1.0)
        return Rejection(RejectReason.UNREACHABLE, "place", "no IK solution for the gripper pose")

    monkeypatch.setattr(stack.planner, "plan_place", plan_place)
    monkeypatch.setattr(stack.supervisor, "config", dataclasses.replace(
        stack.supervisor.config, place_slides_m=(0.01, -0.01, 0.02, -0.02)))
    proposals = PoseProposals(X0[None], np.array([1.0]), "place", {})
    plan, index, _, rejections, turn = stack.supervisor._plan_place(_sup_context(stack), _state(X0), proposals)
    assert isinstance(plan, Plan) and index == 0 and turn == 0.0
    assert abs(plan.info["slide_m"]) == pytest.approx(0.02)
    assert [m[0] for m in moves[:7]] == [0, 15, 15, 30, 30, 45, 45]  # the candidate, then its turns
    assert [abs(m[1]) for m in moves[7:]] == [1.0, 1.0, 2.0] and moves[7][1] == -moves[8][1]
    assert [r.index for r in rejections] == [0]
    with pytest.raises(ValueError, match="place_slides_m"):
        SupervisorConfig(place_slides_m=(0.0,))
    assert SupervisorConfig().place_slides_m == ()


def test_the_line_beside_a_hole_is_found_without_contact() -> None:
    """2.2 cm from the peg's axis (a hole that misses it): the peg's line all the same, within 10
    degrees (at the hole centres of the 108 releases of 16 captured unseen-instance mug episodes
    where it found one: a median 1.8 degrees, 90th percentile 8.2); none from a patch of floor or
    from too few points."""
    beside = PEG_ROOT + 0.08 * PEG_DIR + np.array([0.0, 0.02, -0.01])
    axis = line_near(beside, _peg_points())
    assert axis is not None and axis.num_points >= 15
    assert _line_distance(axis.point) < 0.008
    assert np.degrees(np.arccos(abs(axis.direction @ PEG_DIR))) < 10.0
    floor = np.column_stack([RNG.uniform(0.5, 0.7, 2000), RNG.uniform(0.0, 0.2, 2000), np.full(2000, 0.3)])
    assert line_near(np.array([0.6, 0.1, 0.31]), floor) is None
    assert line_near(beside, _peg_points()[:10]) is None
    assert line_near(beside + [0.0, 0.5, 0.0], _peg_points()) is None


def test_approaches_off_the_peg_wait_until_no_candidate_has_one_along_it(stack, monkeypatch) -> None:
    """With ``place_peg_cone_deg``, a release on the peg whose only plan comes from 90 degrees off
    the peg is set aside while another has a plan along it; alone, it is planned last all the same."""
    X0 = _release()
    X1 = X0.copy()
    X1[:3, 3] += 0.01 * PEG_DIR  # 1 cm further along the same peg
    calls = []

    def plan_place(X_WG, q_current, approach_W=None, **kw):
        which = int(np.linalg.norm(X_WG[:3, 3] - X1[:3, 3]) < np.linalg.norm(X_WG[:3, 3] - X0[:3, 3]))
        u = np.asarray(approach_W, dtype=float)
        on_peg = abs(u @ PEG_DIR) > 0.95
        calls.append((which, on_peg))
        if (which == 0 and not on_peg) or (which == 1 and on_peg):
            return Plan("place", (), (), (), 1.0)
        return Rejection(RejectReason.PATH_BLOCKED, "transport", "blocked on the way")

    monkeypatch.setattr(stack.planner, "plan_place", plan_place)
    usual = [np.array([0.0, 1.0, 0.0]), -PEG_DIR]
    monkeypatch.setattr(stack.supervisor, "_approaches", lambda X, s, h, search: list(usual))
    config = stack.supervisor.config
    assert config.place_peg_cone_deg == 45.0  # the mug's default
    both = PoseProposals(np.stack([X0, X1]), np.array([1.0, 0.5]), "place", {})
    plan, index, approach, _, _ = stack.supervisor._plan_place(_sup_context(stack), _state(X0), both)
    assert isinstance(plan, Plan) and index == 1 and abs(approach @ PEG_DIR) > 0.98
    assert calls == [(0, True), (1, True)]  # the off-peg approach of the first was not tried
    calls.clear()
    plan, index, approach, _, _ = stack.supervisor._plan_place(_sup_context(stack), _state(X0), PoseProposals(X0[None], np.array([1.0]), "place", {}))
    assert isinstance(plan, Plan) and index == 0 and approach @ usual[0] > 0.999
    assert calls == [(0, True), (0, False)]
    # without the cone, the first candidate's off-peg approach comes before the second candidate
    calls.clear()
    monkeypatch.setattr(stack.supervisor, "config", dataclasses.replace(config, place_peg_cone_deg=None))
    plan, index, approach, _, _ = stack.supervisor._plan_place(_sup_context(stack), _state(X0), both)
    assert isinstance(plan, Plan) and index == 0 and calls == [(0, True), (0, False)]


def test_an_approach_along_the_peg_that_collides_at_preplace_is_planned_from_further_back(stack, monkeypatch) -> None:
    X0 = _release()
    offsets = []

    def plan_place(X_WG, q_current, approach_W=None, preplace_offset=None, **kw):
        offsets.append((preplace_offset, abs(np.asarray(approach_W) @ PEG_DIR) > 0.98))
        if preplace_offset is None:
            return Rejection(RejectReason.COLLISION, "preplace",
                             "every IK solution collides (held_fixture: held_object vs fixture (distance -6.3 mm))")
        return Plan("place", (), (), (), 1.0)

    monkeypatch.setattr(stack.planner, "plan_place", plan_place)
    proposals = PoseProposals(X0[None], np.array([1.0]), "place", {})
    plan, index, approach, _, _ = stack.supervisor._plan_place(_sup_context(stack), _state(X0), proposals)
    assert isinstance(plan, Plan) and index == 0 and abs(approach @ PEG_DIR) > 0.98
    assert offsets == [(None, True), (stack.supervisor.config.place_peg_preplace, True)]
    assert stack.supervisor.config.place_peg_preplace == pytest.approx(0.16)
    # switched off: no second try along the peg
    offsets.clear()
    monkeypatch.setattr(stack.supervisor, "config",
                        dataclasses.replace(stack.supervisor.config, place_peg_preplace=None))
    stack.supervisor._plan_place(_sup_context(stack), _state(X0), proposals)
    assert offsets and all(o is None for o, _ in offsets)


def test_the_peg_settings_are_checked() -> None:
    assert SupervisorConfig().place_peg_cone_deg is None and SupervisorConfig().place_peg_preplace is None
    for bad in (0.0, 180.0, -5.0):
        with pytest.raises(ValueError, match="place_peg_cone_deg"):
            SupervisorConfig(place_peg_cone_deg=bad)
    for bad in (0.0, 0.6):
        with pytest.raises(ValueError, match="place_peg_preplace"):
            SupervisorConfig(place_peg_preplace=bad)


def test_a_release_that_meets_no_peg_is_planned_last_and_refused_while_a_regrasp_is_left(stack, monkeypatch) -> None:
    """With ``place_need_peg`` (the mug's), a first-ranked release 40 cm off the peg (the held ring
    meets no scene point there) is passed over for the second, on the peg; alone, it is returned,
    marked off the peg, and refused only while a regrasp is left."""
    assert stack.supervisor.config.place_need_peg and not SupervisorConfig().place_need_peg
    X0 = _release()
    X_far = X0.copy()
    X_far[:3, 3] += [0.0, 0.4, 0.0]
    planned = []

    def plan_place(X_WG, q_current, **kw):
        planned.append(round(float(X_WG[1, 3] - X0[1, 3]), 3))
        return Plan("place", (), (), (), 1.0)

    monkeypatch.setattr(stack.planner, "plan_place", plan_place)
    config = dataclasses.replace(stack.supervisor.config, place_max_inside=None)
    monkeypatch.setattr(stack.supervisor, "config", config)
    both = PoseProposals(np.stack([X_far, X0]), np.array([1.0, 0.5]), "place", {})
    plan, index, _, _, _ = stack.supervisor._plan_place(_sup_context(stack), _state(X0), both)
    assert index == 1 and plan.info["on_peg"] is True
    assert planned == [0.4, 0.0]  # the far one was planned, and kept back
    alone = PoseProposals(X_far[None], np.array([1.0]), "place", {})
    plan, index, _, _, _ = stack.supervisor._plan_place(_sup_context(stack), _state(X0), alone)
    assert index == 0 and plan.info["on_peg"] is False
    refused = stack.supervisor._refused_off_peg(plan, index, _state(X0))
    assert refused is not None and refused.reason is RejectReason.NO_FIXTURE and refused.index == 0
    last_grasp = dataclasses.replace(_state(X0), regrasps=config.max_regrasps)
    assert stack.supervisor._refused_off_peg(plan, index, last_grasp) is None
    on_peg = stack.supervisor._plan_place(_sup_context(stack), _state(X0), both)[0]
    assert stack.supervisor._refused_off_peg(on_peg, 1, _state(X0)) is None
    # off: the first-ranked release is the plan, and nothing is refused
    monkeypatch.setattr(stack.supervisor, "config", dataclasses.replace(config, place_need_peg=False))
    plan, index, _, _, _ = stack.supervisor._plan_place(_sup_context(stack), _state(X0), both)
    assert index == 0 and stack.supervisor._refused_off_peg(plan, index, _state(X0)) is None

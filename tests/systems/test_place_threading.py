"""The held object's cloud against the fixtures on the way into a release: the planner's count of
points inside, and the supervisor planning the releases that run into a fixture last (a stub planner)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _stubs import FixedProposer

from manip_system.core.types import PointCloud, PoseProposals
from manip_system.planning.ik import RejectReason
from manip_system.planning.plans import Plan, Rejection
from manip_system.sim.tasks import sample_task_scenario
from manip_system.systems import SupervisorConfig, build_full_stack
from manip_system.systems.full_stack import MUG_PLACE_MAX_INSIDE, default_supervisor_config
from manip_system.systems.supervisor import SupervisorState

DOWN = np.diag([1.0, -1.0, -1.0, 1.0])  # z_G pointing down


@pytest.fixture(scope="module")
def stack():
    far = np.tile(DOWN, (2, 1, 1))
    far[:, :3, 3] = (2.5, 0.0, 0.1)
    return build_full_stack(sample_task_scenario("mug_on_hanger", 0), pick_proposer=FixedProposer(far),
                            place_proposer=FixedProposer(far, "place"), num_candidates=2)


def _release(stack, height: float) -> np.ndarray:
    """z_G down, the gripper 10 cm above a spot on the table at which the held cluster (below) sits
    ``height`` above the table top, away from the hanger."""
    X = DOWN.copy()
    X[:3, 3] = (0.45, -0.25, stack.station.scenario.table.top_z + height + 0.10)
    return X


#: 30 points within 1 mm of (0, 0, 0.10) in G: 10 cm below the gripper frame.
CLUSTER_G = np.array([0.0, 0.0, 0.10]) + np.random.default_rng(0).uniform(-0.001, 0.001, (30, 3))


def test_the_cluster_is_above_or_inside_the_table(stack) -> None:
    fd = stack.planner.model.fixture_distance
    for height, inside in ((0.02, False), (-0.01, True)):
        X = _release(stack, height)
        d = fd(CLUSTER_G @ X[:3, :3].T + X[:3, 3])
        assert np.all(d < 0) if inside else np.all(d > 0.015), (height, d.min(), d.max())


def test_points_inside_a_fixture_are_counted_along_the_way_in(stack) -> None:
    planner = stack.planner
    X = _release(stack, 0.02)  # released 2 cm above the table
    # coming down onto it from above, nothing is inside; coming up from under the table top, all are
    assert planner.held_inside_fixtures(X, np.array([0.0, 0.0, -1.0]), CLUSTER_G) == 0
    assert planner.held_inside_fixtures(X, np.array([0.0, 0.0, 1.0]), CLUSTER_G) == 30
    # sideways at the release height: 10 cm of clear air
    assert planner.held_inside_fixtures(X, np.array([1.0, 0.0, 0.0]), CLUSTER_G) == 0
    # a third of the points 1.5 cm lower: released inside the table top, only they are counted
    low = CLUSTER_G.copy()
    low[:10, 2] += 0.035
    assert planner.held_inside_fixtures(X, np.array([0.0, 0.0, -1.0]), low) == 10
    assert planner.held_inside_fixtures(X, np.array([0.0, 0.0, -1.0]), np.zeros((0, 3))) == 0


def _state(held_G: np.ndarray) -> SupervisorState:
    pick = Plan("pick", (), (), (), 0.0, held_object_xyz_G=held_G)
    scene = np.random.default_rng(1).uniform((0.3, -0.4, 0.0), (0.6, -0.1, 0.01), (200, 3))
    return SupervisorState(pick_plan=pick, scene=PointCloud(scene, np.full_like(scene, 0.5), frame="W"),
                           grasp=PointCloud(held_G, np.full_like(held_G, 0.5), frame="G"))


def _accept_all(monkeypatch, stack) -> list[float]:
    """plan_place that plans every pose and records the height of each one asked for."""
    heights = []

    def plan_place(X_WG, q_current, **kw):
        heights.append(round(float(X_WG[2, 3]), 4))
        return Plan("place", (), (), (), 1.0)

    monkeypatch.setattr(stack.planner, "plan_place", plan_place)
    return heights


def _plan(stack, monkeypatch, heights_above_table, limit):
    X = np.stack([_release(stack, h) for h in heights_above_table])
    proposals = PoseProposals(X, np.linspace(1.0, 0.5, len(X)), "place", {})
    # these releases meet no peg (a cluster on the table): the order tested is the threading test's alone
    monkeypatch.setattr(stack.supervisor, "config",
                        dataclasses.replace(stack.supervisor.config, place_max_inside=limit, place_need_peg=False))
    context = stack.supervisor.GetMyContextFromRoot(stack.context)
    return stack.supervisor._plan_place(context, _state(CLUSTER_G), proposals)


def test_a_release_inside_a_fixture_is_planned_after_one_in_the_clear(stack, monkeypatch) -> None:
    planned = _accept_all(monkeypatch, stack)
    plan, index, _, rejections, _ = _plan(stack, monkeypatch, (-0.01, 0.02), limit=5)
    assert isinstance(plan, Plan) and index == 1 and plan.info["held_inside"] == 0
    assert planned == [pytest.approx(_release(stack, 0.02)[2, 3])]  # the first was never planned
    assert len(rejections) >= 1 and {r.index for r in rejections} == {0}
    assert all(r.where == "placing_motion" and "30 points" in r.detail for r in rejections)


def test_releases_that_all_run_into_a_fixture_are_still_planned_in_order(stack, monkeypatch) -> None:
    planned = _accept_all(monkeypatch, stack)
    plan, index, _, rejections, _ = _plan(stack, monkeypatch, (-0.01, -0.012), limit=5)
    assert isinstance(plan, Plan) and index == 0 and plan.info["held_inside"] == 30
    assert planned == [pytest.approx(_release(stack, -0.01)[2, 3])]
    assert {r.index for r in rejections} == {0, 1}
    # without the test the first candidate is planned at once (its count still recorded)
    planned.clear()
    plan, index, _, rejections, _ = _plan(stack, monkeypatch, (-0.01, 0.02), limit=None)
    assert index == 0 and rejections == [] and plan.info["held_inside"] == 30 and len(planned) == 1


def test_the_threading_test_is_set_for_the_mug_only_and_checked() -> None:
    assert default_supervisor_config("mug_on_hanger").place_max_inside == MUG_PLACE_MAX_INSIDE == 30
    assert default_supervisor_config("bottle_on_tray").place_max_inside is None
    assert SupervisorConfig().place_max_inside is None
    with pytest.raises(ValueError, match="place_max_inside"):
        SupervisorConfig(place_max_inside=-1)


def test_a_set_aside_release_is_still_turned_when_searched_again(stack, monkeypatch) -> None:
    """Searched again without the limit, a set-aside candidate that fails at the place pose gets
    its turns about the peg, as it would have without the test (a stub planner)."""
    from test_release_turns import _fake_planner
    from test_release_turns import _release as _peg_release
    from test_release_turns import _state as _peg_state

    X0 = _peg_release()
    calls = _fake_planner(monkeypatch, stack, accept_turn=30.0)
    monkeypatch.setattr(stack.planner, "held_inside_fixtures", lambda X, u, held, **kw: 40 if np.allclose(X, X0) else 0)
    monkeypatch.setattr(stack.supervisor, "config",
                        dataclasses.replace(stack.supervisor.config, place_max_inside=30))
    proposals = PoseProposals(X0[None], np.array([1.0]), "place", {})
    context = stack.supervisor.GetMyContextFromRoot(stack.context)
    plan, index, _, rejections, turn = stack.supervisor._plan_place(context, _peg_state(X0), proposals)
    assert isinstance(plan, Plan) and index == 0 and turn == 30.0
    # never planned while set aside; searched again: as proposed (fails at the pose), then turned
    assert calls[0] == 0.0 and 0.0 not in calls[1:] and np.abs(calls[1:]) == pytest.approx([15.0, 15.0, 30.0], abs=3.0)
    assert [r.where for r in rejections][:1] == ["placing_motion"] and rejections[-1].where == "place"


def test_releases_from_above_are_searched_first(stack, monkeypatch) -> None:
    """Candidates marked ``from_above`` are planned before the others, each group in rank order; the
    mug's default configuration sets the 60-degree cone, the bottle's does not."""
    planned = []

    def plan_place(X_WG, q_current, **kw):
        planned.append(round(float(X_WG[2, 3]), 4))
        return Rejection(RejectReason.UNREACHABLE, "place", "test")

    monkeypatch.setattr(stack.planner, "plan_place", plan_place)
    heights = (0.02, 0.03, 0.04, 0.05)
    X = np.stack([_release(stack, h) for h in heights])
    proposals = PoseProposals(X, np.linspace(1.0, 0.5, 4), "place", {"from_above": [False, True, False, True]})
    monkeypatch.setattr(stack.supervisor, "config", dataclasses.replace(
        stack.supervisor.config, place_max_inside=None, place_turn_candidates=0, place_along_peg=False, num_approaches=1))
    context = stack.supervisor.GetMyContextFromRoot(stack.context)
    plan, index, _, rejections, _ = stack.supervisor._plan_place(context, _state(CLUSTER_G), proposals)
    assert plan is None and index == -1
    first_of = [planned.index(round(float(X[i, 2, 3]), 4)) for i in range(4)]
    assert first_of[1] < first_of[3] < first_of[0] < first_of[2]
    assert [r.index for r in rejections][:1] == [1]
    assert default_supervisor_config("mug_on_hanger").place_down_cone_deg == 60.0
    assert default_supervisor_config("bottle_on_tray").place_down_cone_deg is None

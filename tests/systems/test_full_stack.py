"""The full-stack diagram: it builds from each task's scenario, and the supervisor's transitions on
fixed inputs (stub proposers): a failed plan moves to the next candidate, an empty cloud ends with its
reason, only infeasible proposals end with NO_FEASIBLE_PICK (after every pick attempt), and a proposer error ends cleanly."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _stubs import FixedProposer, GroundTruthPick

from manip_system.sim.tasks import TASKS, sample_task_scenario
from manip_system.systems import Outcome, Phase, build_full_stack, run_episode
from manip_system.systems.full_stack import default_planner_config, default_supervisor_config
from manip_system.viz.meshcat_draw import start_meshcat


def _far_poses(k: int) -> np.ndarray:
    """Top-down poses 2.5 m in front of the robot: out of reach."""
    X = np.tile(np.diag([1.0, -1.0, -1.0, 1.0]), (k, 1, 1))
    X[:, :3, 3] = (2.5, 0.0, 0.1)
    X[:, 1, 3] = 0.05 * np.arange(k)
    return X


@pytest.mark.parametrize("task", TASKS)
def test_full_stack_builds_with_named_subsystems_and_ports(task):
    pick, place = FixedProposer(_far_poses(2)), FixedProposer(_far_poses(2), "place")
    stack = build_full_stack(sample_task_scenario(task, 0), pick_proposer=pick, place_proposer=place,
                             num_candidates=4, seed=3)
    d = stack.diagram
    for name in ("station", "observer", "proposer", "supervisor", "executor"):
        assert d.GetSubsystemByName(name) is not None
    sup = stack.supervisor
    assert {sup.get_input_port(i).get_name() for i in range(sup.num_input_ports())} == {
        "iiwa.position_measured", "iiwa.position_commanded", "wsg.state_measured", "progress", "observation",
        "proposals"}
    assert {sup.get_output_port(i).get_name() for i in range(sup.num_output_ports())} == {
        "plan", "observation_request", "proposal_request", "status"}
    assert [d.get_output_port(i).get_name() for i in range(d.num_output_ports())] == ["status", "plan"]
    assert d.num_input_ports() == 0  # everything is wired inside
    dot = d.GetGraphvizString(max_depth=1)
    assert all(name in dot for name in ("supervisor", "proposer", "observer", "executor", "station"))
    assert stack.observer.HasOutputPort("observation") and stack.observer.HasOutputPort("scene_point_cloud")
    assert stack.supervisor.config.num_candidates == 4 and stack.supervisor.config.seed == 3
    # At rest before the first observation: no requests, no plan, the command holds q0.
    stack.simulator.AdvanceTo(0.2)
    s = stack.status()
    assert s.phase is Phase.SETTLE and s.outcome is Outcome.RUNNING and s.plan is None
    assert s.observation_request is None and stack.proposer.num_calls == 0
    q_cmd = stack.executor.GetOutputPort("iiwa.position").Eval(stack.executor.GetMyContextFromRoot(stack.context))
    np.testing.assert_allclose(q_cmd, stack.station.scenario.q0, atol=1e-9)
    # The pick-stage grasp cloud is the gripper's own geometry in G.
    g = stack.supervisor.pick_grasp_cloud
    assert g.frame == "G" and len(g) == 400 and np.abs(g.xyz).max() < 0.2


class _UnreachableFirst(GroundTruthPick):
    """An unreachable candidate first, then the ground-truth grasps."""

    def propose(self, scene, grasp, num_samples=10, seed=0):
        gt = super().propose(scene, grasp, num_samples - 1, seed)
        X = np.concatenate([_far_poses(1), gt.X_WG])
        return dataclasses.replace(gt, X_WG=X, scores=np.arange(len(X), 0, -1.0))


def test_failed_plan_moves_to_next_candidate():
    pick = _UnreachableFirst()
    stack = build_full_stack(sample_task_scenario("bottle_on_tray", 0), pick_proposer=pick,
                             place_proposer=FixedProposer(_far_poses(1), "place"), num_candidates=4)
    pick.stack = stack
    while stack.status().phase in (Phase.SETTLE, Phase.OBSERVE_PICK, Phase.PROPOSE_PICK):
        stack.simulator.AdvanceTo(stack.context.get_time() + 0.05)
        assert stack.context.get_time() < 2.0, stack.status().phase
    s = stack.status()
    assert s.phase is Phase.EXECUTE_PICK, s.reason
    assert s.info["pick_index"] == 1
    (rejections,) = s.info["pick_rejections"]
    assert len(rejections) == 1 and rejections[0].startswith("candidate 0: ")
    np.testing.assert_allclose(s.plan.key_pose("grasp").X_WG, s.proposals.X_WG[1], atol=1e-9)
    assert s.plan.stage == "pick" and len(s.scene) >= 50 and s.timings["planning"] > 0


def test_empty_cloud_ends_with_its_reason():
    scenario = sample_task_scenario("mug_on_hanger", 0)
    scenario = dataclasses.replace(scenario, perception=dataclasses.replace(
        scenario.perception, crop_min=(5.0, 5.0, 5.0), crop_max=(6.0, 6.0, 6.0)))  # crops everything away
    pick = FixedProposer(_far_poses(1))
    stack = build_full_stack(scenario, pick_proposer=pick, place_proposer=FixedProposer(_far_poses(1), "place"))
    out = run_episode(stack, timeout_s=5.0)
    assert out["outcome"] == "empty_cloud" and "scene cloud has 0 points" in out["reason"], out["reason"]
    assert not out["success"] and not out["pick_success"] and pick.calls == []
    assert out["sim_seconds"] < 0.6 and out["phases"][-1][1] == "done"


def test_only_infeasible_proposals_end_with_no_feasible_pick():
    pick = FixedProposer(_far_poses(3))
    meshcat = start_meshcat()
    stack = build_full_stack(sample_task_scenario("bottle_on_tray", 1), pick_proposer=pick,
                             place_proposer=FixedProposer(_far_poses(1), "place"), num_candidates=3, meshcat=meshcat)
    out = run_episode(stack, timeout_s=10.0)
    # Meshcat shows the fused cloud and every candidate as a triad.
    assert meshcat.HasPath("supervisor/scene_cloud")
    assert all(meshcat.HasPath(f"supervisor/pick_candidates/{i:03d}/z") for i in range(3))
    assert out["outcome"] == "no_feasible_pick", out["reason"]
    # A search without a plan uses a pick attempt: observed and proposed again, with a new seed.
    assert out["reason"].startswith("no pick candidate of 3 had a plan in attempt 3 of 3: candidate 0: ")
    assert [len(r) for r in out["info"]["pick_rejections"]] == [3, 3, 3]
    assert len(pick.calls) == 3 and len({c[2] for c in pick.calls}) == 3
    assert [p[1] for p in out["phases"]].count("observe_pick") == 3 and out["info"]["grasp_attempts"] == 3
    assert set(out["timings"]) >= {"perception", "proposal", "planning", "execution"}
    assert out["timings"]["perception"] > 0 and out["timings"]["planning"] > 0


def test_proposer_error_ends_with_no_feasible_pick():
    class Broken:
        def propose(self, scene, grasp, num_samples=10, seed=0):
            raise ValueError("checkpoint gave NaN poses")

    stack = build_full_stack(sample_task_scenario("bottle_on_tray", 1), pick_proposer=Broken(),
                             place_proposer=Broken())
    out = run_episode(stack, timeout_s=5.0)
    assert out["outcome"] == "no_feasible_pick" and "NaN poses" in out["reason"], out


class _MovedFirst(GroundTruthPick):
    """The best ground-truth grasp moved by ``offset_G`` (in its own frame G) first, then the rest."""

    def __init__(self, offset_G) -> None:
        self.offset_G = np.asarray(offset_G, dtype=float)

    def propose(self, scene, grasp, num_samples=10, seed=0):
        gt = super().propose(scene, grasp, num_samples - 1, seed)
        moved = gt.X_WG[0].copy()
        moved[:3, 3] += moved[:3, :3] @ self.offset_G
        X = np.concatenate([moved[None], gt.X_WG])
        return dataclasses.replace(gt, X_WG=X, scores=np.arange(len(X), 0, -1.0))


def _plan_pick(pick, config=None):
    stack = build_full_stack(sample_task_scenario("bottle_on_tray", 0), pick_proposer=pick,
                             place_proposer=FixedProposer(_far_poses(1), "place"), num_candidates=4,
                             supervisor_config=config)
    pick.stack = stack
    while stack.status().phase in (Phase.SETTLE, Phase.OBSERVE_PICK, Phase.PROPOSE_PICK):
        stack.simulator.AdvanceTo(stack.context.get_time() + 0.05)
        assert stack.context.get_time() < 2.0, stack.status().phase
    return stack, stack.status()


def test_a_bottle_grasp_left_off_the_pads_middle_is_planned_last():
    """3 cm off the cap along the pads: centred by the bound (2 cm), still 1 cm off, so the bottle's
    supervisor plans the next candidate first; with ``pick_off_center`` off it tries it first."""
    s = _plan_pick(_MovedFirst((0.0, 0.03, 0.0)))[1]
    assert s.phase is Phase.EXECUTE_PICK, s.reason
    assert s.info["pick_off_center"] == [[0]] and s.info["pick_index"] == 1 and s.info["pick_rejections"] == [[]]
    assert abs(s.info["pick_centering_mm"][0][0]) == pytest.approx(20.0)
    s = _plan_pick(_MovedFirst((0.0, 0.03, 0.0)),
                   dataclasses.replace(default_supervisor_config("bottle_on_tray"), pick_off_center=None))[1]
    assert "pick_off_center" not in s.info
    assert s.info["pick_index"] == 0 or s.info["pick_rejections"][0][0].startswith("candidate 0: ")


def test_a_bottle_grasp_reaching_the_shoulder_is_backed_off():
    """2.5 cm deeper than the cap's middle, the fingertips reach 7 mm or more into the shoulder: the
    supervisor backs the grasp off along -z_G until they reach no more than a few millimetres into
    it, and plans it; the ground-truth grasps after it are left alone."""
    stack, s = _plan_pick(_MovedFirst((0.0, 0.0, 0.025)))
    assert s.phase is Phase.EXECUTE_PICK and s.info["pick_index"] == 0, s.reason
    back = s.info["pick_backoff_mm"][0]
    assert 4.0 <= back[0] <= 20.0 and not any(back[1:])
    bottle = stack.station.object_models["bottle"]
    z_tip = stack.planner.pad_region(stack.supervisor.opening).z_range[1]
    X_OG = np.linalg.solve(stack.X_WO("bottle"), s.plan.key_pose("grasp").X_WG)
    tips_O = X_OG[2, 3] - z_tip  # z_G points down the bottle
    shoulder_top = bottle.z_neck_start
    assert tips_O - back[0] / 1000 < shoulder_top - 0.007  # where they were
    assert tips_O > shoulder_top - 0.005


def test_only_the_bottle_is_let_go_turned_180_degrees_about_z_G():
    """A bottle held by its cap turned with the WSG is the same release; a mug held by its rim is not."""
    assert default_planner_config("bottle_on_tray").try_flipped_place
    assert not default_planner_config("mug_on_hanger").try_flipped_place


def test_only_the_mug_reaches_its_pre_place_along_the_placing_motion():
    """The mug's handle meets the peg's tip when it comes to the pre-place from the side."""
    assert default_planner_config("mug_on_hanger").place_lead_in == pytest.approx(0.05)
    assert default_planner_config("bottle_on_tray").place_lead_in == 0.0


def test_cli_help_names_each_tasks_default_pick_refinement() -> None:
    from manip_system.cli import _REFINE_HELP
    from manip_system.systems.full_stack import DEFAULT_REFINE_PICKS

    assert set(DEFAULT_REFINE_PICKS) == {"mug_on_hanger", "bottle_on_tray"}
    for task, mode in DEFAULT_REFINE_PICKS.items():
        assert f"{task}: {mode}" in _REFINE_HELP, (task, mode)

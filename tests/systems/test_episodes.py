"""Complete episodes in the full stack with stub proposers (each 15-60 s of wall time on 2 cores).

- ground-truth proposals (the scripted grasp and place, computed from the true object pose inside the
  stub only) succeed physically for one seed per task, with the documented outcome fields;
- a grasp that closes on nothing is retried once with new proposals, then ends with GRASP_FAILED;
- the object taken out of the gripper after the pick ends with GRASP_LOST, not a hang or crash.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from _stubs import FixedProposer, GroundTruthPick, GroundTruthPlace
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity

from manip_system.sim.tasks import TASK_OBJECTS, sample_task_scenario
from manip_system.systems import TIMING_KEYS, Phase, build_full_stack, run_episode
from manip_system.systems.approach import directions_around
from manip_system.systems.full_stack import default_supervisor_config

PHASES = ["settle", "observe_pick", "propose_pick", "execute_pick", "inspect", "observe_place", "propose_place",
          "execute_place", "done"]


def _gt_stack(task: str, seed: int, hint: bool | str = True):
    pick = GroundTruthPick()
    place = GroundTruthPlace(hint is True, cone_hint_deg=15.0 if hint == "cone" else None,
                             decoy_height=0.2 if task == "bottle_on_tray" else None)
    # With the cone hint, the test is of the search around it: the release is not threaded (threaded,
    # it would meet the peg beside its hole and be approached along the peg first); unthreaded, it
    # meets no peg in the clouds, so it is not held back for one (``place_need_peg``) either.
    config = (dataclasses.replace(default_supervisor_config(task), place_thread_hole=False, place_need_peg=False)
              if hint == "cone" else None)
    stack = build_full_stack(sample_task_scenario(task, seed), pick_proposer=pick, place_proposer=place,
                             num_candidates=6, supervisor_config=config)
    pick.stack = place.stack = stack
    return stack, place


@pytest.mark.slow
@pytest.mark.parametrize("task,seed,hint", [("mug_on_hanger", 0, False), ("mug_on_hanger", 0, "cone"),
                                           ("bottle_on_tray", 0, True)])
def test_ground_truth_proposals_complete_the_episode(task, seed, hint):
    """The mug's place comes without an approach hint: the supervisor derives the threading direction
    from the clouds (within 15 deg of the true peg axis); or with a hint 15 deg off the peg axis, which
    it searches around (the chosen direction is one of the cone's); the bottle's comes with the
    exact hint, after a decoy 20 cm above the true release that looks ten times less like the
    demonstrations (it is not tried)."""
    stack, place = _gt_stack(task, seed, hint)
    out = run_episode(stack, timeout_s=40.0)
    assert out["outcome"] == "success", out["reason"]
    assert json.loads(json.dumps(out)) == out  # JSON-ready
    assert out["success"] and out["pick_success"] and out["place_success"], out
    assert [p[1] for p in out["phases"]] == PHASES
    pick = out["pick_check"]
    assert pick["lift_m"] > 0.08 and pick["slip_m"] < 0.01 and pick["held_s"] >= 1.0, pick
    if task == "mug_on_hanger":
        assert "hanger" in out["place_check"]["touching"] and "world" not in out["place_check"]["touching"]
    else:
        assert out["place_check"]["tilt_deg"] < 15.0
    # The stub released where the ground truth says (for the object as held when it moved there).
    err = out["place_error"]
    assert err["position_m"] < 0.005 and err["angle_deg"] < 2.0 and err["within_tolerance"], err
    executed = out["executed_place_error"]  # as threaded, slid or turned by the supervisor
    assert executed["within_tolerance"] and executed["position_m"] < 0.01, executed
    # Measured grasp width: closed on the object, neither on nothing nor still open.
    (width,) = out["info"]["grasp_widths"]
    assert 0.003 < width < 0.06, width
    assert out["info"]["grasp_attempts"] == 1 and out["info"]["proposer_calls"] == 2
    for key in TIMING_KEYS:
        assert out["timings"][key] > 0.0, key
    assert out["timings"]["total"] >= sum(out["timings"][k] for k in TIMING_KEYS)
    assert 5.0 < out["sim_seconds"] < 40.0
    u = np.asarray(out["info"]["place_approach_W"])
    angle = np.degrees(np.arccos(np.clip(u @ place.true_approach / np.linalg.norm(u), -1.0, 1.0)))
    if task == "bottle_on_tray":
        assert out["info"]["place_index"] == 1, out["info"]
        assert out["info"]["place_rejections"][0].startswith("candidate 0: unlike_demonstrations"), out["info"]
    if hint == "cone":
        cone = directions_around(place.given_hint)
        assert np.abs(cone - u / np.linalg.norm(u)).max(1).min() < 1e-3, (u, cone)  # 4-digit rounding
        assert angle < 56.0, (u, place.true_approach)  # at most 15 + 40 deg off
    else:
        assert angle < (15.0 if not hint else 1e-3), (u, place.true_approach)


@pytest.mark.slow
def test_grasp_on_nothing_is_retried_then_fails():
    # A free top-down grasp pose 12 cm above the table, away from every object: the fingers close on air.
    X = np.diag([1.0, -1.0, -1.0, 1.0])
    X[:3, 3] = (0.45, 0.0, 0.12)
    pick = FixedProposer(X[None])
    stack = build_full_stack(sample_task_scenario("bottle_on_tray", 0), pick_proposer=pick,
                             place_proposer=FixedProposer(X[None], "place"))
    out = run_episode(stack, timeout_s=45.0)
    assert out["outcome"] == "grasp_failed", out["reason"]
    assert "grasp 3 of 3 closed on nothing" in out["reason"]
    assert len(pick.calls) == 3 and len({c[2] for c in pick.calls}) == 3  # re-proposed with new seeds
    assert len(out["info"]["grasp_widths"]) == 3 and max(out["info"]["grasp_widths"]) < 0.003
    assert [p[1] for p in out["phases"]].count("observe_pick") == 3  # re-observed
    assert not out["pick_success"] and not out["success"]


@pytest.mark.slow
def test_object_removed_after_pick_ends_with_grasp_lost():
    stack, _ = _gt_stack("bottle_on_tray", 1)
    obj = TASK_OBJECTS["bottle_on_tray"][0]
    removed = []

    def take_away(st, status):
        if status.phase is Phase.INSPECT and not removed:
            plant = st.station.plant
            body = plant.get_body(plant.GetBodyIndices(st.station.objects[obj])[0])
            plant.SetFreeBodyPose(st.plant_context, body, RigidTransform([0.3, -0.45, 0.002]))
            plant.SetFreeBodySpatialVelocity(st.plant_context, body, SpatialVelocity(np.zeros(6)))
            removed.append(st.context.get_time())

    out = run_episode(stack, timeout_s=30.0, callback=take_away)
    assert removed, "the episode never reached the inspection phase"
    assert out["outcome"] == "grasp_lost", out["reason"]
    assert out["reason"].startswith("object lost in inspect")
    assert out["sim_seconds"] < removed[0] + 1.0  # detected within a second, no hang
    assert not out["success"] and not out["place_success"]


@pytest.mark.slow
def test_no_place_plan_puts_the_object_back_and_picks_it_again_elsewhere():
    """A place pose out of the arm's reach: the bottle goes back where it was picked (upright, within
    3 cm), is picked again with a grasp away from the first, and after the second failed place the
    episode ends with NO_FEASIBLE_PLACE (one put-back allowed)."""
    far = np.diag([1.0, -1.0, -1.0, 1.0])
    far[:3, 3] = (2.0, 0.0, 0.3)
    pick = GroundTruthPick()
    place = FixedProposer(far[None], "place")
    stack = build_full_stack(sample_task_scenario("bottle_on_tray", 0), pick_proposer=pick, place_proposer=place)
    pick.stack = stack
    obj = TASK_OBJECTS["bottle_on_tray"][0]
    seen = {}

    def watch(st, status):
        seen.setdefault("X_WO_start", st.X_WO(obj))
        if status.regrasps == 1 and status.phase is Phase.OBSERVE_PICK and "X_WO_back" not in seen:
            seen["X_WO_back"] = st.X_WO(obj)
        seen["status"] = status

    out = run_episode(stack, timeout_s=60.0, callback=watch)
    assert out["outcome"] == "no_feasible_place", out["reason"]
    assert out["reason"].startswith("no place candidate of 1 had a plan")
    phases = [p[1] for p in out["phases"]]
    assert phases.count("observe_pick") == 2 and phases.count("execute_place") == 1, phases
    assert len(out["info"]["put_backs"]) == 1 and len(place.calls) == 2
    assert out["pick_success"] and not out["success"]
    X0, X1 = seen["X_WO_start"], seen["X_WO_back"]
    assert np.linalg.norm(X1[:2, 3] - X0[:2, 3]) < 0.03, (X0[:3, 3], X1[:3, 3])
    assert np.degrees(np.arccos(np.clip(X1[2, 2], -1.0, 1.0))) < 10.0  # standing again
    (tried,) = seen["status"].grasps_tried
    second = np.asarray(out["info"]["pick_X_WG"])
    turned = np.arccos(np.clip((np.trace(second[:3, :3].T @ tried[:3, :3]) - 1) / 2, -1.0, 1.0))
    assert np.linalg.norm(second[:3, 3] - tried[:3, 3]) >= 0.02 or turned >= 0.5  # another grasp

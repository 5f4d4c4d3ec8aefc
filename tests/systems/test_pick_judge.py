"""Pick judging (``PickJudge``): every lifted grasp is judged, and after a put-back the episode's pick
is the later grasp's, measured from where that attempt found the object."""

from __future__ import annotations

import numpy as np

from manip_system.systems import Phase
from manip_system.systems.full_stack import MIN_HOLD, MIN_LIFT, PickJudge


class _World:
    """Ground-truth poses a test moves by hand: object O and gripper G, translations only."""

    def __init__(self):
        self.p_WO = np.array([0.5, -0.2, 0.05])
        self.p_WG = np.array([0.5, -0.2, 0.30])

    def X_WO(self) -> np.ndarray:
        X = np.eye(4)
        X[:3, 3] = self.p_WO
        return X

    def X_WG(self) -> np.ndarray:
        X = np.eye(4)
        X[:3, 3] = self.p_WG
        return X


def _grasp_and_lift(judge: PickJudge, world: _World, attempt: int, t: float, lift: float, hold: float) -> float:
    """One attempt: observe, close on the object, lift it by ``lift`` (or leave it if 0), inspect for
    ``hold`` seconds, propose the place. Returns the time after it."""
    judge.update(attempt, Phase.OBSERVE_PICK, t)
    world.p_WG = world.p_WO + (0.0, 0.0, 0.1)
    judge.update(attempt, Phase.EXECUTE_PICK, t + 1.0)
    world.p_WG = world.p_WG + (0.0, 0.0, 0.3)
    world.p_WO = world.p_WO + (0.0, 0.0, lift)
    judge.update(attempt, Phase.INSPECT, t + 2.0)
    judge.update(attempt, Phase.PROPOSE_PLACE, t + 2.0 + hold)
    return t + 3.0 + hold


def test_the_grasp_placed_after_a_put_back_is_the_one_judged():
    world = _World()
    judge = PickJudge(world.X_WO, world.X_WG)
    judge.update(0, Phase.SETTLE, 0.0)
    # First grasp closes on something else: the object stays on the table. Put back, try again.
    t = _grasp_and_lift(judge, world, 1, 0.1, lift=0.0, hold=0.3)
    world.p_WO = world.p_WO + (0.02, 0.01, 0.0)  # nudged by the put-back
    t = _grasp_and_lift(judge, world, 2, t, lift=0.3, hold=2.0)
    judge.update(2, Phase.EXECUTE_PLACE, t)
    check = judge.result(t + 5.0)
    assert [c.ok for c in judge.checks] == [False, True]
    assert judge.checks[0].values["lift_m"] == 0.0
    assert check is judge.checks[1] and check.ok
    assert abs(check.values["lift_m"] - 0.3) < 1e-12 and check.values["slip_m"] < 1e-12
    assert abs(check.values["held_s"] - 2.0) < 1e-9


def test_a_single_grasp_is_judged_once_on_lift_slip_and_hold():
    for lift, slip, hold, ok in [(0.3, 0.0, 2.0, True), (MIN_LIFT - 0.01, 0.0, 2.0, False),
                                 (0.3, 0.02, 2.0, False), (0.3, 0.0, MIN_HOLD - 0.5, False)]:
        world = _World()
        judge = PickJudge(world.X_WO, world.X_WG)
        judge.update(1, Phase.OBSERVE_PICK, 0.3)
        world.p_WG = world.p_WO + (0.0, 0.0, 0.1)
        world.p_WG, world.p_WO = world.p_WG + (0.0, 0.0, lift), world.p_WO + (0.0, 0.0, lift)
        judge.update(1, Phase.INSPECT, 4.0)
        world.p_WO = world.p_WO + (0.0, 0.0, -slip)
        judge.update(1, Phase.PROPOSE_PLACE, 4.0 + hold)
        world.p_WO = world.p_WO + (0.0, 0.0, -0.2)  # released later: no second judgement
        judge.update(1, Phase.DONE, 20.0)
        check = judge.result(25.0)
        assert len(judge.checks) == 1 and check.ok is ok, (lift, slip, hold, check.reason)
        assert abs(check.values["lift_m"] - (lift - slip)) < 1e-12


def test_no_lifted_grasp_gives_no_pick_check():
    world = _World()
    judge = PickJudge(world.X_WO, world.X_WG)
    for attempt in (1, 2, 3):  # no plan in any attempt: never inspected
        judge.update(attempt, Phase.OBSERVE_PICK, attempt)
        judge.update(attempt, Phase.PROPOSE_PICK, attempt + 0.05)
    assert judge.result(4.0) is None and judge.checks == []

"""Scripted pick-and-place in the station: the physics holds a grasp and completes both tasks.

Each episode: ground-truth grasp, planned pick, lift 15 cm, hold 2 s, planned place, release, 3 s
settle. These are the slowest tests of the suite (about 15-40 s each on 2 cores).
"""

from __future__ import annotations

import pytest

from manip_system.demos.scripted import run_scripted_episode
from manip_system.sim.tasks import LIFT_HEIGHT

CASES = [("mug_on_hanger", s) for s in (0, 1, 3)] + [("bottle_on_tray", s) for s in (0, 1, 2)]


@pytest.mark.slow
@pytest.mark.parametrize("task,seed", CASES, ids=[f"{t}-{s}" for t, s in CASES])
def test_scripted_episode(task: str, seed: int) -> None:
    out = run_scripted_episode(task, seed, hold_seconds=2.0)
    pick = out["pick_check"]
    # Lifted 15 cm and held 2 s within 1 cm of the grasped pose relative to the gripper.
    assert pick["lift_m"] == pytest.approx(LIFT_HEIGHT, abs=0.01), pick
    assert pick["slip_m"] < 0.01, pick
    assert out["pick_success"], out["reason"]
    place = out["place_check"]
    if task == "mug_on_hanger":
        assert "hanger" in place["touching"] and "world" not in place["touching"], place
    else:
        assert place["tilt_deg"] < 15.0, place
    assert out["place_success"], out["reason"]
    assert out["success"] and out["reason"] == "success"
    for key in ("perception", "planning", "execution", "total"):
        assert out["timings"][key] > 0.0
    expected = {"mug", "hanger"} if task == "mug_on_hanger" else {"bottle", "tray"}
    assert set(out["instances"]) >= expected

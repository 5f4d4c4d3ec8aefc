"""Scenes start with the robot clear of the supports: a support pose that meets the robot at its start
configuration is drawn again, and a scene that needs no redraw is drawn exactly as before."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from manip_system.sim import tasks
from manip_system.sim.scenario import Pose
from manip_system.sim.start_clearance import robot_start_contacts
from manip_system.sim.station import make_object
from manip_system.sim.tasks import sample_task_scenario

#: The one evaluation scene (of 500: both tasks, every split, 50 seeds each) whose first hanger draw
#: put the peg inside the gripper at the robot's start.
MEETS_ROBOT = ("mug_on_hanger", "all_combined", 622)


def _spec(scenario, name):
    return next(o for o in scenario.objects if o.name == name)


def test_a_hanger_moved_onto_the_gripper_is_reported_and_one_on_the_table_is_not():
    scenario = sample_task_scenario("mug_on_hanger", 0)
    hanger = _spec(scenario, "hanger")
    assert robot_start_contacts(scenario, [hanger]) == []
    # The home pose has G 0.31 m up at (0.505, 0): stand the post, raised 10 cm, through it.
    x = 0.505 - make_object(hanger, scenario).post_xy[0]
    onto = dataclasses.replace(hanger, pose=Pose(xyz=(x, 0.0, 0.1), rpy=(0.0, 0.0, 0.0)))
    assert robot_start_contacts(scenario, [onto]) == ["hanger"]
    # 30 cm to the side it clears the robot but comes within 25 cm of it.
    aside = dataclasses.replace(hanger, pose=Pose(xyz=(0.5, 0.3, 0.0), rpy=(0.0, 0.0, np.pi)))
    assert robot_start_contacts(scenario, [aside]) == []
    assert robot_start_contacts(scenario, [aside], distance=0.25) == ["hanger"]


def test_a_support_meeting_the_robot_is_drawn_again_and_other_scenes_are_unchanged(monkeypatch):
    task, split, seed = MEETS_ROBOT
    redrawn = sample_task_scenario(task, split=split, seed=seed)
    assert robot_start_contacts(redrawn, [_spec(redrawn, "hanger")]) == []
    others = {s: sample_task_scenario(task, split=split, seed=s) for s in (seed - 1, seed + 1)}

    monkeypatch.setattr(tasks, "MAX_TARGET_REDRAWS", 0)
    with pytest.raises(ValueError, match="'hanger' clear of the robot's start"):
        sample_task_scenario(task, split=split, seed=seed)
    for s, scenario in others.items():  # no redraw needed: the same scene with or without the check
        assert sample_task_scenario(task, split=split, seed=s) == scenario

    from manip_system.sim import start_clearance

    monkeypatch.setattr(start_clearance, "robot_start_contacts", lambda scenario, specs, distance=0.0: [])
    unchecked = sample_task_scenario(task, split=split, seed=seed)  # the first draw, kept as it is
    first, again = _spec(unchecked, "hanger"), _spec(redrawn, "hanger")
    assert robot_start_contacts(unchecked, [first]) == ["hanger"]
    # Only the hanger's pose was drawn again: the mug and the hanger's instance are the first draw's.
    assert _spec(redrawn, "mug") == _spec(unchecked, "mug")
    assert (again.seed, again.split) == (first.seed, first.split)
    assert np.linalg.norm(np.subtract(again.pose.xyz, first.pose.xyz)) > 0.01

"""Regression guard on the shipped checkpoints (models/checkpoints/), on stored held-out scenes.

Each stored scene (tests/eval/data/heldout_<task>.npz) is a demonstrator episode on a held-out
seed (never trained on) with its ground truth; the valid targets come from that geometry
(:mod:`manip_system.eval.targets`). The scenes were picked among the 10 held-out default scenes
as ones on which the shipped models put their top-1 on a valid target: bottle seed 10001 (pick
0.1 cm / 2 deg, place 0.1 cm / 4 deg) and mug seed 10001 (pick). The mug place model is not
guarded: on no held-out default scene is its top-1 within 1 cm / 5 deg (1-2.5 cm and 4-14 deg
off the nearest threaded release). A guard against regressions, not a measure of accuracy
(``manip-system bench propose`` measures that). The second test moves the whole scene by a
random rigid ΔX (any rotation, up to 0.5 m): a bi-equivariant model must still put its top-1
proposal on a valid target of the moved scene.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from manip_system.eval.propose_bench import moved_scene, stage_errors
from manip_system.learning.dataset import load_demo
from manip_system.learning.pose_model import PoseModel, checkpoint_path

torch.set_num_threads(1)
DATA = Path(__file__).parent / "data"
#: (task, stage) pairs the guard covers.
CASES = [("bottle_on_tray", "pick"), ("bottle_on_tray", "place"), ("mug_on_hanger", "pick")]
#: The seed of every propose call here (fixed: a regression guard must be deterministic).
SEED = 0


def _scene(task: str):
    """The stored held-out scene of ``task``."""
    return load_demo(DATA / f"heldout_{task}.npz")


@pytest.fixture(scope="module")
def models() -> dict:
    return {(t, s): PoseModel.load(checkpoint_path(t, s)) for t, s in CASES}


def _random_motion(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    X = np.eye(4)
    X[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    d = rng.normal(size=3)
    X[:3, 3] = rng.uniform(0.1, 0.5) * d / np.linalg.norm(d)
    return X


def _top1(model: PoseModel, task: str, stage: str, demo) -> tuple[bool, float, float]:
    s = demo.stage(stage)
    proposals = model.propose(s.scene, s.grasp, num_samples=10, seed=SEED)
    e = stage_errors(task, stage, demo, proposals.X_WG[:1])[0]
    return e.ok, e.position, float(np.degrees(e.angle))


@pytest.mark.parametrize("task,stage", CASES)
def test_top1_on_a_stored_heldout_scene_is_a_valid_target(models, task: str, stage: str) -> None:
    ok, dp, da = _top1(models[(task, stage)], task, stage, _scene(task))
    assert ok, f"{task}/{stage}: top-1 is {dp * 100:.2f} cm / {da:.1f} deg from a valid target"


@pytest.mark.parametrize("task,stage", CASES)
def test_proposals_follow_a_moved_scene(models, task: str, stage: str) -> None:
    demo = _scene(task)
    X = _random_motion(np.random.default_rng(7 + len(task) + len(stage)))
    ok, dp, da = _top1(models[(task, stage)], task, stage, moved_scene(demo, X))
    assert ok, f"{task}/{stage} moved: top-1 is {dp * 100:.2f} cm / {da:.1f} deg off"


def test_a_release_stands_on_a_raised_tray_once_the_floor_is_found_or_told(models) -> None:
    """Held-out all-combined bottle scene seed 14004 (demo_0004 of the bench's cache): a tray
    raised 3.9 cm on a pedestal and tilted 9 degrees. Blind to the table (which the scene cloud
    is cropped above; ``with_support(False)``), the place model's top-1 hangs the bottle under the
    tray's plate, 178 degrees from upright, the gripper through the table. By default it finds the
    table in the scene cloud (where the pedestal and the clutter are cut), and told the table top's
    height it knows it: either way its particles through it are turned over while sampled and its
    top-1 is a valid release."""
    demo = load_demo(DATA / "heldout_bottle_on_tray_all_combined.npz")
    s, model = demo.place, models[("bottle_on_tray", "place")]
    alone = model.with_support(False).propose(s.scene, s.grasp, 10, 4)
    blind = stage_errors("bottle_on_tray", "place", demo, alone.X_WG[:1])[0]
    assert np.degrees(blind.angle) > 170.0, np.degrees(blind.angle)
    assert alone.info["floor"] == "none"
    found, told = model.propose(s.scene, s.grasp, 10, 4), model.propose(s.scene, s.grasp, 10, 4, floor_z=0.0)
    for p in (found, told):
        e = stage_errors("bottle_on_tray", "place", demo, p.X_WG[:1])[0]
        assert e.ok, f"top-1 ({p.info['floor']}) is {e.position * 100:.2f} cm / {np.degrees(e.angle):.1f} deg off"
    assert told.info["floor"] == "told" and told.info["floor_z"] == 0.0
    assert found.info["floor"] == "found" and found.info["support_normal"][2] > np.cos(np.radians(5.0))
    assert abs(found.info["support_offset"] - 0.003) < 0.01  # the crop's plane, 3 mm above the table


@pytest.mark.parametrize("task", ["bottle_on_tray", "mug_on_hanger"])
def test_shipped_checkpoints_hold_one_template_per_demonstration(task: str) -> None:
    for stage in ("pick", "place"):
        model = PoseModel.load(checkpoint_path(task, stage))
        assert model.templates is not None and len(model.templates) == 10, (task, stage)
        assert model.templates.time == pytest.approx(model.sampler.t_end)
        # the demonstrated approach, in G: pick along +z_G; bottle place straight down, mug place
        # along the peg (a world direction with a horizontal part, however G is turned)
        a_G = model.templates.approach_G.numpy()
        if stage == "pick":
            np.testing.assert_allclose(a_G, np.tile([0.0, 0.0, 1.0], (10, 1)), atol=1e-9)
        elif task == "bottle_on_tray":
            assert np.all(a_G[:, 2] > np.cos(np.radians(10.0))), a_G  # G's z points down at an upright release
        else:
            assert np.ptp(a_G, axis=0).max() > 0.5, a_G  # varies with the demonstrated grasp


def test_only_the_standing_release_is_turned_over_at_the_floor() -> None:
    """The bottle's ten demonstrations stand it on the tray (end-on), the mug's hang it on the peg:
    only the bottle place model turns particles through the floor over; picks never do."""
    for task, stands in (("bottle_on_tray", True), ("mug_on_hanger", False)):
        place = PoseModel.load(checkpoint_path(task, "place"))
        assert sum(u is not None for u in place.patches.far_ends) == (10 if stands else 0), task
        assert place.patches.stands is stands and place.turns_over is stands, task
        assert PoseModel.load(checkpoint_path(task, "pick")).turns_over is False, task

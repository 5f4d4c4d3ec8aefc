"""Valid-target errors: zero on every valid mode, the true distance off it."""

from __future__ import annotations

import numpy as np
import pytest

from manip_system.eval.targets import (
    EXACT_RELEASES,
    MUG_HANG_BACK,
    MUG_HANG_SLIDE,
    MUG_HANG_SWING,
    bottle_pick_error,
    bottle_place_error,
    mug_hang_release,
    mug_hang_releases,
    mug_hang_slides,
    mug_pick_error,
    mug_place_error,
)
from manip_system.sim.objects import Bottle, Hanger, Mug, Tray


def _pose(rng: np.random.Generator) -> np.ndarray:
    yaw = rng.uniform(-np.pi, np.pi)
    X = np.eye(4)
    X[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    X[:3, 3] = rng.uniform(-0.5, 0.5, 3)
    return X


def _rot_y(a: float) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    return X


FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])


def _rot_z4(a: float) -> np.ndarray:
    X = np.eye(4)
    X[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return X


def test_mug_rim_grasps_are_valid_everywhere_and_offsets_measured() -> None:
    rng = np.random.default_rng(0)
    mug = Mug.sample(3)
    X_WO = _pose(rng)
    a = mug.handle_clearance_angle()
    modes = set()
    for phi in np.linspace(a + 0.01, 2 * np.pi - a - 0.01, 9):
        for tilt in (-0.25, 0.0, 0.25):
            for flip in (np.eye(4), FLIP):
                X = X_WO @ mug.rim_grasp(phi) @ _rot_y(tilt) @ flip
                e = mug_pick_error(mug, X_WO, X)
                assert e.position < 1e-9 and e.angle < 1e-6 and e.ok
                modes.add(e.mode)
        shifted = X_WO @ mug.rim_grasp(phi)
        shifted[:3, 3] += 0.02 * X_WO[:3, 2]  # 2 cm up the mug
        assert mug_pick_error(mug, X_WO, shifted).position == pytest.approx(0.02, abs=1e-9)
    assert modes == set(range(8))
    # A grasp on the handle side is outside the family.
    on_handle = X_WO @ mug.rim_grasp(0.0)
    assert not mug_pick_error(mug, X_WO, on_handle).ok
    # Rolled 10 degrees about the approach axis: the angle error says so.
    rolled = X_WO @ mug.rim_grasp(np.pi)
    c, s = np.cos(np.radians(10)), np.sin(np.radians(10))
    rolled[:3, :3] = rolled[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    assert np.degrees(mug_pick_error(mug, X_WO, rolled).angle) == pytest.approx(10.0, abs=1e-6)


def test_bottle_cap_grasps_at_any_yaw() -> None:
    rng = np.random.default_rng(1)
    bottle = Bottle.sample(2)
    X_WO = _pose(rng)
    for yaw in np.linspace(0, 2 * np.pi, 7):
        e = bottle_pick_error(bottle, X_WO, X_WO @ bottle.cap_grasp(yaw))
        assert e.ok and e.position < 1e-9
    tilted = X_WO @ bottle.cap_grasp(0.3) @ _rot_y(np.radians(8))
    assert np.degrees(bottle_pick_error(bottle, X_WO, tilted).angle) == pytest.approx(8.0, abs=1e-6)


def test_place_errors() -> None:
    rng = np.random.default_rng(2)
    mug, hanger = Mug.sample(4), Hanger.sample(4)
    X_WH, X_GO = _pose(rng), np.linalg.inv(mug.rim_grasp(2.0))
    X_target = X_WH @ hanger.X_O_mug_hang(mug) @ np.linalg.inv(X_GO)
    assert mug_place_error(mug, hanger, X_WH, X_GO, X_target).ok
    X_WP = X_WH @ hanger.X_OP
    off = X_target.copy()
    off[:3, 3] += 0.015 * X_WP[:3, 0]  # across the peg
    assert mug_place_error(mug, hanger, X_WH, X_GO, off).position == pytest.approx(0.015)
    # the four threaded releases: each is its own mode, all keep the hole on the peg
    releases = mug_hang_releases(mug, hanger, X_WH)
    hole = [(X @ mug.X_OH)[:3, 3] for X in releases]
    axis = [(X @ mug.X_OH)[:3, 2] for X in releases]
    for mode, X_WO in enumerate(releases):
        e = mug_place_error(mug, hanger, X_WH, X_GO, X_WO @ np.linalg.inv(X_GO))
        assert e.ok and e.mode == mode and e.position < 1e-9
        assert np.linalg.norm(hole[mode] - hole[0]) < 1e-9
        assert abs(abs(axis[mode] @ axis[0]) - 1.0) < 1e-9
    # slid along the peg towards its tip, or swung about it, a release still hangs: no error;
    # towards the post, or swung past the limit, the error is what is left
    lo, hi = mug_hang_slides(mug, hanger)
    assert hi - lo == pytest.approx(MUG_HANG_SLIDE + MUG_HANG_BACK)
    for mode in range(4):
        for slide, swing in ((MUG_HANG_SLIDE, 0.0), (-MUG_HANG_BACK, MUG_HANG_SWING), (0.01, -MUG_HANG_SWING)):
            X_WO = mug_hang_release(mug, hanger, X_WH, mode, slide, swing)
            e = mug_place_error(mug, hanger, X_WH, X_GO, X_WO @ np.linalg.inv(X_GO))
            assert e.mode == mode and e.position < 1e-9 and e.angle < 1e-7, (mode, slide, swing, e)
            exact = mug_place_error(mug, hanger, X_WH, X_GO, X_WO @ np.linalg.inv(X_GO), **EXACT_RELEASES)
            assert exact.position > 0.004 or exact.angle > MUG_HANG_SWING - 1e-6
    toward_post = X_target.copy()
    toward_post[:3, 3] -= 0.015 * X_WP[:3, 2]
    assert mug_place_error(mug, hanger, X_WH, X_GO, toward_post).position == pytest.approx(0.015 - MUG_HANG_BACK)
    past_tip = mug_hang_release(mug, hanger, X_WH, 0, MUG_HANG_SLIDE + 0.02) @ np.linalg.inv(X_GO)
    assert mug_place_error(mug, hanger, X_WH, X_GO, past_tip).position == pytest.approx(0.02)
    # a release a quarter turn about the hole axis (the peg's) is past the swing limit
    quarter = releases[0] @ mug.X_OH @ _rot_z4(np.pi / 2) @ np.linalg.inv(mug.X_OH)
    e = mug_place_error(mug, hanger, X_WH, X_GO, quarter @ np.linalg.inv(X_GO))
    assert not e.ok and np.degrees(e.angle) == pytest.approx(90.0 - np.degrees(MUG_HANG_SWING), abs=1e-6)
    e = mug_place_error(mug, hanger, X_WH, X_GO, quarter @ np.linalg.inv(X_GO), **EXACT_RELEASES)
    assert np.degrees(e.angle) == pytest.approx(90.0, abs=1e-6)

    bottle, tray = Bottle.sample(5), Tray.sample(5)
    X_WT = _pose(rng)
    X_GO = np.linalg.inv(bottle.cap_grasp(0.7))
    X_SO = np.eye(4)
    X_SO[:3, 3] = (0.01, -0.01, 0.004)
    X_WG = X_WT @ tray.X_OS @ X_SO @ np.linalg.inv(X_GO)
    assert bottle_place_error(bottle, tray, X_WT, X_GO, X_WG).ok
    X_SO[:3, 3] = (tray.length, 0.0, 0.004)  # far outside the rim
    X_WG = X_WT @ tray.X_OS @ X_SO @ np.linalg.inv(X_GO)
    assert bottle_place_error(bottle, tray, X_WT, X_GO, X_WG).position > 0.05


def test_every_threaded_release_hangs_in_drake() -> None:
    """Released from each of the four threaded poses (no gripper), exact or at opposite corners of
    the slides along and swings about the peg that count as valid, the mug ends on the peg 3 s later
    (the evaluation's wait)."""
    from _worlds import table_world
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from manip_system.eval.success import mug_hangs

    mug, hanger = Mug.sample(2, "seen"), Hanger.sample(2, "seen")
    X_WH = np.eye(4)
    X_WH[0, 3] = 0.3
    lo, hi = mug_hang_slides(mug, hanger)
    s0 = hanger.hang_distance(mug)
    corners = ((0.0, 0.0), (hi - s0, MUG_HANG_SWING), (lo - s0, -MUG_HANG_SWING))
    for mode in range(4):
        for slide, swing in corners:
            X_WO = mug_hang_release(mug, hanger, X_WH, mode, slide, swing)
            e = mug_place_error(mug, hanger, X_WH, np.eye(4), X_WO)
            assert e.mode == mode and e.position < 1e-9 and e.angle < 1e-7
            builder = DiagramBuilder()
            plant, _ = table_world(builder)
            mug_model = mug.add_to_plant(plant, "mug")
            hanger.add_to_plant(plant, "hanger")
            plant.Finalize()
            simulator = Simulator(builder.Build())
            context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
            plant.SetFreeBodyPose(context, plant.GetBodyByName("hanger"), RigidTransform(X_WH))
            plant.SetFreeBodyPose(context, plant.GetBodyByName("mug"), RigidTransform(X_WO))
            simulator.AdvanceTo(3.0)
            query = plant.get_geometry_query_input_port().Eval(context)
            check = mug_hangs(plant, context, query, mug_model, "hanger")
            assert check.ok, (mode, slide, swing, check.reason)
            assert plant.EvalBodyPoseInWorld(context, plant.GetBodyByName("mug")).translation()[2] > 0.1

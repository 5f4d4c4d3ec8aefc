"""Valid-target errors: zero on every valid mode, the true distance off it."""

from __future__ import annotations

import numpy as np
import pytest

from manip_system.eval.targets import (
    bottle_pick_error,
    bottle_place_error,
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
    off = X_target.copy()
    off[:3, 3] += (0.0, 0.015, 0.0)
    assert mug_place_error(mug, hanger, X_WH, X_GO, off).position == pytest.approx(0.015)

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

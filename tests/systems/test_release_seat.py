"""Seating a release on the support under the held object (synthetic clouds, no physics), and the
supervisor seating its place candidates."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from manip_system.core.rotations import rotation_about
from manip_system.core.types import PoseProposals
from manip_system.systems import SupervisorConfig, candidate_pool
from manip_system.systems.full_stack import default_supervisor_config
from manip_system.systems.release_seat import (
    beyond_fingers,
    held_axis,
    seat,
    support_under,
    turned_over,
)
from manip_system.systems.supervisor import Supervisor

RNG = np.random.default_rng(0)
RADIUS, LENGTH = 0.03, 0.15  # a bottle held at its top, its base 15 cm beyond the pads along +z_G


def _bottle_G() -> np.ndarray:
    """A cylinder along +z_G from 3 cm to ``LENGTH``, its side and its base disc, sampled as a
    voxelized cloud is: about 5 mm apart."""
    phi, z = np.meshgrid(np.linspace(0, 2 * np.pi, 36, endpoint=False), np.arange(0.03, LENGTH + 1e-9, 0.005))
    side = np.stack([RADIUS * np.cos(phi), RADIUS * np.sin(phi), z], axis=-1).reshape(-1, 3)
    g = np.arange(-RADIUS, RADIUS + 1e-9, 0.005)
    x, y = np.meshgrid(g, g)
    disc = np.hypot(x, y) < RADIUS
    base = np.stack([x[disc], y[disc], np.full(disc.sum(), LENGTH)], axis=1)
    return np.concatenate([side, base]) + RNG.normal(0.0, 0.0005, (len(side) + len(base), 3))


def _plane(normal: np.ndarray, point: np.ndarray, half: float = 0.12, n: int = 3000) -> np.ndarray:
    """Points on a square patch of the plane through ``point`` with unit ``normal``."""
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    s = RNG.uniform(-half, half, (n, 2))
    return point + s[:, :1] * u + s[:, 1:] * v


def _release(tilt_deg: float, base_height: float, slope_deg: float):
    """A release over a plate through the origin sloping by ``slope_deg`` about x: the gripper's z_G
    down, tilted by ``tilt_deg`` about y from the plate's normal, the base ``base_height`` above
    the plate (along its normal). Returns (X_WG, plate normal, plate points)."""
    n = rotation_about(np.array([1.0, 0.0, 0.0]), np.radians(slope_deg)) @ np.array([0.0, 0.0, 1.0])
    R = rotation_about(np.array([0.0, 1.0, 0.0]), np.radians(tilt_deg)) @ np.diag([1.0, -1.0, -1.0])
    R = rotation_about(np.array([1.0, 0.0, 0.0]), np.radians(slope_deg)) @ R
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = base_height * n - R @ np.array([0.0, 0.0, LENGTH])  # the base's centre at base_height
    return X, n, _plane(n, np.zeros(3))


def test_held_axis_and_the_points_beyond_the_fingers() -> None:
    fingers = RNG.uniform((-0.05, -0.01, -0.1), (0.05, 0.01, 0.02), (300, 3))
    bottle = _bottle_G()
    held = beyond_fingers(np.concatenate([fingers, bottle]))
    assert len(held) == np.sum(bottle[:, 2] > 0.03) and np.all(held[:, 2] > 0.03)
    base, axis, radius = held_axis(held)
    assert np.allclose(base, (0.0, 0.0, LENGTH), atol=3e-3), base
    assert np.degrees(np.arccos(axis @ (0.0, 0.0, -1.0))) < 1.0, axis
    assert radius == pytest.approx(RADIUS, abs=3e-3)


@pytest.mark.parametrize("tilt_deg, height, slope_deg", [(20.0, -0.03, 0.0), (-12.0, -0.04, 15.0), (5.0, 0.02, -10.0)])
def test_seat_turns_the_base_flat_onto_the_plate(tilt_deg, height, slope_deg) -> None:
    X, n, plate = _release(tilt_deg, height, slope_deg)
    out = seat(X, held_axis(_bottle_G()), plate, clearance=0.005)
    assert out is not None
    assert np.degrees(out.tilt) == pytest.approx(abs(tilt_deg), abs=1.0)
    assert out.lift == pytest.approx(0.005 - height, abs=2.5e-3)
    # the bottle's axis (-z_G) now along the plate's normal, its base 5 mm above the plate
    assert np.degrees(np.arccos(np.clip(-out.X_WG[:3, 2] @ n, -1, 1))) < 1.0
    base_W = out.X_WG[:3, :3] @ (0.0, 0.0, LENGTH) + out.X_WG[:3, 3]
    assert float(base_W @ n) == pytest.approx(0.005, abs=2.5e-3)
    # turned about the base: it stays over the same spot of the plate
    old_base = X[:3, :3] @ (0.0, 0.0, LENGTH) + X[:3, 3]
    assert np.linalg.norm((base_W - old_base) - ((base_W - old_base) @ n) * n) < 2e-3


def test_no_seat_on_a_wall_nor_over_nothing_nor_when_laid_down() -> None:
    X, _, _ = _release(0.0, 0.0, 0.0)
    bottle = held_axis(_bottle_G())
    assert seat(X, bottle, np.zeros((0, 3))) is None
    # a vertical wall through the base: nothing stands on it
    wall = _plane(np.array([1.0, 0.0, 0.0]), np.zeros(3))
    assert seat(X, bottle, wall) is None
    # laid down: the bottle's axis 80 degrees from the plate's normal
    X80, _, plate = _release(80.0, 0.0, 0.0)
    assert seat(X80, bottle, plate) is None
    # a plane 3 cm to the side of the axis at the base's height is not under it
    assert support_under(np.zeros(3), np.array([0.0, 0.0, 1.0]), RADIUS,
                         _plane(np.array([0.0, 0.0, 1.0]), np.zeros(3), half=0.02) + (0.06, 0.0, 0.0)) is None


def test_the_supervisor_seats_its_candidates_and_turns_their_hints() -> None:
    assert default_supervisor_config("bottle_on_tray").place_seat
    assert not default_supervisor_config("mug_on_hanger").place_seat
    with pytest.raises(ValueError, match="place_seat_clearance"):
        SupervisorConfig(place_seat_clearance=-0.001)
    X, n, plate = _release(20.0, -0.03, 0.0)
    far = X.copy()
    far[:3, 3] += (1.0, 0.0, 0.0)  # over no support: left as proposed
    hint = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    props = PoseProposals(np.stack([X, far]), np.array([1.0, 0.5]), "place", {"approach_hint_W": hint})
    sup = Supervisor.__new__(Supervisor)  # only the config and the floor are read
    sup.config, sup.floor_z = SupervisorConfig(place_seat=True), -0.5
    grasp = np.concatenate([RNG.uniform((-0.05, -0.01, -0.1), (0.05, 0.01, 0.02), (300, 3)), _bottle_G()])
    out = sup._seated(props, grasp, plate)
    seats = out.info["seat"]
    assert seats[1] is None and np.array_equal(out.X_WG[1], far)
    assert seats[0][0] == pytest.approx(35.0, abs=2.5) and seats[0][1] == pytest.approx(20.0, abs=1.0)
    assert seats[0][2] is False
    R = out.X_WG[0, :3, :3] @ X[:3, :3].T
    assert np.allclose(out.info["approach_hint_W"][0], R @ hint[0], atol=1e-9)
    assert np.array_equal(out.info["approach_hint_W"][1], hint[1])
    # the per-candidate entries follow the candidates kept by the floor filter
    assert sup._above_floor(out, grasp)[0].info["seat"] == seats
    # exact approaches (a scripted proposer's) are kept as they are
    exact = PoseProposals(np.stack([X]), np.array([1.0]), "place", {"approach_W": hint[:1]})
    assert sup._seated(exact, grasp, plate) is exact


def test_a_release_mirrored_under_the_plate_is_turned_over_onto_it() -> None:
    X, n, plate = _release(0.0, 0.0, 10.0)
    # the mirror image through the plate: the bottle hangs under it, its base against the plate
    R = rotation_about(np.array([1.0, 0.0, 0.0]), np.radians(10.0))
    F = np.diag([1.0, 1.0, -1.0])  # reflection through the plate, in the plate's frame
    S = R @ F @ R.T
    mirror = X.copy()
    mirror[:3, :3] = S @ X[:3, :3] @ np.diag([1.0, -1.0, 1.0])  # a proper rotation again (y_G reversed)
    mirror[:3, 3] = S @ X[:3, 3]
    base = mirror[:3, :3] @ (0.0, 0.0, LENGTH) + mirror[:3, 3]
    assert float(base @ n) == pytest.approx(0.0, abs=1e-9) and float(mirror[:3, 3] @ n) < -0.1
    up = turned_over(mirror, held_axis(_bottle_G()))
    assert np.degrees(np.arccos(np.clip(-up[:3, 2] @ n, -1, 1))) < 1.5  # the bottle's axis along the normal
    assert float(up[:3, 3] @ n) > 0.1  # the gripper above the plate
    sup = Supervisor.__new__(Supervisor)
    sup.config, sup.floor_z = SupervisorConfig(place_seat=True), -0.05
    grasp = _bottle_G()
    props = PoseProposals(np.stack([mirror]), np.array([1.0]), "place", {})
    out = sup._seated(props, grasp, plate)
    assert out.info["seat"][0][2] is True
    assert sup._above_floor(out, grasp)[1] == 0  # no longer below the floor
    base = out.X_WG[0, :3, :3] @ (0.0, 0.0, LENGTH) + out.X_WG[0, :3, 3]
    assert float(base @ n) == pytest.approx(0.005, abs=2.5e-3)
    # a floor over everything: none kept, all counted as below it
    sup.floor_z = 1.0
    kept, below = sup._above_floor(out, grasp)
    assert len(kept) == 0 and below == 1
    # without a floor nothing is turned over: it stays under the plate, unseated
    sup.floor_z = None
    assert sup._seated(props, grasp, plate).info["seat"] == [None]
    # the supervisor's whole place step: seated (turned over), then kept above the floor
    kept, below = candidate_pool.place_candidates(props, grasp, plate, SupervisorConfig(place_seat=True), -0.05)
    assert below == 0 and kept.info["seat"][0][2] is True
    np.testing.assert_allclose(kept.X_WG[0], out.X_WG[0], atol=1e-12)
    # unseated (the mug's settings) the mirrored release reaches under the floor and is skipped
    kept, below = candidate_pool.place_candidates(props, grasp, plate, default_supervisor_config("mug_on_hanger"),
                                                -0.05)
    assert len(kept) == 0 and below == 1


def test_seated_releases_are_kept_and_searched_before_unseated_ones() -> None:
    """The best-ranked release lies over no support (planned as proposed), the second seats: the
    seated one is searched first, unless ``place_seated_first`` is off; with more unseated ones than
    ``num_candidates``, the seated one is still kept."""
    X, n, plate = _release(20.0, -0.03, 0.0)
    far = X.copy()
    far[:3, 3] += (1.0, 0.0, 0.0)
    grasp = _bottle_G()
    props = PoseProposals(np.stack([far, far, X]), np.array([1.0, 0.8, 0.5]), "place", {})
    cfg = SupervisorConfig(place_seat=True, num_candidates=2)
    kept, below = candidate_pool.place_candidates(props, grasp, plate, cfg, -0.5)
    assert below == 0 and kept.info["seated"] == [False, True]
    assert candidate_pool.search_order(kept) == [1, 0]
    assert kept.info["seat"][0] is None and kept.info["seat"][1][1] == pytest.approx(20.0, abs=1.0)
    off = dataclasses.replace(cfg, place_seated_first=False)
    kept, _ = candidate_pool.place_candidates(props, grasp, plate, off, -0.5)
    assert "seated" not in kept.info and kept.info["seat"] == [None, None]  # the two far ones, in rank order
    assert candidate_pool.search_order(kept) == [0, 1]

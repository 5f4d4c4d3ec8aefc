"""The floor test shared by the model's ranking and the supervisor's candidate pool."""

from __future__ import annotations

import numpy as np
import pytest

from manip_system.core.floor import FLOOR_MARGIN, Floor, as_floor, check_floor, floor_clear


def _at(z: float, flip: bool = False) -> np.ndarray:
    X = np.eye(4)
    if flip:
        X[:3, :3] = np.diag([1.0, -1.0, -1.0])
    X[2, 3] = z
    return X


def test_floor_clear_by_the_lowest_point_and_the_margin() -> None:
    grasp = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.10], [0.02, 0.0, 0.05]])  # 10 cm along z_G
    X = np.stack([_at(0.05), _at(-0.005), _at(-0.015), _at(0.05, flip=True), _at(0.105, flip=True)])
    # lowest points: 0.05, -0.005, -0.015, then z_G flipped down: 0.05 - 0.10, 0.105 - 0.10
    assert floor_clear(X, grasp, 0.0).tolist() == [True, True, False, False, True]
    assert floor_clear(X, grasp, 0.0, margin=0.0).tolist() == [True, False, False, False, True]
    assert floor_clear(X, grasp, 0.06).tolist() == [True, False, False, False, False]  # 0.05 is just clear
    assert floor_clear(X, grasp, None).all() and floor_clear(X, np.zeros((0, 3)), 0.0).all()
    assert FLOOR_MARGIN == pytest.approx(0.01)


def test_check_floor() -> None:
    assert check_floor(None) is None and check_floor(0) == 0.0 and isinstance(check_floor(np.float32(0.5)), float)
    plane = Floor.horizontal(0.1)
    assert check_floor(plane) is plane and as_floor(plane) is plane and as_floor(None) is None
    for bad in (float("nan"), float("inf"), True, "0"):
        with pytest.raises(ValueError, match="floor_z must be a finite height"):
            check_floor(bad)


def test_floor_planes_are_checked() -> None:
    with pytest.raises(ValueError, match="unit vector"):
        Floor(np.array([0.0, 0.0, 2.0]), 0.0)
    for normal, offset, margin in (([0.0, 1.0], 0.0, 0.01), ([0.0, 0.0, 1.0], np.nan, 0.01),
                                   ([0.0, 0.0, 1.0], 0.0, -0.01)):
        with pytest.raises(ValueError, match="Floor needs"):
            Floor(np.array(normal), offset, margin)
    f = Floor(np.array([0.0, 0.6, 0.8]), 0.2)
    np.testing.assert_allclose(f.height(np.array([[0.0, 0.0, 0.25], [1.0, 0.5, 0.0]])), [0.0, 0.1])


def test_a_floor_plane_judges_poses_as_a_height_does_and_moves_with_them() -> None:
    rng = np.random.default_rng(3)
    grasp = rng.normal(scale=0.05, size=(40, 3))
    X = np.tile(np.eye(4), (60, 1, 1))
    for k in range(60):
        X[k, :3, :3] = _rotation(rng)
        X[k, :3, 3] = rng.normal(scale=0.06, size=3)
    level = floor_clear(X, grasp, 0.0, margin=0.02)
    assert 0 < level.sum() < 60  # some poses through it, some clear
    assert floor_clear(X, grasp, Floor.horizontal(0.0, margin=0.02)).tolist() == level.tolist()
    D = np.eye(4)
    D[:3, :3], D[:3, 3] = _rotation(rng), [0.3, -0.2, 0.5]
    moved = Floor(D[:3, :3] @ [0.0, 0.0, 1.0], float(D[:3, 2] @ D[:3, 3]), margin=0.02)  # the plane z = 0, moved
    assert floor_clear(D @ X, grasp, moved).tolist() == level.tolist()


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q

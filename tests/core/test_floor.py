"""The floor test shared by the model's ranking and the supervisor's candidate pool."""

from __future__ import annotations

import numpy as np
import pytest

from manip_system.core.floor import FLOOR_MARGIN, check_floor, floor_clear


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
    for bad in (float("nan"), float("inf"), True, "0"):
        with pytest.raises(ValueError, match="floor_z must be a finite height"):
            check_floor(bad)

"""Centering a grasp along its pads: the shift finds the middle of what lies between the fingers."""

from __future__ import annotations

import numpy as np
import pytest

from manip_system.planning.centering import PadRegion, center_along_pads


def _cap(centre_W: np.ndarray, radius: float = 0.015, height: float = 0.02, seen_from: float = 1.0) -> np.ndarray:
    """Points on a vertical cylinder's side (a bottle cap); ``seen_from`` < 1 keeps only that fraction
    of the circumference (one side, as one camera sees it) plus a sparse other side."""
    rng = np.random.default_rng(0)
    phi = rng.uniform(0, 2 * np.pi, 3000)
    keep = (np.cos(phi) > 1 - 2 * seen_from) | (rng.uniform(size=phi.size) < 0.1)
    phi = phi[keep]
    z = rng.uniform(-height / 2, height / 2, phi.size)
    return centre_W + np.stack([radius * np.cos(phi), radius * np.sin(phi), z], axis=1)


def _top_down(p: np.ndarray) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = np.diag([1.0, -1.0, -1.0])  # z_G down, closing along x_W, y_G = -y_W
    X[:3, 3] = p
    return X


@pytest.mark.parametrize("seen_from", [1.0, 0.6])
def test_a_grasp_off_the_cap_sideways_is_moved_onto_it(seen_from):
    cap = _cap(np.array([0.5, 0.1, 0.2]), seen_from=seen_from)
    region = PadRegion(half_x=0.039)
    X, shift = center_along_pads(_top_down((0.5, 0.1 + 0.014, 0.2)), cap, region)
    assert abs(X[1, 3] - 0.1) < 0.0025 and shift == pytest.approx(0.014, abs=0.0025)  # y_G = -y_W
    np.testing.assert_allclose(X[[0, 2], 3], (0.5, 0.2), atol=1e-12)  # only along y_G
    np.testing.assert_allclose(X[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    # already centered: (almost) no shift; the shift is bounded by max_shift
    assert abs(center_along_pads(_top_down((0.5, 0.1, 0.2)), cap, region)[1]) < 0.0025
    X, shift = center_along_pads(_top_down((0.5, 0.1 + 0.014, 0.2)), cap, region, max_shift=0.005)
    assert shift == pytest.approx(0.005) and X[1, 3] == pytest.approx(0.109)


def test_nothing_between_the_pads_leaves_the_grasp_alone():
    region = PadRegion(half_x=0.039)
    X0 = _top_down((0.5, 0.1, 0.2))
    far = _cap(np.array([0.5, 0.1, 0.5]))  # 30 cm above the pads
    X, shift = center_along_pads(X0, far, region)
    assert shift == 0.0 and np.array_equal(X, X0)
    X, shift = center_along_pads(X0, np.zeros((0, 3)), region)
    assert shift == 0.0 and np.array_equal(X, X0)
    with pytest.raises(ValueError, match="half_x"):
        PadRegion(half_x=0.0)

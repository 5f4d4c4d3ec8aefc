"""Centering a grasp along its pads: the shift finds the middle of what lies between the fingers."""

from __future__ import annotations

import numpy as np
import pytest

from manip_system.planning.centering import PadRegion, back_off_tips, center_along_pads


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


#: The pads' reach of the bottle's 9 cm opening as the planner measures it (``Planner.pad_region``).
_PADS = PadRegion(half_x=0.0427, z_range=(-0.0249, 0.0151))


def _revolved(radius_at, depth: float, top_W: np.ndarray, voxel: float = 0.005) -> np.ndarray:
    """Voxel-downsampled points on a vertical surface of revolution ``radius_at(d)`` for depths d in
    [0, depth] below its top at ``top_W`` (plus the top disk), as the scene cloud holds them."""
    rng = np.random.default_rng(1)
    d = rng.uniform(0.0, depth, 40000)
    phi = rng.uniform(0, 2 * np.pi, d.size)
    r = radius_at(d)
    side = np.stack([r * np.cos(phi), r * np.sin(phi), -d], axis=1)
    rho = radius_at(np.zeros(1))[0] * np.sqrt(rng.uniform(size=2000))
    a = rng.uniform(0, 2 * np.pi, rho.size)
    top = np.stack([rho * np.cos(a), rho * np.sin(a), np.zeros_like(rho)], axis=1)
    xyz = np.vstack([side, top]) + top_W
    keys, inverse = np.unique(np.floor(xyz / voxel).astype(np.int64), axis=0, return_inverse=True)
    sums = np.zeros((len(keys), 3))
    np.add.at(sums, inverse.ravel(), xyz)
    return sums / np.bincount(inverse.ravel())[:, None]


def _bottle_top(d: np.ndarray) -> np.ndarray:
    """A bottle's radius d below its top: a 14 mm cap (r 16 mm), a 12 mm neck (r 14 mm), then an
    ellipsoidal shoulder (semi-axes 37 and 20 mm) down to the body."""
    u = np.clip(1.0 - (d - 0.026) / 0.02, 0.0, 1.0)
    shoulder = 0.037 * np.sqrt(1.0 - u**2)
    return np.where(d < 0.014, 0.016, np.where(d < 0.026, 0.014, np.maximum(0.014, shoulder)))


def test_a_grasp_whose_tips_reach_the_bottles_shoulder_is_backed_off_onto_the_cap():
    top = np.array([0.5, 0.1, 0.18])
    cloud = _revolved(_bottle_top, 0.08, top)
    X0 = _top_down(top - (0, 0, 0.026))  # G 26 mm down: the pads span 2-41 mm, the tips on the shoulder
    X, back = back_off_tips(X0, cloud, _PADS)
    tip_depth = 0.026 - back + _PADS.z_range[1]
    assert 0.008 < back < 0.02
    assert tip_depth < 0.026 + 0.004  # the tips no further than the shoulder's first few millimetres
    assert 0.026 - back + _PADS.z_range[1] - 0.02 < 0.014 - 0.005  # the pads still on 5 mm of the cap
    np.testing.assert_allclose(X[:3, 3], X0[:3, 3] + (0, 0, back), atol=1e-12)  # straight up, -z_G
    np.testing.assert_allclose(X[:3, :3], X0[:3, :3], atol=1e-12)
    # at the cap's middle the tips are on the neck: left where it is
    X, back = back_off_tips(_top_down(top - (0, 0, 0.007)), cloud, _PADS)
    assert back == 0.0 and np.allclose(X[:3, 3], top - (0, 0, 0.007))


def test_straight_sides_an_object_widening_all_along_or_nothing_leave_the_grasp_alone():
    top = np.array([0.5, 0.1, 0.18])
    X0 = _top_down(top - (0, 0, 0.026))
    cylinder = _revolved(lambda d: np.full_like(d, 0.02), 0.08, top)
    cone = _revolved(lambda d: 0.005 + 0.6 * d, 0.08, top)  # 5 mm wider over the 8 mm tip band
    for cloud in (cylinder, cone, np.zeros((0, 3)), cylinder + (0, 0, 0.3)):
        X, back = back_off_tips(X0, cloud, _PADS)
        assert back == 0.0 and np.array_equal(X, X0)

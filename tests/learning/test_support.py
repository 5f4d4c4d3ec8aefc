"""The support plane found in the scene cloud alone (manip_system.learning.support)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from manip_system.learning.dataset import load_demo
from manip_system.learning.support import SUPPORT_MARGIN, support_plane

VOXEL = 0.005
CROP = 0.003  # the perception's crop above the table (PerceptionConfig.crop_min)
DATA = Path(__file__).parents[1] / "eval" / "data"


def _grid(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Points on the parallelogram from corner ``a`` spanned by ``b - a`` and ``c - a``, a voxel apart."""
    nu = max(2, int(np.linalg.norm(b - a) / VOXEL) + 1)
    nv = max(2, int(np.linalg.norm(c - a) / VOXEL) + 1)
    u, v = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv))
    return a + u.reshape(-1, 1) * (b - a) + v.reshape(-1, 1) * (c - a)


def _seen_box(x: float, y: float, sx: float, sy: float, z0: float, z1: float, bottom: bool = False) -> np.ndarray:
    """A box's faces as cameras above it see them: the top and the four sides from ``z0`` up to
    ``z1``; the bottom face only with ``bottom``."""
    lo, hi = np.array([x - sx / 2, y - sy / 2]), np.array([x + sx / 2, y + sy / 2])
    P = lambda px, py, pz: np.array([px, py, pz])  # noqa: E731
    faces = [_grid(P(lo[0], lo[1], z1), P(hi[0], lo[1], z1), P(lo[0], hi[1], z1))]
    for (ax, ay), (bx, by) in (((lo[0], lo[1]), (hi[0], lo[1])), ((hi[0], lo[1]), (hi[0], hi[1])),
                               ((hi[0], hi[1]), (lo[0], hi[1])), ((lo[0], hi[1]), (lo[0], lo[1]))):
        faces.append(_grid(P(ax, ay, z0), P(bx, by, z0), P(ax, ay, z1)))
    if bottom:
        faces.append(_grid(P(lo[0], lo[1], z0), P(hi[0], lo[1], z0), P(lo[0], hi[1], z0)))
    return np.concatenate(faces)


def _tabletop() -> np.ndarray:
    """Two boxes standing on the table (cut by the crop) and a plate raised on a column."""
    rng = np.random.default_rng(0)
    xyz = np.concatenate([
        _seen_box(0.45, -0.20, 0.08, 0.06, CROP, 0.09),
        _seen_box(0.70, 0.05, 0.05, 0.05, CROP, 0.05),
        _seen_box(0.50, 0.20, 0.20, 0.15, 0.045, 0.052),  # the plate (its underside unseen)
        _seen_box(0.50, 0.20, 0.17, 0.12, CROP, 0.045),  # the column under it
    ])
    return xyz + rng.normal(scale=5e-4, size=xyz.shape)


def _motion(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    X = np.eye(4)
    X[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    X[:3, 3] = rng.uniform(-0.5, 0.5, size=3)
    return X


def test_the_table_is_found_where_the_objects_on_it_are_cut() -> None:
    xyz = _tabletop()
    floor = support_plane(xyz)
    assert floor is not None
    assert np.degrees(np.arccos(floor.normal[2])) < 1.0, floor.normal
    assert floor.offset == pytest.approx(CROP, abs=0.002)
    assert floor.margin == SUPPORT_MARGIN
    assert float(floor.height(xyz).min()) == pytest.approx(0.0, abs=1e-12)  # the cloud rests on it


def test_the_found_plane_moves_with_the_scene() -> None:
    xyz = _tabletop()
    floor = support_plane(xyz)
    for seed in range(3):
        X = _motion(np.random.default_rng(seed))
        moved = support_plane(xyz @ X[:3, :3].T + X[:3, 3])
        assert moved is not None
        np.testing.assert_allclose(moved.normal, X[:3, :3] @ floor.normal, atol=1e-6)
        assert moved.offset == pytest.approx(floor.offset + float(moved.normal @ X[:3, 3]), abs=1e-6)


def test_no_plane_where_the_cloud_shows_no_cut() -> None:
    closed = _seen_box(0.5, 0.0, 0.2, 0.15, 0.05, 0.12, bottom=True)  # every face seen
    assert support_plane(closed) is None
    flat = _grid(np.zeros(3), np.array([0.3, 0.0, 0.0]), np.array([0.0, 0.3, 0.0]))
    assert support_plane(flat) is None  # a plane alone: no hull to cut
    assert support_plane(np.zeros((10, 3))) is None


@pytest.mark.parametrize("name", ["heldout_bottle_on_tray", "heldout_bottle_on_tray_all_combined",
                                  "heldout_mug_on_hanger"])
def test_the_table_is_found_in_stored_heldout_scene_clouds(name: str) -> None:
    demo = load_demo(DATA / f"{name}.npz")
    for stage in ("pick", "place"):
        xyz = demo.stage(stage).scene.xyz
        floor = support_plane(xyz)
        assert floor is not None, (name, stage)
        assert np.degrees(np.arccos(floor.normal[2])) < 5.0, (name, stage, floor.normal)
        # within 2 cm of the crop's plane (the table's top + 3 mm) over the whole cloud
        assert float(np.abs(floor.height(xyz) - (xyz[:, 2] - CROP)).max()) < 0.02, (name, stage)

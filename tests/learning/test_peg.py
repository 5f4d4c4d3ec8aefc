"""Threading a release on a peg: the peg's axis fitted, the release turned onto it and slid along it."""

from __future__ import annotations

import numpy as np
from _poses import line_angle as _angle
from scipy.spatial.transform import Rotation

from manip_system.learning.peg import Line, moved, root_clearance, thin_axis, threaded
from manip_system.learning.round_body import RoundBody


def _hanger(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scene points in W of a post (radius 1.4 cm, vertical at the origin) and a peg (radius 5 mm,
    10 cm long from the post's surface at 25 cm, tilted up by 0.2 rad), the sides the cameras see,
    with 0.3 mm noise; and the peg's root point and unit direction."""
    u = np.array([np.cos(0.2), 0.0, np.sin(0.2)])
    root = np.array([0.0, 0.0, 0.25]) + 0.014 * u
    phi, z = np.meshgrid(np.linspace(-1.6, 1.6, 30), np.arange(0.0, 0.3, 0.003))
    post = np.stack([0.014 * np.cos(phi.ravel()), 0.014 * np.sin(phi.ravel()), z.ravel()], 1)
    e1 = np.cross(u, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    t, s = np.meshgrid(np.arange(0.0, 0.1, 0.002), np.linspace(-2.0, 2.0, 12))
    peg = root + t.ravel()[:, None] * u + 0.005 * (np.cos(s.ravel())[:, None] * e1 + np.sin(s.ravel())[:, None] * e2)
    pts = np.concatenate([post, peg])
    return pts + rng.normal(0.0, 3e-4, pts.shape), root, u


def test_a_thin_peg_is_fitted_and_a_flat_patch_is_not() -> None:
    rng = np.random.default_rng(0)
    scene, root, u = _hanger(rng)
    peg_pts = scene[np.linalg.norm(np.cross(scene - root, u), axis=1) < 0.008]
    peg_pts = peg_pts[(peg_pts - root) @ u > 0.01]
    line = thin_axis(peg_pts)
    assert line is not None
    assert _angle(line.direction, u) < 0.5 and abs(line.radius - 0.005) < 0.0008
    assert np.linalg.norm(np.cross(line.point - root, u)) < 0.001
    plate = rng.uniform([-0.05, -0.05, 0.0], [0.05, 0.05, 0.001], (500, 3))
    assert thin_axis(plate) is None


def test_a_release_off_the_peg_and_too_near_its_root_is_threaded() -> None:
    """A mug's body (radius 4 cm, hanging 6 cm under the peg) released with the peg 6 degrees off
    where the demonstration had it and 1.5 cm nearer the post: threaded, the peg lies within half a
    degree of where it should and the body clears the root by the demonstrated amount within 2 mm."""
    rng = np.random.default_rng(1)
    scene, root, u = _hanger(rng)
    # G: the demonstration's peg along x_G through the origin, the body's centre 6 cm under it
    peg_G = Line(point=np.zeros(3), direction=np.array([1.0, 0.0, 0.0]), radius=0.005)
    body = RoundBody(axis=np.array([0.0, 1.0, 0.0]), centre=np.array([0.0, 0.0, -0.06]), radius=0.04, side=None)
    X_true = np.eye(4)
    X_true[:3, :3] = Rotation.align_vectors([u], [[1.0, 0.0, 0.0]])[0].as_matrix()
    X_true[:3, 3] = root + 0.055 * u
    centre = X_true[:3, :3] @ body.centre + X_true[:3, 3]
    clearance, way = root_clearance(scene, moved(peg_G, X_true), centre, body.radius)
    assert way == -1.0 and 0.005 < clearance < 0.03  # the root lies back towards the post

    wrong = np.eye(4)
    wrong[:3, :3] = Rotation.from_rotvec([0.0, 0.0, np.radians(6.0)]).as_matrix()
    X = X_true @ wrong
    X[:3, 3] -= 0.015 * u
    out = threaded(X, np.eye(4), peg_G, body, scene, clearance)
    assert _angle(X[:3, :3] @ peg_G.direction, u) > 5.5
    assert _angle(out[:3, :3] @ peg_G.direction, u) < 0.5
    now, _ = root_clearance(scene, moved(peg_G, out), out[:3, :3] @ body.centre + out[:3, 3], body.radius)
    assert abs(now - clearance) < 0.002, (now, clearance)
    # with no peg in view the release stays as it is
    assert np.array_equal(threaded(X, np.eye(4), peg_G, body, scene[scene[:, 2] < 0.1], clearance), X)

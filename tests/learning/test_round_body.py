"""Round bodies: the cylinder fit, the handle's direction, and registrations turned onto them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from _poses import line_angle as _angle
from _poses import move as _move
from _poses import pose as _pose
from scipy.spatial.transform import Rotation

from manip_system.learning.round_body import round_body, turned_onto


def _mug(rng: np.random.Generator, radius: float = 0.04, height: float = 0.09) -> np.ndarray:
    """A mug seen from one side, in its own frame (axis z, handle towards +x): two thirds of its
    wall, 3 mm apart, and a handle bar 1.5-3.5 cm outside it, with 0.3 mm noise."""
    phi, z = np.meshgrid(np.linspace(-2.2, 2.2, 90), np.arange(0.0, height, 0.003))
    wall = np.stack([radius * np.cos(phi.ravel()), radius * np.sin(phi.ravel()), z.ravel()], 1)
    t = np.linspace(0.2 * np.pi, 0.8 * np.pi, 40)
    bar = np.stack([radius + 0.025 * np.sin(t), 0 * t, height / 2 + 0.03 * np.cos(t)], 1)
    s = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    handle = (bar[:, None] + 0.003 * np.stack([np.cos(s), np.sin(s), 0 * s], 1)[None]).reshape(-1, 3)
    pts = np.concatenate([wall, handle])
    return pts + rng.normal(0.0, 3e-4, pts.shape)


def test_a_mug_s_axis_radius_and_handle_are_found_wherever_it_is() -> None:
    rng = np.random.default_rng(0)
    mug = _mug(rng)
    for _ in range(5):
        X = _pose(rng.normal(size=3), rng.uniform(-0.3, 0.3, 3))
        body = round_body(_move(X, mug))
        assert body is not None
        assert _angle(body.axis, X[:3, 2]) < 0.5
        assert abs(body.radius - 0.04) < 0.001
        assert np.linalg.norm(np.cross(body.centre - X[:3, 3], X[:3, 2])) < 0.001  # on the axis
        assert body.side is not None and float(body.side @ X[:3, 0]) > np.cos(np.radians(2.0))
    # a box is not round; a plain cylinder has no side feature
    box = rng.uniform([-0.05, -0.01, 0.0], [0.05, 0.01, 0.12], (800, 3))
    assert round_body(box) is None
    plain = round_body(mug[np.linalg.norm(mug[:, :2], axis=1) < 0.045])
    assert plain is not None and plain.side is None


def test_a_registration_off_about_the_axis_is_turned_back_onto_the_handle() -> None:
    """A demonstration's mug registered onto the same mug held elsewhere in G, 12 degrees off about
    its axis, 4 off it and 2 mm aside: turned onto the fitted bodies, its rotation is back within
    half a degree; the offset is the registration's (a few millimetres here), kept."""
    rng = np.random.default_rng(1)
    mug = _mug(rng)
    X_Gd = _pose([0.3, -0.2, 0.1], [0.01, 0.0, 0.06])  # the demonstration's mug in G_d
    X_G = _pose([-0.2, 0.5, 1.0], [0.0, 0.02, 0.07])  # the current one in G
    body_d, body_now = round_body(_move(X_Gd, mug)), round_body(_move(X_G, _mug(rng)))
    T_true = X_G @ np.linalg.inv(X_Gd)
    wrong = X_G @ _pose([0.0, 0.0, np.radians(12.0)], [0, 0, 0]) @ _pose([np.radians(4.0), 0, 0], [0.002, 0, 0])
    T = wrong @ np.linalg.inv(X_Gd)
    turned = turned_onto(T, body_d, body_now)
    err = Rotation.from_matrix(turned[:3, :3] @ T_true[:3, :3].T).magnitude()
    assert np.degrees(Rotation.from_matrix(T[:3, :3] @ T_true[:3, :3].T).magnitude()) > 12.0
    assert np.degrees(err) < 0.5
    assert np.allclose(turned[:3, :3] @ turned[:3, :3].T, np.eye(3), atol=1e-9)
    # the handle lands back where it is: a point of it 1 cm off before, within 5 mm after
    p = np.array([0.065, 0.0, 0.045])[None]
    assert np.linalg.norm(_move(T @ X_Gd, p) - _move(X_G, p)) > 0.01
    assert np.linalg.norm(_move(turned @ X_Gd, p) - _move(X_G, p)) < 0.005


def test_held_mugs_are_registered_with_their_handles_hole_on_the_one_held() -> None:
    """A mug held in a held-out all-combined scene (radius 4.8 cm, seen by the station's cameras
    after the pick; ``tests/learning/data/held_mug_all_combined.npz``, with its handle hole's true
    axis in G) and the shipped checkpoint's ten demonstrated ones (3.6-4.4 cm): registered alone
    the hole's axis is off by a median 7.5 and up to 88 degrees; turned onto the fitted bodies, by
    0.6 (the current fit's own error)."""
    from scipy.spatial import cKDTree

    from manip_system.learning.arrangements import held_points, register_held, register_local
    from manip_system.learning.pose_model import load_task_models

    data = np.load(Path(__file__).parent / "data" / "held_mug_all_combined.npz")
    arrangements = load_task_models("mug_on_hanger", stages=("place",))["place"].patches
    cfg = arrangements.config
    held_now = held_points(data["grasp_xyz_G"].astype(np.float64), cfg)
    body_now = round_body(held_now)
    assert body_now is not None and body_now.side is not None
    assert _angle(body_now.axis, data["axis_G"]) < 1.0 and abs(body_now.radius - float(data["radius"])) < 0.002
    # the hole's axis is the normal of the plane through the body's axis and the handle
    assert _angle(np.cross(body_now.axis, body_now.side), data["hole_axis_G"]) < 2.0

    tree = cKDTree(held_now)
    alone, turned = [], []
    for d in range(len(arrangements)):
        body_d = arrangements.bodies[d]
        assert body_d is not None and body_d.side is not None
        hd = arrangements.held_points(d)
        T, r = register_held(hd, held_now, cfg, arrangements.contact_weights[d], tree=tree)
        T = register_local(T, hd, arrangements.local_parts[d][0], held_now, tree, cfg)
        hole_d = np.cross(body_d.axis, body_d.side)
        alone.append(_angle(T[:3, :3] @ hole_d, data["hole_axis_G"]))
        turned.append(_angle(turned_onto(T, body_d, body_now)[:3, :3] @ hole_d, data["hole_axis_G"]))
    assert max(alone) > 30.0 and np.median(alone) > 5.0, alone
    assert max(turned) < 2.5, turned

"""The held mug's body and its handle's hole, from its points alone: whether a peg would run
through the body, the release that threads the hole on the peg, and how far up the peg to let go.

The place model has spurious modes: at the executed releases of the three learned mug default
episodes that missed the peg (at b19dfd2: seeds 510, 527 and 546), the peg's axis passed within 0.1
to 0.6 body radii of the mug's own axis, through the body rather than through the handle's hole
(the handle hangs at one radius plus half the hole's width from the axis, 1.3 radii and more),
while in 546 two lower-ranked candidates lay 0.8 cm from a valid release.

The body is a circle fitted to the held points projected along each of a cone of directions
around z_G (an algebraic least-squares fit, refitted on its inliers): the direction whose circle
holds the most points within ``tolerance`` is the body's axis. A rim grasp holds the mug nearly
upright in G: over 39 captured learned mug grasps the true axis lay 3-12 degrees from z_G, and the
fit found it within a median 4 degrees (3 of 39 beyond 15), the radius within 2 mm.

The hole lies between the body and the handle's points beyond it (:func:`fit_hole`): on 16
captured place observations of learned unseen-instance mug episodes (seeds 700-715) it was found a
median 3.1 mm from the true one (15 mm at worst), its axis a median 2.4 degrees off (18 at
worst). The place model's releases put the peg's true axis through the hole at 8 of those
episodes' 42 top-three releases that met a peg; moved so that the fitted hole lies on the peg's
axis as found in the clouds (:func:`threaded`), at all 42.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manip_system.core.rotations import rotated_about_point, rotation_about
from manip_system.systems.release_turns import Axis, line_near, refine_axis

#: The held mug's body is fitted to the grasp cloud this far beyond the finger pads along +z_G [m]
#: (nearer, the fingers' own points).
BODY_MARGIN = 0.02

#: A release is threaded on a peg only when the hole's axis lies within 45 degrees of it (the place
#: model's releases are a median 16-18 degrees off a valid one on unseen mugs).
THREAD_MIN_COS = float(np.cos(np.radians(45.0)))


@dataclass(frozen=True)
class Body:
    """A cylinder in G: ``point`` [3] on its axis [m], unit ``direction`` [3], ``radius`` [m],
    and the fraction ``inliers`` of the held points within the fit's tolerance of its surface."""

    point: np.ndarray
    direction: np.ndarray
    radius: float
    inliers: float


def _cone(n: int, half_angle: float) -> np.ndarray:
    """``[n + 1, 3]`` unit directions: +z, then ``n`` spread evenly over the cone about it."""
    i = np.arange(n) + 0.5
    z = 1.0 - (1.0 - np.cos(half_angle)) * i / n
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z**2)
    return np.concatenate([[[0.0, 0.0, 1.0]], np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)])


def _circles(p: np.ndarray, dirs: np.ndarray, w: np.ndarray | None = None):
    """Weighted algebraic circle fits of ``p [N, 3]`` projected normal to each of ``dirs [D, 3]``:
    ``(centre in the plane [D, 2], radius [D], |residual| [D, N], e1 [D, 3], e2 [D, 3])``."""
    helper = np.where(np.abs(dirs[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(dirs, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(dirs, e1)
    x, y = e1 @ p.T, e2 @ p.T  # [D, N]
    w = np.ones_like(x) if w is None else w
    A = np.stack([x, y, np.ones_like(x)], axis=-1) * w[..., None]
    b = (x**2 + y**2) * w
    sol = np.linalg.solve(np.einsum("dni,dnj->dij", A, A) + 1e-12 * np.eye(3), np.einsum("dni,dn->di", A, b)[..., None])
    cx, cy = sol[:, 0, 0] / 2, sol[:, 1, 0] / 2
    R = np.sqrt(np.maximum(sol[:, 2, 0] + cx**2 + cy**2, 0.0))
    res = np.abs(np.hypot(x - cx[:, None], y - cy[:, None]) - R[:, None])
    return np.stack([cx, cy], axis=1), R, res, e1, e2


def fit_body(
    held_xyz_G: np.ndarray,
    *,
    cone_deg: float = 20.0,
    num_directions: int = 300,
    tolerance: float = 0.003,
    radius_range: tuple[float, float] = (0.02, 0.08),
    min_points: int = 50,
    min_inliers: float = 0.3,
) -> Body | None:
    """The cylinder that most of the held object's points ``held_xyz_G [M, 3]`` (object only) lie
    on, its axis within ``cone_deg`` of z_G; None with fewer than ``min_points`` points, or when no
    circle of a radius in ``radius_range`` [m] holds ``min_inliers`` of them."""
    p = np.asarray(held_xyz_G, dtype=np.float64).reshape(-1, 3)
    if len(p) < min_points:
        return None
    centre = p.mean(axis=0)
    q = p - centre
    dirs = _cone(num_directions, np.radians(cone_deg))
    _, _, res, _, _ = _circles(q, dirs)
    for band in (3.0, 2.0, 1.5, 1.5):  # refits on the inliers: a handle's points pull the first fit out
        c, R, res, e1, e2 = _circles(q, dirs, (res < band * tolerance).astype(float))
    lo, hi = radius_range
    score = np.where((R > lo) & (R < hi), np.mean(res < tolerance, axis=1), -1.0)
    j = int(np.argmax(score))
    if score[j] < min_inliers:
        return None
    return Body(centre + c[j, 0] * e1[j] + c[j, 1] * e2[j], dirs[j], float(R[j]), float(score[j]))


def line_distance(p: np.ndarray, u: np.ndarray, q: np.ndarray, v: np.ndarray) -> float:
    """The shortest distance between the lines through ``p`` along ``u`` and through ``q`` along
    ``v`` (unit directions) [m]."""
    n = np.cross(u, v)
    w = np.asarray(q, dtype=np.float64) - p
    if np.linalg.norm(n) < 1e-9:  # parallel
        return float(np.linalg.norm(w - (w @ u) * u))
    return float(abs(w @ n) / np.linalg.norm(n))


def peg_through_body(body: Body, X_WG: np.ndarray, peg_point_W: np.ndarray, peg_direction_W: np.ndarray) -> float:
    """How far the peg's axis passes from the body's axis at the release ``X_WG``, in body radii
    (below 1 it runs through the body's wall or inside it)."""
    X = np.asarray(X_WG, dtype=np.float64)
    q, v = X[:3, :3] @ body.point + X[:3, 3], X[:3, :3] @ body.direction
    return line_distance(np.asarray(peg_point_W, float), np.asarray(peg_direction_W, float), q, v) / body.radius


@dataclass(frozen=True)
class Hole:
    """A handle's hole in G: its ``centre`` [3] [m], unit ``axis`` [3] (the way a peg passes through
    it, sign arbitrary), from ``num_points`` handle points beside the ``body`` it belongs to, whose
    surface points in the grasp cloud span ``body_span`` [m] along its axis from ``body.point``
    (None with fewer than 10 of them)."""

    centre: np.ndarray
    axis: np.ndarray
    num_points: int
    body: Body
    body_span: tuple[float, float] | None = None


def fit_hole(
    grasp_xyz_G: np.ndarray,
    body: Body,
    *,
    bar_radius: float = 0.005,
    above: float = -0.015,
    fingers: float = 0.035,
    gap: float = 0.006,
    reach: float = 0.07,
    min_points: int = 8,
) -> Hole | None:
    """The hole between the held mug's ``body`` and its handle, from the inspected grasp cloud
    ``grasp_xyz_G [N, 3]`` (gripper and mug, in G); None with fewer than ``min_points`` handle points.

    The handle's points are those ``gap`` to ``reach`` [m] outside the body's surface, below the rim
    (z_G above ``above``) and off the fingers (farther than ``fingers`` from z_G where z_G <
    0.02). Their mean direction out from the body's axis spans the handle's plane with it; the hole
    lies in that plane halfway between the body's surface and the bar's inner edge (the outermost
    handle points less the bar's diameter, ``bar_radius`` being the middle of the demonstrations'
    range), at the middle of the handle's height, its axis normal to the plane.
    """
    xyz = np.asarray(grasp_xyz_G, dtype=np.float64).reshape(-1, 3)
    u = body.direction
    d = xyz - body.point
    along = d @ u
    radial = d - along[:, None] * u
    r = np.linalg.norm(radial, axis=1)
    on_fingers = (np.linalg.norm(xyz[:, :2], axis=1) < fingers) & (xyz[:, 2] < 0.02)
    handle = (r > body.radius + gap) & (r < body.radius + reach) & (xyz[:, 2] > above) & ~on_fingers
    if np.count_nonzero(handle) < min_points:
        return None
    out = radial[handle].mean(axis=0)
    out -= (out @ u) * u
    if np.linalg.norm(out) < 1e-9:
        return None
    out /= np.linalg.norm(out)
    x, z = radial[handle] @ out, along[handle]
    near = x > 0.5 * x.max()  # the handle's own side of the body
    if np.count_nonzero(near) < min_points:
        return None
    x, z = x[near], z[near]
    lo, hi = np.percentile(z, [2.0, 98.0])
    centre = body.point + 0.5 * (lo + hi) * u + 0.5 * (body.radius + np.percentile(x, 98.0) - 2 * bar_radius) * out
    on = np.abs(r - body.radius) < 0.004
    span = tuple(float(v) for v in np.percentile(along[on], [1.0, 99.0])) if np.count_nonzero(on) >= 10 else None
    return Hole(centre, np.cross(u, out), int(np.count_nonzero(near)), body, span)


def threaded(X_WG: np.ndarray, hole: Hole, peg_point_W: np.ndarray, peg_direction_W: np.ndarray) -> np.ndarray:
    """``[4, 4]``: the release ``X_WG`` moved so that the ``hole`` lies on the peg's axis: turned
    about the hole's centre by the least rotation that lays the hole's axis along the peg, then
    shifted across the peg (not along it) onto its axis."""
    X = np.asarray(X_WG, dtype=np.float64)
    u = np.asarray(peg_direction_W, dtype=np.float64) / np.linalg.norm(peg_direction_W)
    p = np.asarray(peg_point_W, dtype=np.float64)
    c, n = X[:3, :3] @ hole.centre + X[:3, 3], X[:3, :3] @ hole.axis
    t = u if n @ u >= 0 else -u
    w = np.cross(n, t)
    out = X.copy()
    if np.linalg.norm(w) > 1e-9:
        out = rotated_about_point(X, rotation_about(w, float(np.arctan2(np.linalg.norm(w), n @ t))), c)
    out[:3, 3] += p + ((c - p) @ u) * u - c
    return out


def hang_slide(
    X_WG: np.ndarray,
    hole: Hole,
    peg_point_W: np.ndarray,
    peg_direction_W: np.ndarray,
    scene_xyz_W: np.ndarray,
    *,
    margin: float = 0.005,
    peg_radius: float = 0.012,
    step: float = 0.005,
    reach: float = 0.06,
    extra: float = 0.005,
    tip_margin: float = 0.01,
    num_swing: int = 7,
) -> float | None:
    """How far [m] to slide a release threaded on a peg (``X_WG``, the ``hole`` on the peg's axis)
    towards the peg's rising end so that the hole's body, hanging from it below the peg, clears the
    scene: 0 when it already does, None when no slide within ``reach`` does, when one would take the
    hole within ``tip_margin`` of the last peg point, or without the body's length
    (``hole.body_span``).

    A mug let go on a peg by its handle swings about the peg until its body lies under it; the body
    spans one radius either side of the hole along the peg, so swinging from a release too near
    the peg's root it strikes the post and is pushed off the peg (the demonstrator releases one
    radius, the post's and 1 cm from the post's axis). The body is the fitted cylinder over
    ``hole.body_span``, at ``num_swing`` turns about the peg's axis from the
    release to where its axis point lies under the hole; it clears the scene when at none of them
    a scene point farther than ``peg_radius`` from the peg's axis (not the peg's own) lies within
    ``margin`` of it; a clearing slide is lengthened by ``extra``."""
    X, body = np.asarray(X_WG, dtype=np.float64), hole.body
    u = np.asarray(peg_direction_W, dtype=np.float64) / np.linalg.norm(peg_direction_W)
    tip = u if u[2] >= 0 else -u
    p = np.asarray(peg_point_W, dtype=np.float64)
    scene = np.asarray(scene_xyz_W, dtype=np.float64).reshape(-1, 3)
    if hole.body_span is None or len(scene) == 0:
        return None
    lo, hi = hole.body_span
    c = X[:3, :3] @ hole.centre + X[:3, 3]
    v = X[:3, :3] @ body.point + X[:3, 3] - c
    v_perp = v - (v @ u) * u
    down = np.array([0.0, 0.0, -1.0]) - (-u[2]) * u
    if np.linalg.norm(down) < 1e-6 or np.linalg.norm(v_perp) < 1e-6:
        return None  # a vertical peg, or the body's point on it: no way to hang
    down /= np.linalg.norm(down)
    swing = float(np.arctan2(np.cross(v_perp, down) @ u, v_perp @ down))
    poses = []  # the body's axis point and direction as it swings from the release to hanging
    for angle in np.linspace(0.0, swing, num_swing):
        R = rotation_about(u, float(angle))
        poses.append((c + R @ v, R @ X[:3, :3] @ body.direction))
    rel = scene - p
    along = rel @ u
    off_peg = np.linalg.norm(rel - np.outer(along, u), axis=1) > peg_radius
    others = scene[off_peg]
    last = float(np.max((scene[~off_peg] - c) @ tip)) if np.any(~off_peg) else 0.0

    def hits(s: float) -> bool:
        for b, d in poses:
            q = others - (b + s * tip)
            t = q @ d
            r = np.linalg.norm(q - np.outer(t, d), axis=1)
            if np.any((r < body.radius + margin) & (t > lo - margin) & (t < hi + margin)):
                return True
        return False

    if not hits(0.0):
        return 0.0
    for s in np.arange(step, reach + 1e-9, step):
        if not hits(s):
            s = float(s + extra)
            return s if s <= last - tip_margin else None
    return None


def off_post(X_WG: np.ndarray, hole: Hole, peg: Axis, scene_xyz_W: np.ndarray) -> tuple[np.ndarray, float]:
    """``(X_WG`` slid up the ``peg`` until the held body, swinging down to hang from the ``hole``,
    clears the scene (:func:`hang_slide`), the slide [m]): unmoved, 0, when it already does or no
    slide does."""
    d = hang_slide(X_WG, hole, peg.point, peg.direction, scene_xyz_W) or 0.0
    if not d:
        return X_WG, 0.0
    out = np.array(X_WG, dtype=np.float64)
    out[:3, 3] += d * (peg.direction if peg.direction[2] >= 0 else -peg.direction)
    return out, d


@dataclass(frozen=True)
class Threading:
    """A release threaded on a peg (:func:`thread_on_peg`): the pose ``X_WG`` [4, 4], the ``peg``
    it was threaded on, how far the hole moved to reach it (``thread_m``) and the slide up the peg
    off its post (``post_m``) [m]."""

    X_WG: np.ndarray
    peg: Axis
    thread_m: float
    post_m: float


def thread_on_peg(X_WG: np.ndarray, hole: Hole, axis: Axis | None, scene_xyz_W: np.ndarray,
                  min_cos: float = THREAD_MIN_COS) -> Threading | None:
    """The release ``X_WG`` threaded on the peg its held object meets (``axis``, from
    :func:`.release_turns.peg_axis`; without one, the line the scene points near the hole's centre
    lie along) and slid off the post (:func:`off_post`); None when no peg is found or the hole's
    axis lies more than ``arccos(min_cos)`` from it."""
    X = np.asarray(X_WG, dtype=np.float64)
    peg = axis if axis is not None else line_near(X[:3, :3] @ hole.centre + X[:3, 3], scene_xyz_W)
    if peg is not None and peg is not axis:
        peg = refine_axis(peg, scene_xyz_W)
    if peg is None or abs(float(X[:3, :3] @ hole.axis @ peg.direction)) < min_cos:
        return None
    X_thr = threaded(X, hole, peg.point, peg.direction)
    thread_m = float(np.linalg.norm((X_thr[:3, :3] - X[:3, :3]) @ hole.centre + X_thr[:3, 3] - X[:3, 3]))
    X_off, post_m = off_post(X_thr, hole, peg, scene_xyz_W)
    return Threading(X_off, peg, thread_m, post_m)

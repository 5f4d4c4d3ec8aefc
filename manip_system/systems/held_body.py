"""The held mug's body as a cylinder, from its points alone, and whether a peg would run through it.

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
    c, R, res, e1, e2 = _circles(q, dirs, (res < 3 * tolerance).astype(float))  # refit on the inliers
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

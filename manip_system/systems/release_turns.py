"""Turning a release about the peg the held object hangs on, from the clouds alone (no ground truth).

A mug threaded on a peg by its handle may be let go at any turn about the peg's axis: it swings down
and hangs all the same. The place model proposes the turn its demonstrations showed, and the grasp
the pick took can leave that release out of the arm's reach: in 50 learned mug episodes (default
split) the first place candidate was rejected at the place pose itself in 17, 15 of them as
unreachable, and 7 of those 17 ended unplaced. Turned about the true peg axis by 15-45 degrees,
the first candidate became reachable (IK alone) in 5 of the 6 of those 7 that were tried.

The peg is found where the held object meets the scene at the release: the scene points within
``radius`` of the held object's points. When they lie along a line (their spread's largest
variance at least ``min_elongation`` times the next; 4.4 to 37 at those mug releases) their
centroid and principal direction give the axis, provided the held object's points surround it
(0.67 to 1 of the sectors around it at the top ten releases of four learned mug episodes). At the top three releases of 8 learned mug episodes, with 20 or more such points, the
centroid lay 2-5 mm from the true peg axis and the direction within 18 degrees of it (within 11
in all but one). Where the
object meets a flat support (a bottle on a tray floor) the points do not form a line: no axis, no
turns (none at the top ten releases of five learned all-combined bottle episodes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from manip_system.core.rotations import rotated_about_point, rotation_about


@dataclass(frozen=True)
class Axis:
    """A line in W: ``point`` [3] on it [m], unit ``direction`` [3], from ``num_points`` scene points."""

    point: np.ndarray
    direction: np.ndarray
    num_points: int


def peg_axis(
    X_WG: np.ndarray,
    held_xyz_G: np.ndarray,
    scene_xyz_W: np.ndarray,
    *,
    radius: float = 0.012,
    min_points: int = 15,
    min_elongation: float = 4.0,
    min_surround: float = 0.5,
) -> Axis | None:
    """The axis of the thin support the held object touches when G is at ``X_WG``, or None.

    Args:
        X_WG: ``[4, 4]`` release pose of G.
        held_xyz_G: ``[M, 3]`` points of the held object in G [m] (not the gripper's).
        scene_xyz_W: ``[N, 3]`` scene points in W [m] (without the held object).
        radius: scene points within this of a held point are the support's [m].
        min_points: fewer support points than this give no axis.
        min_elongation: the support points' largest variance must be at least this many times the
            second largest (a line, not a patch).
        min_surround: the held points beside the line (within 3 cm along it of the support's
            centroid and 4 cm from it) must fill at least this fraction of 12 sectors around it:
            the line runs through the held object (a handle on a peg), not along its side (a rim
            or an edge it leans on).
    """
    held = np.asarray(held_xyz_G, dtype=np.float64).reshape(-1, 3)
    scene = np.asarray(scene_xyz_W, dtype=np.float64).reshape(-1, 3)
    if len(held) == 0 or len(scene) < min_points:
        return None
    X_WG = np.asarray(X_WG, dtype=np.float64)
    held_W = held @ X_WG[:3, :3].T + X_WG[:3, 3]
    dist, _ = cKDTree(held_W).query(scene, distance_upper_bound=radius)
    pts = scene[np.isfinite(dist)]
    if len(pts) < min_points:
        return None
    line = _principal_line(pts, min_elongation)
    if line is None:
        return None
    centre, u, vec = line
    d = held_W - centre
    along = d @ u
    radial = d - along[:, None] * u
    beside = (np.abs(along) < 0.03) & (np.linalg.norm(radial, axis=1) < 0.04)
    a = vec[:, 0]  # perpendicular to u, as is vec[:, 1]
    phi = np.arctan2(radial[beside] @ vec[:, 1], radial[beside] @ a)
    sectors = np.unique(np.floor((phi + np.pi) / (np.pi / 6)).astype(int) % 12)
    if len(sectors) < min_surround * 12:
        return None
    return Axis(centre, u, len(pts))


def line_near(
    point_W: np.ndarray,
    scene_xyz_W: np.ndarray,
    *,
    radius: float = 0.03,
    min_points: int = 15,
    min_elongation: float = 4.0,
) -> Axis | None:
    """The line along which the scene points within ``radius`` [m] of ``point_W`` lie (their
    centroid and principal direction: a peg beside a handle's hole), or None with fewer than
    ``min_points`` of them or a spread whose largest variance is under ``min_elongation`` times the
    next. Unlike :func:`peg_axis`, it does not ask the held object to touch or surround the line."""
    scene = np.asarray(scene_xyz_W, dtype=np.float64).reshape(-1, 3)
    pts = scene[np.linalg.norm(scene - np.asarray(point_W, dtype=np.float64), axis=1) < radius]
    if len(pts) < max(min_points, 3):
        return None
    line = _principal_line(pts, min_elongation)
    return None if line is None else Axis(line[0], line[1], len(pts))


def refine_axis(
    axis: Axis,
    scene_xyz_W: np.ndarray,
    *,
    radius: float = 0.012,
    reach: float = 0.15,
    iterations: int = 3,
    min_elongation: float = 4.0,
) -> Axis:
    """``axis`` fitted again, ``iterations`` times, to the scene points within ``radius`` [m] of it
    and ``reach`` [m] of its point along it: the whole visible peg rather than the few centimetres
    the held object meets (:func:`peg_axis`) or that lie around a hole (:func:`line_near`). Its
    direction keeps the sign of ``axis``'s; with fewer than 15 such points or no line among them,
    the last fit (at first ``axis`` itself) is returned.

    At the releases of 121 place candidates of learned mug episodes (40 captured unseen-instance
    ones and 8 traced failures), it brought the axis from a median 3.1 degrees off the true peg's
    (90th percentile 15.4) to 1.7 (5.7), its point's distance from the true axis unchanged (median
    3.5 mm: the centroid of the peg's visible upper half)."""
    scene = np.asarray(scene_xyz_W, dtype=np.float64).reshape(-1, 3)
    out = axis
    for _ in range(iterations):
        d = scene - out.point
        along = d @ out.direction
        near = (np.linalg.norm(d - along[:, None] * out.direction, axis=1) < radius) & (np.abs(along) < reach)
        if near.sum() < 15:
            break
        line = _principal_line(scene[near], min_elongation)
        if line is None:
            break
        u = line[1] if line[1] @ out.direction >= 0 else -line[1]
        out = Axis(line[0], u, int(near.sum()))
    return out


def _principal_line(pts: np.ndarray, min_elongation: float):
    """``(centroid, unit principal direction, eigenvectors [3, 3] by ascending variance)`` of
    ``pts [N, 3]``, or None when the largest variance is under ``min_elongation`` times the next."""
    centre = pts.mean(axis=0)
    var, vec = np.linalg.eigh(np.cov((pts - centre).T))
    if var[-1] < min_elongation * max(var[-2], 1e-12):
        return None
    return centre, vec[:, -1] / np.linalg.norm(vec[:, -1]), vec


def turned(X_WG: np.ndarray, axis: Axis, angles_deg: tuple[float, ...]) -> np.ndarray:
    """``[len(angles_deg), 4, 4]``: ``X_WG`` turned about ``axis`` by each angle [degrees]."""
    out = [rotated_about_point(X_WG, rotation_about(axis.direction, np.radians(a)), axis.point) for a in angles_deg]
    return np.stack(out) if out else np.zeros((0, 4, 4))

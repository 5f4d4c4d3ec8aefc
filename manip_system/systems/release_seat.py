"""Seating a release on the support under the held object, from the clouds alone (no ground truth).

A bottle is let go standing on the tray's floor: its base should rest flat on the floor, a few
millimetres above it, and its axis should follow the floor's normal. The place model gets the
release's position across the tray and its turn about the bottle's axis from the demonstrations,
but its height and tilt less well: at the executed releases of learned bottle episodes (all
combined split), the bottle's base lay 2.5-3.9 cm under the tray's plate as proposed, in placed
and toppled episodes alike, and the toppled ones were tilted up to 80 degrees off upright.

The held object's axis and base come from its points in G (their principal direction; the base is
their far end from the gripper); the support is the plane that the scene points under the base
fit best (a small random-sample consensus). :func:`seat` turns the release about the base so that
the object's axis follows the plane's normal and moves it along the normal so that the base lies
``clearance`` above the plane.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from manip_system.core.rotations import rotated_about_point, rotation_about


@dataclass(frozen=True)
class Support:
    """A plane in W: ``point`` [3] on it [m], unit ``normal`` [3] (towards the held object), from
    ``num_points`` scene points (``inliers`` of them within the fit's tolerance)."""

    point: np.ndarray
    normal: np.ndarray
    num_points: int
    inliers: int


@dataclass(frozen=True)
class Seat:
    """A seated release: ``X_WG`` [4, 4], the ``tilt`` it was turned by [rad] and the distance it
    was moved along the support's normal, ``lift`` [m] (positive: away from the support)."""

    X_WG: np.ndarray
    tilt: float
    lift: float
    support: Support


class HeldAxis(NamedTuple):
    """The held object's ``base`` centre [3], unit ``axis`` [3] (from the base towards the
    gripper) and footprint ``radius`` [m], in G (:func:`held_axis`)."""

    base: np.ndarray
    axis: np.ndarray
    radius: float


def beyond_fingers(grasp_xyz_G: np.ndarray, *, margin: float = 0.03) -> np.ndarray:
    """The points of a grasp cloud (gripper and held object, in G) more than ``margin`` [m] beyond
    the finger pads along +z_G: the held object's, clear of the fingers."""
    xyz = np.asarray(grasp_xyz_G, dtype=np.float64).reshape(-1, 3)
    return xyz[xyz[:, 2] > margin]


def held_axis(held_xyz_G: np.ndarray, *, base_band: float = 0.01, slice_width: float = 0.01) -> HeldAxis:
    """The held object's base, axis and footprint radius in G, from its points ``held_xyz_G
    [M, 3]`` (object only).

    The axis is the line through the centroids of ``slice_width`` slices across the points'
    principal direction, the end ones left out (that direction itself when fewer than 3 inner
    slices hold 5 points); the base is where it meets the plane of the far end, moved to the
    centroid of the points within ``base_band`` of the far end along it; the radius is the points'
    90th-percentile distance from the axis.
    """
    held = np.asarray(held_xyz_G, dtype=np.float64).reshape(-1, 3)
    centre = held.mean(axis=0)
    _, vec = np.linalg.eigh(np.cov((held - centre).T))
    u = vec[:, -1]
    # Refined through the centroids of 1 cm slices across it: the axis of a body of revolution
    # passes through them (a one-sided view shifts them all alike).
    s = (held - centre) @ u
    k = np.floor((s - s.min()) / slice_width).astype(int)
    counts = np.bincount(k)
    full = np.flatnonzero(counts >= 5)[1:-1]  # the end slices: cut by the crop, or a base disc
    if len(full) >= 3:
        mids = np.stack([np.bincount(k, weights=held[:, j])[full] / counts[full] for j in range(3)], axis=1)
        m = np.average(mids, axis=0, weights=counts[full])
        u = np.linalg.eigh(np.cov((mids - m).T, aweights=counts[full]))[1][:, -1]
        centre = m
    if float(u @ centre) < 0.0:  # point away from the gripper (G's origin) ...
        u = -u
    s = (held - centre) @ u
    far = s > s.max() - base_band
    base = centre + u * float(s.max())
    off = held - centre - np.outer(s, u)
    base = base + off[far].mean(axis=0)
    radius = float(np.percentile(np.linalg.norm(off, axis=1), 90))
    return HeldAxis(base, -u, radius)  # ... and return it pointing back, from the base to the gripper


def support_under(
    base_W: np.ndarray,
    axis_W: np.ndarray,
    radius: float,
    scene_xyz_W: np.ndarray,
    *,
    below: float = 0.12,
    above: float = 0.06,
    tolerance: float = 0.003,
    min_points: int = 20,
    min_inliers: float = 0.5,
    max_tilt: float = np.radians(45.0),
    up: np.ndarray | None = None,
    max_slope: float = np.radians(30.0),
    iterations: int = 200,
    seed: int = 0,
) -> Support | None:
    """The plane the scene points under a base at ``base_W`` fit best, or None.

    The points considered lie within ``radius`` of the axis through ``base_W`` along ``axis_W`` (the
    object's axis, from its base up) and between ``below`` under and ``above`` over the base along
    it. Of ``iterations`` planes through three of them (``seed`` fixes the draw), with normals within
    ``max_tilt`` of ``axis_W`` and, given ``up`` (the world's upward direction), within
    ``max_slope`` of it (nothing stands on a wall), the one with the most points within
    ``tolerance`` is refitted to those by least squares. None when fewer than ``min_points`` points
    are there, or fewer than ``min_points`` and the fraction ``min_inliers`` of them inlie (no
    plane under the base: a wall, a rim, clutter).
    """
    a = np.asarray(axis_W, dtype=np.float64) / np.linalg.norm(axis_W)
    d = np.asarray(scene_xyz_W, dtype=np.float64).reshape(-1, 3) - base_W
    s = d @ a
    r = np.linalg.norm(d - np.outer(s, a), axis=1)
    pts = d[(r < radius) & (s > -below) & (s < above)]
    if len(pts) < min_points:
        return None
    rng = np.random.default_rng(seed)
    tri = pts[rng.integers(0, len(pts), size=(iterations, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n = n[ok] / norm[ok, None]
    n *= np.sign(n @ a)[:, None]
    keep = n @ a > np.cos(max_tilt)
    if up is not None:
        keep &= n @ (np.asarray(up, dtype=np.float64) / np.linalg.norm(up)) > np.cos(max_slope)
    if not keep.any():
        return None
    n, p0 = n[keep], tri[ok][keep, 0]
    counts = (np.abs((pts[None] - p0[:, None]) @ n[..., None])[..., 0] < tolerance).sum(axis=1)
    best = int(np.argmax(counts))
    inl = pts[np.abs((pts - p0[best]) @ n[best]) < tolerance]
    if len(inl) < max(min_points, min_inliers * len(pts)):
        return None
    c = inl.mean(axis=0)
    normal = np.linalg.eigh(np.cov((inl - c).T))[1][:, 0]
    normal *= np.sign(normal @ a)
    return Support(c + base_W, normal, len(pts), len(inl))


def seat(
    X_WG: np.ndarray,
    held: HeldAxis,
    scene_xyz_W: np.ndarray,
    *,
    clearance: float = 0.005,
    max_tilt: float = np.radians(45.0),
    up: np.ndarray = (0.0, 0.0, 1.0),
    max_slope: float = np.radians(30.0),
) -> Seat | None:
    """The release ``X_WG`` turned about the held object's base so that its axis follows the normal
    of the support under it, and moved along the normal to leave the base ``clearance`` [m] above
    it; None when no support is found (:func:`support_under`: a plane whose normal lies within
    ``max_slope`` of ``up``) or the turn would exceed ``max_tilt``.

    Args:
        X_WG: ``[4, 4]`` release pose of G.
        held: the held object's base and axis in G (:func:`held_axis` of its points, not the
            gripper's).
        scene_xyz_W: ``[N, 3]`` scene points in W [m] (without the held object).
    """
    X_WG = np.asarray(X_WG, dtype=np.float64)
    base_W = X_WG[:3, :3] @ held.base + X_WG[:3, 3]
    axis_W = X_WG[:3, :3] @ held.axis
    support = support_under(base_W, axis_W, held.radius, scene_xyz_W, max_tilt=max_tilt, up=up,
                            max_slope=max_slope)
    if support is None:
        return None
    tilt = float(np.arccos(np.clip(axis_W @ support.normal, -1.0, 1.0)))
    if tilt > max_tilt:
        return None
    w = np.cross(axis_W, support.normal)
    R = rotation_about(w, tilt) if np.linalg.norm(w) > 1e-9 else np.eye(3)
    out = rotated_about_point(X_WG, R, base_W)
    lift = clearance - float((base_W - support.point) @ support.normal)
    out[:3, 3] += lift * support.normal
    return Seat(out, tilt, lift, support)


def turned_over(X_WG: np.ndarray, held: HeldAxis) -> np.ndarray:
    """``X_WG`` turned by 180 degrees about x_G through the held object's base (``held``, from
    :func:`held_axis`): a release that holds the object upside down under a support, its base
    against the support's underside (the mirror image, through a thin tray's plate, of one that
    stands it on the plate; an equivariant model cannot tell the two apart), turned to stand on it."""
    X_WG = np.asarray(X_WG, dtype=np.float64)
    base_W = X_WG[:3, :3] @ held.base + X_WG[:3, 3]
    return rotated_about_point(X_WG, rotation_about(X_WG[:3, 0], np.pi), base_W)

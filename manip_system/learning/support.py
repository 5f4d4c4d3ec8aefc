"""The support plane (the table) found in the scene cloud alone.

The perception crops the table away (``PerceptionConfig.crop_min``) but leaves its trace: the
objects standing on it are cut by one plane, and the cameras, looking down, see their walls reach
that plane but never a face lying in it. Every face the cameras do not see leaves a like trace (a
tray's far side), but the table's runs round every foot, over the largest area; the tops of
objects and of trays' rims are seen faces, or mix faces and walls. So the support is the
supporting plane of the cloud's convex hull whose nearby points are nearly all walls across it,
spread over the largest area, if no such plane turned more than :data:`RIVAL_DEG` from it comes
close (:data:`MAX_RIVAL`); otherwise there is none. The plane is then refitted to its points and
laid under the lowest one, so that every scene point lies above it.

Measured on the 1000 stored held-out scene clouds (two tasks, pick and place, five splits, 50
each), a plane was found in 962: turned from the table by a median 0.38 degrees (90th percentile
3.7, at most 20.4), its height off the crop's plane by a median 1.3 mm over each cloud (90th
percentile 1.6 cm, at most 9.4 cm); none faced sideways or down. Of the 38 without one, 37 are
bottle scenes whose tray stands on the table, alone (23) or beside one or two objects, and one a
mug scene. The estimate depends on the cloud's geometry only, so it moves with the scene and a
proposer using it stays equivariant. Numpy and scipy only.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from manip_system.core.floor import Floor

#: Points within this distance of a hull plane are its band [m]: the cut is exact, but the 5 mm
#: voxels put the walls' lowest points a few millimetres above it.
BAND = 0.004
#: Fewest band points a plane needs to be judged.
MIN_BAND_POINTS = 15
#: Neighbours of a band point that give its surface normal (about 1 cm across at 5 mm voxels).
NORMAL_NEIGHBOURS = 12
#: |cos| between a band point's normal and the plane's normal below which the point lies on a wall
#: across the plane.
WALL_COS = 0.5
#: A plane is a cut only if at least this fraction of its band lies on walls: the table's bands
#: measured 0.97-1.00, the tops of objects and of trays' rims 0.1-0.6.
MIN_WALL_FRACTION = 0.8
#: The support's cut walls must span at least this area [m²] (a 6 cm square)...
MIN_AREA = 0.004
#: ... and every plane turned from it by more than :data:`RIVAL_DEG` must span at most this
#: fraction of its area (the hull's bottom is many facets within a few millimetres of the cut, all
#: one plane).
MAX_RIVAL, RIVAL_DEG = 0.35, 45.0
#: Least-squares refits of the chosen facet's plane (see :func:`_refitted`).
REFITS = 4
#: How far under the found plane a pose's grasp cloud may reach before it counts as through the
#: floor [m], as under a told one (:data:`~manip_system.core.floor.FLOOR_MARGIN`): the plane lies
#: under every scene point, so a pose resting on the scene stays above it however it tilts.
SUPPORT_MARGIN = 0.01


def support_plane(xyz: np.ndarray) -> Floor | None:
    """The plane the scene cloud ``xyz [N, 3]`` (any frame) stands on, as a
    :class:`~manip_system.core.floor.Floor` with margin :data:`SUPPORT_MARGIN`, or None where no
    plane is clearly it (see the module docstring)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    scored = scored_planes(xyz)
    if not scored or scored[0][0] < MIN_AREA:
        return None
    area, n, off = scored[0]
    n = _refitted(xyz, n, off)
    rival = max((a for a, m, _ in scored[1:] if float(m @ n) < np.cos(np.radians(RIVAL_DEG))), default=0.0)
    if rival > MAX_RIVAL * area:
        return None
    return Floor(n, float(np.min(xyz @ n)), SUPPORT_MARGIN)


def scored_planes(xyz: np.ndarray) -> list[tuple[float, np.ndarray, float]]:
    """``(area [m²], inward unit normal, offset [m])`` of the supporting planes ``normal · x =
    offset`` of the cloud's convex hull that have at least :data:`MIN_BAND_POINTS` points within
    :data:`BAND`, :data:`MIN_WALL_FRACTION` of them on walls, largest first; the area is that of
    the band's wall points projected on the plane."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) < 4 * MIN_BAND_POINTS:
        return []
    normals, offsets = _hull_planes(xyz)
    bands = []
    for k0 in range(0, len(normals), 256):  # heights of every point above 256 planes at a time
        near = (xyz @ normals[k0:k0 + 256].T - offsets[k0:k0 + 256]) < BAND
        bands += [(k0 + j, np.flatnonzero(col)) for j, col in enumerate(near.T) if col.sum() >= MIN_BAND_POINTS]
    if not bands:
        return []
    used = np.unique(np.concatenate([b for _, b in bands]))
    point_normals = np.zeros_like(xyz)
    point_normals[used] = _normals(xyz, cKDTree(xyz), used)
    scored = []
    for k, band in bands:
        wall = np.abs(point_normals[band] @ normals[k]) < WALL_COS
        if np.mean(wall) >= MIN_WALL_FRACTION:
            scored.append((_area(xyz[band[wall]], normals[k]), normals[k], float(offsets[k])))
    scored.sort(key=lambda s: -s[0])
    return scored


def _hull_planes(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull's facet planes as ``[F, 3]`` inward unit normals n and ``[F]`` offsets: the
    cloud has n·x >= offset. Facets of one plane (normals within 2.6 degrees, offsets within
    :data:`BAND`) are one."""
    try:
        eq = ConvexHull(xyz).equations  # outward normal a, a·x + e <= 0 inside
    except (QhullError, ValueError):
        return np.zeros((0, 3)), np.zeros(0)
    keep: list[int] = []
    for i in range(len(eq)):
        if not keep or not np.any((eq[keep, :3] @ eq[i, :3] > 0.999) & (np.abs(eq[keep, 3] - eq[i, 3]) < BAND)):
            keep.append(i)
    return -eq[keep, :3], eq[keep, 3].copy()


def _normals(xyz: np.ndarray, tree: cKDTree, index: np.ndarray) -> np.ndarray:
    """``[len(index), 3]`` unit surface normals (unsigned) at ``xyz[index]``: the least principal
    axis of each point's :data:`NORMAL_NEIGHBOURS` nearest points."""
    k = min(NORMAL_NEIGHBOURS, len(xyz))
    _, nb = tree.query(xyz[index], k=k)
    P = xyz[np.asarray(nb).reshape(len(index), k)]
    P = P - P.mean(axis=1, keepdims=True)
    return np.linalg.eigh(np.einsum("nki,nkj->nij", P, P))[1][:, :, 0]


def _area(xyz: np.ndarray, n: np.ndarray) -> float:
    """Area [m²] of the convex hull of ``xyz`` projected on the plane of unit normal ``n``."""
    if len(xyz) < 3:
        return 0.0
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    try:
        return float(ConvexHull(np.stack([xyz @ u, xyz @ np.cross(n, u)], axis=1)).volume)
    except (QhullError, ValueError):
        return 0.0


def _refitted(xyz: np.ndarray, n: np.ndarray, off: float) -> np.ndarray:
    """The normal of the plane fitted (least squares) to the points within :data:`BAND` of it, the
    plane moved to the cloud's lowest point each time, from the facet ``n · x = off`` on
    (:data:`REFITS` times): the facet rests on three points, and which of the cut's many facets
    comes first depends on the hull's order, the fit's fixed point does not. A fit turning more
    than 5 degrees from the facet is not taken."""
    m = n
    for _ in range(REFITS):
        near = xyz[xyz @ m - float(np.min(xyz @ m)) < BAND]
        if len(near) < 3:
            break
        fit = np.linalg.svd(near - near.mean(axis=0), full_matrices=False)[2][2]
        fit = fit if float(fit @ n) > 0 else -fit
        if float(fit @ n) < np.cos(np.radians(5.0)):
            break
        m = fit
    return m

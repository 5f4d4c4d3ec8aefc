"""Threading a release on a thin round fixture (a hanger's peg), from the clouds alone.

Once the arrangement refinement has put a demonstrated mug where a candidate hangs it
(:func:`~manip_system.learning.arrangements.refine_releases`), two things are still decided by how
the demonstration's fixture, another hanger, fitted this one:

- the peg's direction: the whole fixture's fit (post and peg of other angles and radii) left the
  peg a few degrees off the scene's, and the mug's handle hole as far off it;
- how far along the peg the mug hangs: a peg fits the same wherever along it, so the release kept
  the demonstrated mug's distance from the post, whatever the sizes (on 40 held-out all-combined
  scenes the holes hung 0.3-1.2 cm nearer the post than the demonstrator would, up to 4 cm).

Each demonstration's peg is the line its *local* fixture part lies on (the stretch through the
handle; :func:`thin_axis`: a thin cylinder fitted to it, where that part is long and round, not a
tray's plate). A refined release is turned so that the demonstration's peg, where it puts it, lies
along a thin cylinder fitted to the scene points around it (:func:`turned_onto_peg`), and then slid
along it until the mug's body is as far from the peg's root, the end the post holds, as the
demonstrated bodies were from theirs (:func:`root_clearance`, :func:`threaded`).

Numpy and scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manip_system.core.rotations import rotated_about_point, rotation_onto
from manip_system.learning.round_body import RoundBody, fit_cylinder, radial

#: A thin fixture part is round where its points lie within this of the fitted cylinder (root
#: mean square) [m], thinner than ``MAX_RADIUS`` [m] and at least ``ELONGATION`` times longer than
#: wide (its spread's largest variance over the next).
PEG_RMS, MAX_RADIUS, ELONGATION = 0.0015, 0.02, 3.0
#: Fewest points a peg is fitted on.
MIN_POINTS = 20
#: Scene points within the peg's radius plus ``BAND`` of a line are fitted as the peg [m], those
#: within ``HALF_LENGTH`` of the release's peg point along it [m].
BAND, HALF_LENGTH = 0.008, 0.03
#: Points within the peg's radius plus ``ON_PEG`` of its axis are the peg's [m]; its root is the
#: end with more other points within ``ROOT_RADIUS`` of the axis and ``ROOT_REACH`` beyond it [m]
#: (the post), at least ``ROOT_POINTS`` of them.
ON_PEG, ROOT_RADIUS, ROOT_REACH, ROOT_POINTS = 0.004, 0.03, 0.015, 5
#: An end of the peg: this quantile of its points along the axis (robust to a few stray points).
END_QUANTILE = 0.02
#: Slides along the peg are kept within these [m] (towards the root, away from it).
MAX_SLIDE_BACK, MAX_SLIDE_OUT = 0.02, 0.03
#: Scene points within this of the held body's centre are searched for the peg and its root [m].
SEARCH_RADIUS = 0.15


@dataclass(frozen=True)
class Line:
    """A thin cylinder's axis: a ``point`` [3] on it [m], its unit ``direction`` [3] (either way) and
    its ``radius`` [m]."""

    point: np.ndarray
    direction: np.ndarray
    radius: float


def thin_axis(xyz: np.ndarray, start: np.ndarray | None = None) -> Line | None:
    """The axis of a thin round part's points ``xyz [N, 3]`` (:func:`fit_cylinder`, started from
    ``start`` or from their principal direction), or None where they are too few, not elongated
    (a start of None only), wider than :data:`MAX_RADIUS` or not round (:data:`PEG_RMS`)."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if len(xyz) < MIN_POINTS:
        return None
    if start is None:
        w, V = np.linalg.eigh(np.cov((xyz - xyz.mean(axis=0)).T))
        if w[2] < ELONGATION * w[1]:
            return None
        start = V[:, 2]
    a, c, r, ok = fit_cylinder(xyz, start)
    off = np.linalg.norm(radial(xyz, a, c), axis=1) - r
    if not ok or not 0.0 < r <= MAX_RADIUS or np.sqrt(np.mean(off ** 2)) > PEG_RMS:
        return None
    return Line(point=c, direction=a, radius=r)


def moved(line: Line, X: np.ndarray) -> Line:
    """``line`` moved by the pose ``X`` [4, 4]."""
    return Line(point=X[:3, :3] @ line.point + X[:3, 3], direction=X[:3, :3] @ line.direction, radius=line.radius)


def root_clearance(xyz: np.ndarray, peg: Line, body_centre: np.ndarray, body_radius: float) -> tuple[float, float] | None:
    """How far the root of ``peg`` (among the points ``xyz [N, 3]``) lies beyond a round body's
    surface along the peg [m], and the way to it along ``peg.direction`` (+1 or -1); None where the
    peg's points are too few or neither end has a post beyond it."""
    rad = np.linalg.norm(radial(xyz, peg.direction, peg.point), axis=1)
    along = (xyz - body_centre) @ peg.direction
    on = rad < peg.radius + ON_PEG
    if on.sum() < MIN_POINTS // 2:
        return None
    ends = {1.0: float(np.quantile(along[on], 1.0 - END_QUANTILE)), -1.0: float(np.quantile(along[on], END_QUANTILE))}
    other = ~on & (rad < ROOT_RADIUS)
    beyond = {way: int(np.sum(other & (np.abs(along - end) < ROOT_REACH))) for way, end in ends.items()}
    way = max(beyond, key=lambda w: beyond[w])
    if beyond[way] < ROOT_POINTS:
        return None
    return abs(ends[way]) - body_radius, way


def turned_onto_peg(X_WG: np.ndarray, peg_W: Line, scene_xyz_W: np.ndarray) -> tuple[np.ndarray, Line]:
    """A release ``X_WG`` [4, 4] turned, about ``peg_W.point``, so that the peg where it puts the
    demonstrated one (``peg_W``, in W) lies along the thin cylinder fitted to the scene points
    around it (within the peg's radius plus :data:`BAND` and :data:`HALF_LENGTH` of its point);
    and the peg line to go on with (the fitted one, or ``peg_W`` where no fit holds)."""
    d = scene_xyz_W - peg_W.point
    t = d @ peg_W.direction
    near = (np.abs(t) < HALF_LENGTH) & (np.linalg.norm(d - t[:, None] * peg_W.direction, axis=1) < peg_W.radius + BAND)
    fit = thin_axis(scene_xyz_W[near], start=peg_W.direction)
    if fit is None:
        return X_WG, peg_W
    return rotated_about_point(X_WG, rotation_onto(peg_W.direction, fit.direction), peg_W.point), fit


def threaded(X_WG: np.ndarray, T_d: np.ndarray, peg_d: Line, body_now: RoundBody, scene_xyz_W: np.ndarray,
             clearance: float) -> np.ndarray:
    """A refined release ``X_WG`` [4, 4] of the held round body ``body_now`` (in G), registered as
    demonstration d's by ``T_d`` (G_d to G) whose peg was ``peg_d`` (in G_d), turned onto the
    scene's peg (:func:`turned_onto_peg`) and slid along it until its root is ``clearance`` [m]
    beyond the body's surface (:func:`root_clearance`; within :data:`MAX_SLIDE_BACK` /
    :data:`MAX_SLIDE_OUT`). Unchanged where the scene shows no peg there."""
    centre = X_WG[:3, :3] @ body_now.centre + X_WG[:3, 3]
    scene = scene_xyz_W[np.linalg.norm(scene_xyz_W - centre, axis=1) < SEARCH_RADIUS]
    X, peg = turned_onto_peg(X_WG, moved(peg_d, X_WG @ T_d), scene)
    centre = X[:3, :3] @ body_now.centre + X[:3, 3]
    found = root_clearance(scene, peg, centre, body_now.radius)
    if found is None:
        return X
    now, way = found
    slide = float(np.clip(clearance - now, -MAX_SLIDE_BACK, MAX_SLIDE_OUT))
    out = np.array(X, dtype=np.float64)
    out[:3, 3] -= way * slide * peg.direction  # away from the root by the missing clearance
    return out

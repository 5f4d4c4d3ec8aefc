"""A held object's round body, fitted as a cylinder, and the feature that stands out of its side.

A mug hangs by its handle, so a release depends on where the handle's hole points: the normal
of the plane through the body's axis and the handle. Registering a demonstrated mug of another
size and handle onto the one held now gets that a few degrees wrong, and in the tail far more
(on 12 held-out all-combined scenes and the 10 demonstrations, the hole axis was off by a median
4.1 and a 90th percentile of 13.5 degrees). Both things it depends on can be read off each cloud
alone, whatever the instance:

- the body's axis: a cylinder fitted by robust least squares to the points, refitted on those
  within :data:`BODY_BAND` of it (the handle, the gripper's shadow and stray points drop out);
- the side feature's direction (:attr:`RoundBody.side`): the mean of the unit radial directions
  of the points further than :data:`SIDE_GAP` outside the fitted body. A mug's handle lies in one
  plane through the axis, so the direction is that plane's whatever the handle's shape, and
  whichever part of it the cameras saw.

:func:`turned_onto` turns a registration so that the demonstration's axis and side direction land
on the current ones. On those 12 scenes it took the hole axis to within a median 0.7 and a 90th
percentile of 1.5 degrees (``docs/measured.md``).

Numpy and scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from manip_system.core.rotations import rotated_about_point, rotation_about, rotation_onto

#: Points within this of a fitted cylinder are the body's, and the fit is redone on them [m].
BODY_BAND = 0.004
#: A fit holds where at least this fraction of the points are the body's, lying within
#: :data:`BODY_RMS` [m] of it (root mean square).
BODY_FRACTION, BODY_RMS = 0.5, 0.003
#: Points further than this outside the fitted body are the side feature's [m]; it takes at least
#: :data:`SIDE_MIN_POINTS` of them.
SIDE_GAP, SIDE_MIN_POINTS = 0.008, 10
#: Fits on the body's points after the first.
_REFITS = 2


def _basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing the unit ``u`` to an orthonormal basis."""
    e1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


def fit_cylinder(xyz: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """A cylinder fitted to ``xyz [N, 3]`` by robust least squares (soft L1, 2 mm scale) on the
    distances to its axis, started from the unit axis guess ``u`` through the points' centroid.

    Returns (axis [3] pointing the way of ``u``, a point of the axis [3], radius [m], whether the
    solver converged)."""
    u = np.asarray(u, dtype=np.float64) / np.linalg.norm(u)
    e1, e2 = _basis(u)
    c0 = xyz.mean(axis=0)

    def axis_of(x: np.ndarray) -> np.ndarray:
        a = u + x[0] * e1 + x[1] * e2
        return a / np.linalg.norm(a)

    def off_surface(x: np.ndarray) -> np.ndarray:  # x: axis tilt (2), axis offset (2), radius
        a, d = axis_of(x), xyz - (c0 + x[2] * e1 + x[3] * e2)
        return np.linalg.norm(d - (d @ a)[:, None] * a, axis=1) - x[4]

    radial = (xyz - c0) - ((xyz - c0) @ u)[:, None] * u
    fit = least_squares(off_surface, np.array([0.0, 0.0, 0.0, 0.0, np.linalg.norm(radial, axis=1).mean()]),
                        loss="soft_l1", f_scale=0.002)
    x = fit.x
    return axis_of(x), c0 + x[2] * e1 + x[3] * e2, float(x[4]), bool(fit.success)


def radial(xyz: np.ndarray, axis: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``[N, 3]``: each point's offset from the line through ``centre`` along the unit ``axis``,
    at right angles to it."""
    d = np.asarray(xyz, dtype=np.float64) - centre
    return d - (d @ axis)[:, None] * axis


@dataclass(frozen=True)
class RoundBody:
    """A round body fitted to an object's points (:func:`round_body`).

    Attributes:
        axis: ``[3]`` unit direction of its axis (either way).
        centre: ``[3]`` a point of the axis [m].
        radius: [m].
        side: ``[3]`` unit direction at right angles to ``axis``, from it towards the points that
            stand out of the body (a mug's handle), or None where fewer than
            :data:`SIDE_MIN_POINTS` do.
    """

    axis: np.ndarray
    centre: np.ndarray
    radius: float
    side: np.ndarray | None


def _body_points(xyz: np.ndarray, a: np.ndarray, c: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """The points within :data:`BODY_BAND` of the cylinder (``[N]`` bool) and every point's offset
    from its surface ``[N]`` [m]."""
    off = np.linalg.norm(radial(xyz, a, c), axis=1) - r
    return np.abs(off) < BODY_BAND, off


def round_body(xyz: np.ndarray) -> RoundBody | None:
    """The round body of an object's points ``xyz [N, 3]``: a cylinder (:func:`fit_cylinder`)
    started from each of the points' principal directions, the start whose fit holds the most
    points (within :data:`BODY_BAND`) refitted on them. None where the fit does not hold
    (:data:`BODY_FRACTION`, :data:`BODY_RMS`: the object is not round) or there are fewer than 30
    points. Every step is rigid in the points' own frame, so the fit moves with them."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    if len(xyz) < 30:
        return None
    _, V = np.linalg.eigh(np.cov((xyz - xyz.mean(axis=0)).T))
    starts = [fit_cylinder(xyz, V[:, k]) for k in range(3)]
    held = [int(_body_points(xyz, a, c, r)[0].sum()) if ok else -1 for a, c, r, ok in starts]
    a, c, r, ok = starts[int(np.argmax(held))]
    for _ in range(_REFITS):
        body, _ = _body_points(xyz, a, c, r)
        if not ok or body.sum() < 30:
            return None
        a, c, r, ok = fit_cylinder(xyz[body], a)
    body, off = _body_points(xyz, a, c, r)
    if not ok or body.sum() < BODY_FRACTION * len(xyz) or np.sqrt(np.mean(off[body] ** 2)) > BODY_RMS:
        return None
    d = radial(xyz, a, c)
    dist = np.linalg.norm(d, axis=1)
    out = dist > r + SIDE_GAP
    side = None
    if out.sum() >= SIDE_MIN_POINTS:
        s = (d[out] / dist[out, None]).sum(axis=0)
        if np.linalg.norm(s) > 1e-9:
            side = s / np.linalg.norm(s)
    return RoundBody(axis=a, centre=c, radius=r, side=side)


def turned_onto(T: np.ndarray, body_d: RoundBody, body_now: RoundBody) -> np.ndarray:
    """A registration ``T`` [4, 4] (a demonstration's frame G_d to G) of a round body ``body_d``
    (fitted in G_d) onto ``body_now`` (in G), turned so that the axes are parallel (the least turn
    about the moved axis point, ``body_now``'s axis taken the way ``T`` carries ``body_d``'s) and
    then, about the current axis, so that the side features point the same way (where both have
    one). The registration's offsets are otherwise kept: a body of another radius or handle
    stays where its fit to the current one put it."""
    a = T[:3, :3] @ body_d.axis
    a_now = body_now.axis if float(a @ body_now.axis) >= 0.0 else -body_now.axis
    out = rotated_about_point(T, rotation_onto(a, a_now), T[:3, :3] @ body_d.centre + T[:3, 3])
    if body_d.side is None or body_now.side is None:
        return out
    s = out[:3, :3] @ body_d.side
    s = s - (s @ a_now) * a_now
    if np.linalg.norm(s) < 1e-9:
        return out
    angle = float(np.arctan2(np.cross(s, body_now.side) @ a_now, s @ body_now.side))
    return rotated_about_point(out, rotation_about(a_now, angle), body_now.centre)

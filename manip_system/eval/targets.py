"""Valid target poses of a held-out scene, from its ground-truth geometry, and the error of a proposal.

Every mode counts: a pick proposal is judged against the whole family of valid grasps (mug: any rim
azimuth away from the handle, approach tilted up to the demonstrator's limit, either finger order;
bottle: the cap at any yaw), a place proposal against every valid release pose (mug: its handle
threaded on the peg, in any of the four ways the ring allows, with the grasp it holds; bottle:
upright anywhere inside the tray at any yaw).
Errors are (position [m], rotation [rad]) to the nearest valid target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manip_system.demos.demonstrator import MAX_APPROACH_TILT
from manip_system.sim.objects import Bottle, Hanger, Mug, Tray
from manip_system.sim.objects.mug import RIM_GRASP_DEPTH

#: A proposal is correct when within these of a valid target (the issue's 1 cm and 5 degrees).
POSITION_TOLERANCE = 0.01
ANGLE_TOLERANCE = np.radians(5.0)

_FLIP = np.diag([-1.0, -1.0, 1.0])


def _angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class TargetError:
    """Distance of one proposal to the nearest valid target, and the mode it is nearest to."""

    position: float
    angle: float
    mode: int

    @property
    def ok(self) -> bool:
        return self.position <= POSITION_TOLERANCE and self.angle <= ANGLE_TOLERANCE


def mug_pick_error(mug: Mug, X_WO: np.ndarray, X_WG: np.ndarray, num_modes: int = 8) -> TargetError:
    """Error of a grasp against every rim grasp of ``mug`` at ``X_WO``; modes are azimuth sectors."""
    X_OG = np.linalg.solve(X_WO, X_WG)
    p = X_OG[:3, 3]
    a = mug.handle_clearance_angle()
    phi = float(np.mod(np.arctan2(p[1], p[0]), 2 * np.pi))
    phi_c = float(np.clip(phi, a, 2 * np.pi - a))
    X_ref = mug.rim_grasp(phi_c, RIM_GRASP_DEPTH)
    r_mid = mug.radius - mug.wall / 2
    radial = np.hypot(p[0], p[1])
    # Distance to the rim circle at the grasp depth, along the allowed arc.
    ring = np.array([r_mid * np.cos(phi_c), r_mid * np.sin(phi_c), X_ref[2, 3]])
    dp = float(np.linalg.norm(p - ring)) if phi != phi_c else float(np.hypot(radial - r_mid, p[2] - X_ref[2, 3]))
    best = np.inf
    for flip in (np.eye(3), _FLIP):
        R_rel = X_ref[:3, :3].T @ X_OG[:3, :3] @ flip
        tilt = float(np.clip(np.arctan2(R_rel[0, 2], R_rel[2, 2]), -MAX_APPROACH_TILT, MAX_APPROACH_TILT))
        best = min(best, _angle(_rot_y(tilt).T @ R_rel))
    mode = int((phi_c - a) / (2 * np.pi - 2 * a) * num_modes) % num_modes
    return TargetError(dp, best, mode)


def bottle_pick_error(bottle: Bottle, X_WO: np.ndarray, X_WG: np.ndarray, num_modes: int = 4) -> TargetError:
    """Error of a grasp against every cap grasp of ``bottle`` at ``X_WO``; modes are yaw sectors of π."""
    X_OG = np.linalg.solve(X_WO, X_WG)
    ref = bottle.cap_grasp(0.0)
    dp = float(np.linalg.norm(X_OG[:3, 3] - ref[:3, 3]))
    # Any yaw about z_O is valid: only the approach axis must point down the bottle.
    da = float(np.arccos(np.clip(-X_OG[2, 2], -1.0, 1.0)))
    yaw = float(np.mod(np.arctan2(X_OG[1, 0], X_OG[0, 0]), np.pi))
    return TargetError(dp, da, int(yaw / np.pi * num_modes) % num_modes)


#: The handle's hole is a ring: turned 180 degrees about any axis of its frame H through its
#: centre, a mug threaded on the peg is still threaded on it (hole axis reversed, or the body on
#: the other side), and released there it swings down and hangs. Dropped in Drake from each of the
#: four releases (seen instances 0-4, no gripper), the mug hung on the peg 20 of 20 times
#: (``tests/eval/test_targets.py`` repeats one instance). The demonstrator uses the first.
HOLE_FLIPS = (np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0]))


def mug_hang_releases(mug: Mug, hanger: Hanger, X_WH: np.ndarray) -> np.ndarray:
    """The four releases X_WO of ``mug`` threaded on the peg of ``hanger`` at ``X_WH``, ``[4, 4, 4]``:
    the demonstrator's (:meth:`Hanger.X_O_mug_hang`) and its turns in :data:`HOLE_FLIPS`."""
    X_WO = X_WH @ hanger.X_O_mug_hang(mug)
    out = []
    for F in HOLE_FLIPS:
        T = np.eye(4)
        T[:3, :3] = F
        out.append(X_WO @ mug.X_OH @ T @ np.linalg.inv(mug.X_OH))
    return np.stack(out)


def mug_place_error(mug: Mug, hanger: Hanger, X_WH: np.ndarray, X_GO: np.ndarray, X_WG: np.ndarray) -> TargetError:
    """Error of a release pose against ``mug`` (held as ``X_GO``) threaded on the peg of ``hanger``;
    the modes are the four :func:`mug_hang_releases` (0: the demonstrator's)."""
    X_OG = np.linalg.inv(X_GO)
    best = None
    for mode, X_WO in enumerate(mug_hang_releases(mug, hanger, X_WH)):
        X_target = X_WO @ X_OG
        dp = float(np.linalg.norm(X_WG[:3, 3] - X_target[:3, 3]))
        e = TargetError(dp, _angle(X_target[:3, :3].T @ X_WG[:3, :3]), mode)
        # nearest by a combined distance: 1 cm counts as much as 5 degrees
        d = e.position / POSITION_TOLERANCE + e.angle / ANGLE_TOLERANCE
        if best is None or d < best[0]:
            best = (d, e)
    return best[1]


def bottle_in_tray_frame(tray: Tray, X_WT: np.ndarray, X_GO: np.ndarray, X_WG: np.ndarray) -> np.ndarray:
    """The pose ``X_SO`` of a bottle held as ``X_GO`` and released at ``X_WG``, in the tray's
    surface frame S (origin on the plate's top face, +z its normal): ``X_SO[2, 3]`` is the height
    of the bottle's base above the plate, ``X_SO[2, 2]`` the cosine of its tilt from the normal."""
    return np.linalg.solve(X_WT @ tray.X_OS, X_WG @ X_GO)


def bottle_place_error(
    bottle: Bottle, tray: Tray, X_WT: np.ndarray, X_GO: np.ndarray, X_WG: np.ndarray, *, margin: float = 0.012
) -> TargetError:
    """Error of a release pose against standing ``bottle`` (held as ``X_GO``) upright in ``tray``;
    modes are the tray's four quadrants."""
    X_SO = bottle_in_tray_frame(tray, X_WT, X_GO, X_WG)
    free = np.maximum(tray.inner_half_extents - bottle.body_radius - margin, 0.0)
    outside = np.maximum(np.abs(X_SO[:2, 3]) - free, 0.0)
    dz = X_SO[2, 3] - 0.004
    dp = float(np.sqrt(np.sum(outside**2) + dz**2))
    da = float(np.arccos(np.clip(X_SO[2, 2], -1.0, 1.0)))
    mode = int(X_SO[0, 3] > 0) + 2 * int(X_SO[1, 3] > 0)
    return TargetError(dp, da, mode)

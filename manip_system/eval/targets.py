"""Valid target poses of a held-out scene, from its ground-truth geometry, and the error of a proposal.

Every mode counts: a pick proposal is judged against the whole family of valid grasps (mug: any rim
azimuth away from the handle, approach tilted up to the demonstrator's limit, either finger order;
bottle: the cap at any yaw), a place proposal against every valid release pose (mug: its handle
threaded on the peg, in any of the four ways the ring allows, slid along the peg and swung about
it within the limits at which released mugs were seen to hang, with the grasp it holds; bottle:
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


#: A threaded mug hangs wherever along the peg its hole starts and however it is swung about the
#: peg, within limits: released with the hole up to ``MUG_HANG_BACK`` [m] short of the
#: demonstrator's release (towards the post) or ``MUG_HANG_SLIDE`` beyond it (towards the tip, at
#: least :data:`TIP_MARGIN` inside it), and swung up to ``MUG_HANG_SWING`` [rad] either way about
#: the peg's axis, it slides down the tilted peg and swings to hang. Dropped in Drake (no gripper)
#: from the four threaded releases of 8 mugs on 8 hangers (seen and unseen instances 0-3) at the
#: corners (-0.5 and +2 cm, ±20 degrees) it hung 128 of 128 times 3 s later; swung ±30 degrees 127
#: of 128 (one still swinging faster than the 0.3 m/s the check allows); slid 0, 1.5 and 3 cm and
#: swung ±30 and ±60 degrees, 379 of 384 after 2.5 s (the 5 others still swinging).
#: ``tests/eval/test_targets.py`` drops one instance from two opposite corners.
MUG_HANG_SLIDE = 0.02
MUG_HANG_BACK = 0.005
MUG_HANG_SWING = np.radians(20.0)
#: :func:`mug_place_error`'s keywords that leave the four exact releases alone.
EXACT_RELEASES = {"slide": 0.0, "back": 0.0, "swing": 0.0}
#: The slid hole's far edge stays this far inside the peg's tip [m].
TIP_MARGIN = 0.01


def mug_hang_release(mug: Mug, hanger: Hanger, X_WH: np.ndarray, mode: int = 0, slide: float = 0.0,
                     swing: float = 0.0) -> np.ndarray:
    """A release ``X_WO`` of ``mug`` threaded on the peg of ``hanger`` at ``X_WH``: the hole turned
    by ``HOLE_FLIPS[mode]``, slid ``slide`` [m] beyond the demonstrator's release
    (:meth:`Hanger.X_O_mug_hang`) along the peg and swung ``swing`` [rad] about the peg's axis."""
    X_PH = np.eye(4)  # the hole frame in the peg frame P
    c, s = np.cos(swing), np.sin(swing)
    X_PH[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ HOLE_FLIPS[mode]
    X_PH[2, 3] = hanger.hang_distance(mug) + slide
    return X_WH @ hanger.X_OP @ X_PH @ np.linalg.inv(mug.X_OH)


def mug_hang_releases(mug: Mug, hanger: Hanger, X_WH: np.ndarray) -> np.ndarray:
    """The four releases X_WO of ``mug`` threaded on the peg of ``hanger`` at ``X_WH``, ``[4, 4, 4]``:
    the demonstrator's (:meth:`Hanger.X_O_mug_hang`) and its turns in :data:`HOLE_FLIPS`."""
    return np.stack([mug_hang_release(mug, hanger, X_WH, mode) for mode in range(len(HOLE_FLIPS))])


def mug_hang_slides(mug: Mug, hanger: Hanger, slide: float = MUG_HANG_SLIDE,
                    back: float = MUG_HANG_BACK) -> tuple[float, float]:
    """The range ``(lo, hi)`` [m] of the hole centre's distance along the peg (from the peg frame's
    origin) over which a release hangs: from ``back`` short of the demonstrator's
    (:meth:`Hanger.hang_distance`, which keeps the body 1 cm off the post) to ``slide`` beyond it,
    the hole's far edge :data:`TIP_MARGIN` inside the tip."""
    s = hanger.hang_distance(mug)
    return s - back, max(s, min(s + slide, hanger.peg_length - mug.hole_width / 2 - TIP_MARGIN))


def mug_place_error(
    mug: Mug, hanger: Hanger, X_WH: np.ndarray, X_GO: np.ndarray, X_WG: np.ndarray, *,
    slide: float = MUG_HANG_SLIDE, back: float = MUG_HANG_BACK, swing: float = MUG_HANG_SWING,
    swing_step: float = np.radians(0.25),
) -> TargetError:
    """Error of a release pose against ``mug`` (held as ``X_GO``) threaded on the peg of ``hanger``.

    The valid releases are each of the four :func:`mug_hang_releases` (the modes; 0 the
    demonstrator's) slid along the peg within :func:`mug_hang_slides` and swung about the peg's
    axis by up to ``swing`` [rad] either way (searched in steps of ``swing_step``);
    ``**EXACT_RELEASES`` (no slide, back or swing) leaves the four exact releases. The nearest is the one nearest by a combined
    distance in which 1 cm counts as much as 5 degrees.
    """
    X_PG = np.linalg.solve(X_WH @ hanger.X_OP, X_WG)  # the proposal in the peg frame P
    X_HG = np.linalg.solve(mug.X_OH, np.linalg.inv(X_GO))  # the gripper in the hole frame H
    lo, hi = mug_hang_slides(mug, hanger, slide, back)
    n = int(np.ceil(swing / swing_step)) if swing > 0 else 0
    phi = np.linspace(-swing, swing, 2 * n + 1) if n else np.zeros(1)
    c, s = np.cos(phi), np.sin(phi)
    Rz = np.zeros((len(phi), 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    best = None
    for mode, F in enumerate(HOLE_FLIPS):
        # target gripper pose in P: Tz(d) · Rz(phi) · F · X_HG, d in [lo, hi] along the peg
        R_t = Rz @ (F @ X_HG[:3, :3])
        rest = X_PG[:3, 3] - Rz @ (F @ X_HG[:3, 3])
        d = np.clip(rest[:, 2], lo, hi)
        rest[:, 2] -= d
        dp = np.linalg.norm(rest, axis=1)
        cos = (np.einsum("kij,ij->k", R_t, X_PG[:3, :3]) - 1.0) / 2.0
        da = np.arccos(np.clip(cos, -1.0, 1.0))
        score = dp / POSITION_TOLERANCE + da / ANGLE_TOLERANCE
        k = int(np.argmin(score))
        if best is None or score[k] < best[0]:
            best = (float(score[k]), TargetError(float(dp[k]), float(da[k]), mode))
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

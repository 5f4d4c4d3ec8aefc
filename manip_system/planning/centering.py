"""Centering a parallel-jaw grasp on what lies between the finger pads.

The WSG's pads are 2 cm wide along y_G, and a proposal a centimetre or two off an object's axis
along y_G holds it by the pads' edge: the object pivots or slips out while it is carried (in 50
full-stack episodes on unseen bottle poses, the 8 grasps later lost were 1.3-3.4 cm off the cap's
axis sideways, most of those kept under 1.2 cm). :func:`center_along_pads` moves the grasp along
y_G to the middle of the observed points in the pads' reach, a geometric refinement any
parallel-jaw planner can make from the scene cloud alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PadRegion:
    """Where, in G, the points a grasp closes on lie (metres).

    Attributes:
        half_x: half the free space between the fingers along x_G (the closing direction).
        z_range: (low, high) extent along z_G (the approach axis) of the finger pads' reach.
        half_y: half-width of the window along y_G in which points are looked for (wider than the
            pads, so that an object a little off them is still seen).
    """

    half_x: float
    z_range: tuple[float, float] = (-0.03, 0.012)
    half_y: float = 0.035

    def __post_init__(self) -> None:
        if not (self.half_x > 0 and self.half_y > 0 and self.z_range[0] < self.z_range[1]):
            raise ValueError(f"PadRegion needs half_x > 0, half_y > 0 and z_range low < high, got {self}")


def center_along_pads(
    X_WG: np.ndarray,
    xyz_W: np.ndarray,
    region: PadRegion,
    *,
    max_shift: float = 0.02,
    min_points: int = 8,
    iterations: int = 3,
) -> tuple[np.ndarray, float]:
    """Shift the grasp ``X_WG`` along its y_G axis to the middle of the points between the pads.

    The middle is that of the 5th and 95th percentiles of y_G of the points of ``xyz_W`` inside
    ``region`` (robust to a side the cameras saw more densely), recomputed ``iterations`` times as
    the window follows the shift.

    Args:
        X_WG: ``[4, 4]`` grasp pose.
        xyz_W: ``[N, 3]`` scene points in W [m].
        region: the pads' reach in G.
        max_shift: bound on the total shift [m]; the pose never moves further than this.
        min_points: with fewer points in the window the pose is left where it is.
        iterations: re-centering passes.

    Returns:
        ``(X_WG shifted [4, 4], shift [m] along y_G)`` (the input pose and 0.0 when nothing is seen).
    """
    X_WG, R, p, q = _in_G(X_WG, xyz_W)  # q: the points in G at the unshifted pose
    near = (np.abs(q[:, 0]) < region.half_x) & (q[:, 2] >= region.z_range[0]) & (q[:, 2] <= region.z_range[1])
    q_y = q[near, 1]
    shift = 0.0
    for _ in range(iterations):
        y = q_y[np.abs(q_y - shift) < region.half_y]
        if len(y) < min_points:
            break
        lo, hi = np.percentile(y, [5.0, 95.0])
        new = float(np.clip(0.5 * (lo + hi), -max_shift, max_shift))
        if abs(new - shift) < 1e-4:
            shift = new
            break
        shift = new
    out = X_WG.copy()
    out[:3, 3] = p + shift * R[:, 1]
    return out, shift


def back_off_tips(
    X_WG: np.ndarray,
    xyz_W: np.ndarray,
    region: PadRegion,
    *,
    pad_length: float = 0.02,
    tip_band: float = 0.008,
    pad_half_y: float = 0.012,
    tolerance: float = 0.002,
    max_back: float = 0.03,
    step: float = 0.001,
    min_points: int = 8,
) -> tuple[np.ndarray, float]:
    """Back the grasp ``X_WG`` off along -z_G while the fingertips would close on a part wider than
    the rest of what lies between the pads.

    Closing, each pad stops on the widest point within its reach. When that point lies at the pads'
    tips and the object widens towards them (a bottle's shoulder under its cap), the pads press on a
    slope that pushes the object out along z_G: it slides in the fingers while it is carried. Backed
    off, the pads close on the part above it instead.

    The pads are the last ``pad_length`` of ``region.z_range`` (up to the fingertips at its high
    end); a point is between them when ``|x_G| < region.half_x`` and ``|y_G| < pad_half_y``. A pose
    is accepted when the widest point (largest ``|x_G|``) in the last ``tip_band`` is at most
    ``tolerance`` wider than the widest one higher up the pads; the pose is tried at 0, ``step``,
    ... up to ``max_back``.

    Returns:
        ``(X_WG backed off [4, 4], distance [m] along -z_G)``: the input and 0.0 when it is
        accepted as it is, when fewer than ``min_points`` points would lie between the pads, or when
        no distance up to ``max_back`` is accepted (an object that widens all along the pads).
    """
    X_WG, R, p, q = _in_G(X_WG, xyz_W)
    q = q[(np.abs(q[:, 0]) < region.half_x) & (np.abs(q[:, 1]) < pad_half_y)]
    width, z = np.abs(q[:, 0]), q[:, 2]
    z_tip = region.z_range[1]
    for back in np.arange(0.0, max_back + 0.5 * step, step):
        zb = z + back  # the points' z_G once G is backed off by `back`
        on_pads = (zb >= z_tip - pad_length) & (zb <= z_tip)
        if on_pads.sum() < min_points:
            break
        tip = on_pads & (zb > z_tip - tip_band)
        rest = on_pads & ~tip
        if not tip.any() or not rest.any() or width[tip].max() <= width[rest].max() + tolerance:
            if back == 0.0:
                break
            out = X_WG.copy()
            out[:3, 3] = p - back * R[:, 2]
            return out, float(back)
    return X_WG.copy(), 0.0


def _in_G(X_WG: np.ndarray, xyz_W: np.ndarray):
    """``(X_WG, R_WG, p_WG, xyz_G)``: the pose as float64 and the points ``xyz_W [N, 3]`` in G."""
    X_WG = np.asarray(X_WG, dtype=np.float64)
    R, p = X_WG[:3, :3], X_WG[:3, 3]
    return X_WG, R, p, (np.asarray(xyz_W, dtype=np.float64).reshape(-1, 3) - p) @ R

"""Procedural mug hangers: a heavy base plate, a vertical post and one peg angled upwards.

Object frame O: origin at the centre of the base's bottom face, +z up. The post stands near the
base's -x edge; the peg leaves the post towards +x, tilted up by ``peg_angle``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.multibody.tree import SpatialInertia

from manip_system.sim.objects._base import ProceduralObject
from manip_system.sim.objects._geometry import Part, frame_from_axes, mass_element, pose
from manip_system.sim.objects._params import ParamRange, check_positive, coerce_rgba
from manip_system.sim.objects.mug import Mug

#: Relative density of the base (a heavy foot keeps the hanger from tipping).
BASE_DENSITY_SCALE = 4.0
#: Gap between the post's surface and the hanging mug's body along the peg [m].
HANG_CLEARANCE = 0.01


@dataclasses.dataclass(frozen=True)
class Hanger(ProceduralObject):
    """A one-peg mug hanger, fixed by its parameters (metres, radians, kilograms).

    Attributes:
        base_length: base size along x.
        base_width: base size along y.
        base_thickness: base height.
        post_radius: post radius.
        post_height: post height above the base's top.
        peg_radius: peg radius.
        peg_length: peg length from the post's axis to its tip.
        peg_angle: peg elevation above the horizontal.
        mass: total mass (the base is :data:`BASE_DENSITY_SCALE` × denser than post and peg).
        rgba: colour.
    """

    base_length: float = 0.165
    base_width: float = 0.145
    base_thickness: float = 0.02
    post_radius: float = 0.0115
    post_height: float = 0.29
    peg_radius: float = 0.006
    peg_length: float = 0.12
    peg_angle: float = 0.38
    mass: float = 1.9
    rgba: tuple[float, float, float, float] = (0.55, 0.4, 0.25, 1.0)

    FAMILY = "hanger"
    LINK = "hanger"
    RANGES = {
        "base_length": ParamRange(((0.15, 0.18),), ((0.13, 0.145), (0.185, 0.20))),
        "base_width": ParamRange(((0.13, 0.16),), ((0.11, 0.125), (0.165, 0.18))),
        "base_thickness": ParamRange(((0.018, 0.024),), ((0.014, 0.017), (0.025, 0.03))),
        "post_radius": ParamRange(((0.010, 0.013),), ((0.008, 0.0095), (0.0135, 0.015))),
        "post_height": ParamRange(((0.27, 0.31),), ((0.24, 0.265), (0.315, 0.34))),
        "peg_radius": ParamRange(((0.0055, 0.0065),), ((0.0048, 0.0053), (0.0067, 0.0072))),
        "peg_length": ParamRange(((0.11, 0.13),), ((0.104, 0.108), (0.132, 0.145))),
        "peg_angle": ParamRange(((0.30, 0.45),), ((0.22, 0.28), (0.47, 0.55))),
        "mass": ParamRange(((1.6, 2.2),), ((1.3, 1.55), (2.25, 2.6))),
    }

    def __post_init__(self) -> None:
        check_positive(
            self,
            (
                "base_length",
                "base_width",
                "base_thickness",
                "post_radius",
                "post_height",
                "peg_radius",
                "peg_length",
                "mass",
            ),
        )
        coerce_rgba(self)
        if not 0.0 <= self.peg_angle <= 1.2:
            raise ValueError(f"Hanger.peg_angle must be in [0, 1.2] rad, got {self.peg_angle}")
        if self.peg_radius >= self.post_radius:
            raise ValueError(
                f"Hanger.peg_radius {self.peg_radius} must be < post_radius {self.post_radius}"
            )
        if self.peg_length <= self.post_radius + 0.03:
            raise ValueError(f"Hanger.peg_length {self.peg_length} is too short for the post")
        if 2 * self.post_radius + 0.02 > min(self.base_length, self.base_width):
            raise ValueError("Hanger.base_length/base_width too small for the post")

    # -- geometry -----------------------------------------------------------------------------
    @property
    def post_xy(self) -> np.ndarray:
        """Post axis position in O's xy plane [m]."""
        return np.array([-self.base_length / 2 + self.post_radius + 0.015, 0.0])

    @property
    def peg_axis(self) -> np.ndarray:
        """Unit direction of the peg from root to tip, in O."""
        return np.array([np.cos(self.peg_angle), 0.0, np.sin(self.peg_angle)])

    @property
    def p_O_peg_root(self) -> np.ndarray:
        """Where the peg's axis meets the post's axis, in O [m]."""
        z = self.base_thickness + self.post_height - 0.015
        return np.array([self.post_xy[0], 0.0, z])

    @property
    def p_O_peg_tip(self) -> np.ndarray:
        """Centre of the peg's tip face, in O [m]."""
        return self.p_O_peg_root + self.peg_length * self.peg_axis

    def parts(self) -> list[Part]:
        """Base box, post cylinder and peg cylinder, posed in O."""
        base = Part(
            "base",
            "box",
            (self.base_length, self.base_width, self.base_thickness),
            pose((0, 0, self.base_thickness / 2)),
            self.rgba,
        )
        px = self.post_xy[0]
        post = Part(
            "post",
            "cylinder",
            (self.post_radius, self.post_height),
            pose((px, 0, self.base_thickness + self.post_height / 2)),
            self.rgba,
        )
        # The peg starts at the post's surface (no overlap with the post's volume).
        start = self.p_O_peg_root + self.post_radius * self.peg_axis
        length = self.peg_length - self.post_radius
        centre = start + length / 2 * self.peg_axis
        peg = Part(
            "peg",
            "cylinder",
            (self.peg_radius, length),
            pose(centre, (0.0, np.pi / 2 - self.peg_angle, 0.0)),
            self.rgba,
        )
        return [base, post, peg]

    def mass_elements(self) -> list[SpatialInertia]:
        """Base (denser), post and peg."""
        base, post, peg = self.parts()
        return [
            mass_element(base.shape(), base.X_OP, scale=BASE_DENSITY_SCALE),
            mass_element(post.shape(), post.X_OP),
            mass_element(peg.shape(), peg.X_OP),
        ]

    # -- semantic frames ----------------------------------------------------------------------
    @property
    def X_OP(self) -> np.ndarray:
        """Peg frame P in O, 4x4 (the brief's X_HP, with the hanger's frame called O).

        Origin on the peg's axis where it meets the post's axis; +z_P along the peg towards its tip
        (tip at ``z = peg_length``); +x_P perpendicular to the peg, pointing up; +y_P = -y_O.
        """
        up = np.array([-np.sin(self.peg_angle), 0.0, np.cos(self.peg_angle)])
        return frame_from_axes(self.p_O_peg_root, x=up, z=self.peg_axis)

    @property
    def X_HP(self) -> np.ndarray:
        """Alias of :attr:`X_OP` (H = the hanger's object frame)."""
        return self.X_OP

    def hang_distance(self, mug: Mug) -> float:
        """Distance along the peg from P's origin to the mug's hole centre when hung [m]."""
        s = self.post_radius + mug.radius + HANG_CLEARANCE
        if s + mug.hole_width / 2 + 0.005 > self.peg_length:
            raise ValueError(
                f"mug of radius {mug.radius:.3f} does not fit on a peg of length {self.peg_length:.3f}"
            )
        if 2 * self.peg_radius + 0.004 > min(mug.hole_width, 2 * (mug.handle_b - mug.handle_bar)):
            raise ValueError(
                f"peg of radius {self.peg_radius:.4f} does not pass through the mug's handle hole "
                f"({mug.hole_width * 1000:.1f} mm wide)"
            )
        return s

    def X_PO_hang(self, mug: Mug) -> np.ndarray:
        """Release pose of ``mug`` (its frame) in the peg frame P, 4x4.

        The peg runs along the hole's axis through the hole's centre, with the mug's up axis along
        x_P (tilted by ``peg_angle``) and its body clear of the post; released there, the handle
        drops onto the peg and the mug swings to hang below it.
        """
        X_PH = np.eye(4)
        X_PH[2, 3] = self.hang_distance(mug)
        return X_PH @ np.linalg.inv(mug.X_OH)

    def X_O_mug_hang(self, mug: Mug) -> np.ndarray:
        """The same release pose in the hanger frame O: ``X_OP · X_PO_hang``."""
        return self.X_OP @ self.X_PO_hang(mug)

    def frames(self) -> dict[str, np.ndarray]:
        """``peg`` (X_OP) and ``peg_tip`` (P moved to the tip)."""
        X_tip = self.X_OP.copy()
        X_tip[:3, 3] = self.p_O_peg_tip
        return {"peg": self.X_OP, "peg_tip": X_tip}

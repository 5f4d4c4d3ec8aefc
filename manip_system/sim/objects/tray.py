"""Procedural trays: a rectangular plate inside a four-sided rim.

Object frame O: origin at the centre of the plate's bottom face, +z up, the long side along x.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.multibody.tree import SpatialInertia

from manip_system.sim.objects._base import ProceduralObject
from manip_system.sim.objects._geometry import Part, mass_element, pose
from manip_system.sim.objects._params import ParamRange, check_positive, coerce_rgba


@dataclasses.dataclass(frozen=True)
class Tray(ProceduralObject):
    """A rimmed tray, fixed by its parameters (metres, kilograms).

    Attributes:
        length: outer size along x.
        width: outer size along y.
        plate_thickness: plate thickness.
        rim_height: rim height above the plate's top surface.
        rim_thickness: rim wall thickness.
        mass: total mass.
        rgba: colour.
    """

    length: float = 0.25
    width: float = 0.18
    plate_thickness: float = 0.01
    rim_height: float = 0.025
    rim_thickness: float = 0.01
    mass: float = 0.5
    rgba: tuple[float, float, float, float] = (0.35, 0.55, 0.35, 1.0)

    FAMILY = "tray"
    LINK = "tray"
    RANGES = {
        "length": ParamRange(((0.22, 0.28),), ((0.18, 0.21), (0.29, 0.32))),
        "width": ParamRange(((0.16, 0.20),), ((0.13, 0.15), (0.21, 0.24))),
        "plate_thickness": ParamRange(((0.008, 0.012),), ((0.006, 0.0075), (0.0125, 0.015))),
        "rim_height": ParamRange(((0.02, 0.03),), ((0.015, 0.019), (0.031, 0.035))),
        "rim_thickness": ParamRange(((0.008, 0.012),), ((0.006, 0.0075), (0.0125, 0.014))),
        "mass": ParamRange(((0.4, 0.6),), ((0.3, 0.38), (0.62, 0.8))),
    }

    def __post_init__(self) -> None:
        check_positive(
            self, ("length", "width", "plate_thickness", "rim_height", "rim_thickness", "mass")
        )
        coerce_rgba(self)
        if min(self.length, self.width) < 2 * self.rim_thickness + 0.05:
            raise ValueError(
                f"Tray: length {self.length} / width {self.width} leave under 5 cm inside the rim"
            )

    def parts(self) -> list[Part]:
        """Full-size plate and four rim walls standing on it, posed in O (no overlaps).

        Only the plate reaches the bottom face, so a tray on a table has one contact patch.
        """
        L, W, t, r = self.length, self.width, self.plate_thickness, self.rim_thickness
        h = self.rim_height
        z = t + h / 2
        c = self.rgba
        return [
            Part("plate", "box", (L, W, t), pose((0, 0, t / 2)), c),
            Part("rim_px", "box", (r, W, h), pose((L / 2 - r / 2, 0, z)), c),
            Part("rim_nx", "box", (r, W, h), pose((-L / 2 + r / 2, 0, z)), c),
            Part("rim_py", "box", (L - 2 * r, r, h), pose((0, W / 2 - r / 2, z)), c),
            Part("rim_ny", "box", (L - 2 * r, r, h), pose((0, -W / 2 + r / 2, z)), c),
        ]

    def mass_elements(self) -> list[SpatialInertia]:
        """One solid per part."""
        return [mass_element(p.shape(), p.X_OP) for p in self.parts()]

    @property
    def X_OS(self) -> np.ndarray:
        """Plate top-surface frame S in O: origin at the centre of the top face, axes of O."""
        X = np.eye(4)
        X[2, 3] = self.plate_thickness
        return X

    @property
    def inner_half_extents(self) -> np.ndarray:
        """Half sizes (x, y) of the free area inside the rim [m]."""
        return np.array([self.length / 2 - self.rim_thickness, self.width / 2 - self.rim_thickness])

    def contains_xy(self, p_S: np.ndarray, margin: float = 0.0) -> bool:
        """Whether the point ``p_S`` (in S, metres) lies inside the rim by at least ``margin``."""
        p = np.asarray(p_S, dtype=float)
        return bool(np.all(np.abs(p[:2]) <= self.inner_half_extents - margin))

    def frames(self) -> dict[str, np.ndarray]:
        """``surface`` (X_OS)."""
        return {"surface": self.X_OS}

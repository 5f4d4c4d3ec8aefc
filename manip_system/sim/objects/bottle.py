"""Procedural bottles: cylindrical body, ellipsoidal shoulder, cylindrical neck and cap.

Object frame O: origin at the centre of the bottom face, +z up the bottle's axis.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from pydrake.geometry import Cylinder
from pydrake.multibody.tree import SpatialInertia

from manip_system.sim.objects._base import ProceduralObject
from manip_system.sim.objects._geometry import (
    Part,
    frame_from_axes,
    half_ellipsoid_element,
    mass_element,
    pose,
)
from manip_system.sim.objects._params import ParamRange, check_positive, coerce_rgba, random_rgba

#: The neck's radius is the cap's radius less this [m].
NECK_INSET = 0.002


@dataclasses.dataclass(frozen=True)
class Bottle(ProceduralObject):
    """A capped bottle, fixed by its parameters (metres, kilograms).

    Attributes:
        body_radius: radius of the cylindrical body.
        body_height: height of the cylindrical body.
        shoulder_height: height of the ellipsoidal shoulder above the body.
        neck_height: length of the neck visible above the shoulder.
        cap_radius: cap radius (the neck is :data:`NECK_INSET` thinner).
        cap_height: cap height.
        mass: total mass (uniform density: a filled bottle).
        rgba: body colour.
        cap_rgba: cap colour.
    """

    body_radius: float = 0.033
    body_height: float = 0.115
    shoulder_height: float = 0.03
    neck_height: float = 0.018
    cap_radius: float = 0.0145
    cap_height: float = 0.018
    mass: float = 0.3
    rgba: tuple[float, float, float, float] = (0.3, 0.6, 0.85, 1.0)
    cap_rgba: tuple[float, float, float, float] = (0.9, 0.9, 0.9, 1.0)

    FAMILY = "bottle"
    LINK = "bottle"
    RANGES = {
        "body_radius": ParamRange(((0.030, 0.036),), ((0.026, 0.029), (0.037, 0.040))),
        "body_height": ParamRange(((0.10, 0.13),), ((0.085, 0.099), (0.131, 0.145))),
        "shoulder_height": ParamRange(((0.025, 0.035),), ((0.018, 0.024), (0.036, 0.042))),
        "neck_height": ParamRange(((0.015, 0.022),), ((0.011, 0.014), (0.023, 0.028))),
        "cap_radius": ParamRange(((0.0135, 0.0155),), ((0.011, 0.013), (0.016, 0.018))),
        "cap_height": ParamRange(((0.016, 0.020),), ((0.014, 0.0155), (0.0205, 0.024))),
        "mass": ParamRange(((0.25, 0.35),), ((0.20, 0.24), (0.36, 0.40))),
    }

    def __post_init__(self) -> None:
        check_positive(
            self,
            (
                "body_radius",
                "body_height",
                "shoulder_height",
                "neck_height",
                "cap_radius",
                "cap_height",
                "mass",
            ),
        )
        coerce_rgba(self)
        coerce_rgba(self, "cap_rgba")
        if self.neck_radius < 0.005:
            raise ValueError(f"Bottle.cap_radius {self.cap_radius} leaves a neck under 5 mm")
        if self.cap_radius > 0.8 * self.body_radius:
            raise ValueError(
                f"Bottle.cap_radius {self.cap_radius} must be <= 0.8 × body_radius {self.body_radius}"
            )
        if self.shoulder_height > self.body_height:
            raise ValueError("Bottle.shoulder_height must not exceed body_height")

    @classmethod
    def _sample_extra(cls, rng: np.random.Generator) -> dict[str, Any]:
        return {"rgba": random_rgba(rng), "cap_rgba": random_rgba(rng, saturation=(0.0, 0.6))}

    # -- geometry -----------------------------------------------------------------------------
    @property
    def neck_radius(self) -> float:
        """Neck radius [m]."""
        return self.cap_radius - NECK_INSET

    @property
    def z_shoulder_top(self) -> float:
        """Height of the shoulder's apex [m]."""
        return self.body_height + self.shoulder_height

    @property
    def z_neck_start(self) -> float:
        """Height where the neck leaves the shoulder's surface [m]."""
        k = np.sqrt(1.0 - (self.neck_radius / self.body_radius) ** 2)
        return self.body_height + self.shoulder_height * k

    @property
    def z_cap_bottom(self) -> float:
        """Height of the cap's lower face [m]."""
        return self.z_shoulder_top + self.neck_height

    @property
    def height(self) -> float:
        """Total height, bottom to cap top [m]."""
        return self.z_cap_bottom + self.cap_height

    def parts(self) -> list[Part]:
        """Body, shoulder (an ellipsoid whose lower half hides in the body), neck, cap."""
        rb, hb = self.body_radius, self.body_height
        neck_len = self.z_cap_bottom - self.z_neck_start
        return [
            Part("body", "cylinder", (rb, hb), pose((0, 0, hb / 2)), self.rgba),
            Part(
                "shoulder", "ellipsoid", (rb, rb, self.shoulder_height), pose((0, 0, hb)), self.rgba
            ),
            Part(
                "neck",
                "cylinder",
                (self.neck_radius, neck_len),
                pose((0, 0, self.z_neck_start + neck_len / 2)),
                self.rgba,
            ),
            Part(
                "cap",
                "cylinder",
                (self.cap_radius, self.cap_height),
                pose((0, 0, self.z_cap_bottom + self.cap_height / 2)),
                self.cap_rgba,
            ),
        ]

    def mass_elements(self) -> list[SpatialInertia]:
        """Body, upper half of the shoulder, neck above the shoulder's apex, cap."""
        body, _, _, cap = self.parts()
        neck_len = self.neck_height
        neck = mass_element(
            Cylinder(self.neck_radius, neck_len), pose((0, 0, self.z_shoulder_top + neck_len / 2))
        )
        shoulder = half_ellipsoid_element(
            self.body_radius, self.body_radius, self.shoulder_height, pose((0, 0, self.body_height))
        )
        return [
            mass_element(body.shape(), body.X_OP),
            shoulder,
            neck,
            mass_element(cap.shape(), cap.X_OP),
        ]

    # -- semantic frames ----------------------------------------------------------------------
    def cap_grasp(self, yaw: float) -> np.ndarray:
        """Top-down cap grasp X_OG at any ``yaw`` [rad] about z_O.

        G's origin is at the cap's centre; z_G = -z_O (approach from above), x_G = (cos yaw,
        sin yaw, 0) (closing across the cap).
        """
        c = self.z_cap_bottom + self.cap_height / 2
        return frame_from_axes((0, 0, c), x=(np.cos(yaw), np.sin(yaw), 0.0), z=(0, 0, -1))

    def cap_grasp_poses(self, n: int = 8) -> np.ndarray:
        """``n`` cap grasps with yaws evenly spread over [0, π) (the gripper is symmetric), ``[n, 4, 4]``."""
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        return np.stack([self.cap_grasp(y) for y in np.arange(n) * np.pi / n])

    @property
    def X_O_bottom(self) -> np.ndarray:
        """Frame at the centre of the bottom face (z up): the identity, since O is there."""
        return np.eye(4)

    def frames(self) -> dict[str, np.ndarray]:
        """``cap_grasp`` (yaw 0) and ``bottom``."""
        return {"cap_grasp": self.cap_grasp(0.0), "bottom": self.X_O_bottom}

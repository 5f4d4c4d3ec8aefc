"""Procedural mugs: a bottom disc, a thin wall of box segments standing on it, an open handle.

Object frame O: origin at the centre of the bottom face, +z up the mug's axis, the handle on +x.
The handle's centreline is half a superellipse in O's xz plane,
``x = x0 + a·c^(2/n)``, ``z = z_c + b·s^(2/n)`` with ``(c, s) = (cos θ, sin θ)``, θ ∈ [-π/2, π/2],
swept by a chain of capsules; the region between the body and the bar stays empty in collision,
so the mug can hang on a peg through it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.geometry import Box, Cylinder
from pydrake.multibody.tree import SpatialInertia

from manip_system.sim.objects._base import ProceduralObject
from manip_system.sim.objects._geometry import (
    Part,
    frame_from_axes,
    mass_element,
    pose,
    segment_pose,
)
from manip_system.sim.objects._params import ParamRange, check_positive, coerce_rgba

#: Default distance from the rim top down to the gripper frame origin for a rim grasp [m]
#: (the WSG pad then covers the wall from 5 mm to 25 mm below the rim).
RIM_GRASP_DEPTH = 0.012


@dataclasses.dataclass(frozen=True)
class Mug(ProceduralObject):
    """A mug, fixed by its parameters (metres, kilograms).

    Attributes:
        radius: outer radius of the body.
        height: overall height of the body (bottom face to rim top).
        wall: wall thickness (the bottom is 1.25 × as thick).
        handle_reach: horizontal semi-axis of the handle centreline.
        handle_span: vertical extent of the handle centreline as a fraction of ``height``.
        handle_bar: radius of the handle bar.
        handle_exponent: superellipse exponent of the handle (2 round, < 2 pointed, > 2 square).
        mass: total mass.
        rgba: colour.
        wall_segments: number of box segments forming the wall.
        handle_segments: number of capsules along the handle.
    """

    radius: float = 0.041
    height: float = 0.095
    wall: float = 0.005
    handle_reach: float = 0.036
    handle_span: float = 0.6
    handle_bar: float = 0.005
    handle_exponent: float = 2.5
    mass: float = 0.2
    rgba: tuple[float, float, float, float] = (0.85, 0.85, 0.9, 1.0)
    wall_segments: int = 24
    handle_segments: int = 10

    FAMILY = "mug"
    LINK = "mug"
    RANGES = {
        "radius": ParamRange(((0.037, 0.045),), ((0.032, 0.036), (0.046, 0.050))),
        "height": ParamRange(((0.085, 0.105),), ((0.075, 0.084), (0.106, 0.115))),
        "wall": ParamRange(((0.004, 0.006),), ((0.003, 0.0038), (0.0062, 0.007))),
        "handle_reach": ParamRange(((0.033, 0.040),), ((0.029, 0.032), (0.041, 0.045))),
        "handle_span": ParamRange(((0.55, 0.65),), ((0.45, 0.54), (0.66, 0.72))),
        "handle_bar": ParamRange(((0.0045, 0.0055),), ((0.0038, 0.0044), (0.0056, 0.0065))),
        "handle_exponent": ParamRange(((2.0, 3.0),), ((1.6, 1.9), (3.1, 4.0))),
        "mass": ParamRange(((0.15, 0.25),), ((0.10, 0.14), (0.26, 0.30))),
    }

    def __post_init__(self) -> None:
        check_positive(
            self,
            ("radius", "height", "wall", "handle_reach", "handle_span", "handle_bar", "mass"),
        )
        coerce_rgba(self)
        if not 1.2 <= self.handle_exponent <= 6.0:
            raise ValueError(f"Mug.handle_exponent must be in [1.2, 6], got {self.handle_exponent}")
        if self.wall_segments < 8 or self.handle_segments < 4:
            raise ValueError(
                "Mug.wall_segments must be >= 8 and Mug.handle_segments >= 4, got "
                f"{self.wall_segments}, {self.handle_segments}"
            )
        if self.wall >= self.radius / 3:
            raise ValueError(f"Mug.wall {self.wall} must be < radius/3 = {self.radius / 3:.4f}")
        if self.handle_b + self.handle_bar > (self.height - self.bottom) / 2:
            raise ValueError(
                f"Mug.handle_span {self.handle_span}: the handle does not fit the body height "
                f"{self.height}"
            )
        if self.hole_width < 0.014:
            raise ValueError(
                f"Mug.handle_reach {self.handle_reach}: the handle hole would be "
                f"{self.hole_width * 1000:.1f} mm wide (< 14 mm)"
            )
        if self.handle_b - self.handle_bar < 0.008:
            raise ValueError(f"Mug.handle_span {self.handle_span}: handle hole too low (< 16 mm)")

    # -- derived dimensions -------------------------------------------------------------------
    @property
    def bottom(self) -> float:
        """Bottom thickness [m]."""
        return 1.25 * self.wall

    @property
    def handle_b(self) -> float:
        """Vertical semi-axis of the handle centreline [m]."""
        return self.handle_span * self.height / 2

    @property
    def handle_z(self) -> float:
        """Height of the handle centre [m]."""
        return (self.bottom + self.height) / 2

    @property
    def handle_x0(self) -> float:
        """x of the handle's ends (embedded in the wall, not poking into the cup) [m]."""
        return self.radius - self.wall + self.handle_bar + 0.0005

    @property
    def hole_width(self) -> float:
        """Clear horizontal width of the handle hole at its centre height [m]."""
        return self.handle_x0 + self.handle_reach - self.handle_bar - self.radius

    def handle_centreline(self) -> np.ndarray:
        """Handle centreline points in O, ``[handle_segments + 1, 3]``."""
        th = np.linspace(-np.pi / 2, np.pi / 2, self.handle_segments + 1)
        e = 2.0 / self.handle_exponent
        c, s = np.cos(th), np.sin(th)
        x = self.handle_x0 + self.handle_reach * np.abs(c) ** e
        z = self.handle_z + self.handle_b * np.sign(s) * np.abs(s) ** e
        return np.stack([x, np.zeros_like(x), z], axis=1)

    # -- geometry -----------------------------------------------------------------------------
    def parts(self) -> list[Part]:
        """Bottom disc, wall segments standing on it and handle capsules, posed in O.

        Only the disc reaches the bottom face, so a mug resting on a table has one contact patch.
        """
        n = self.wall_segments
        r_mid = self.radius - self.wall / 2
        # Tangential width so that neighbouring boxes meet at the wall's mid-surface.
        width = 2 * r_mid * np.tan(np.pi / n)
        h = self.height - self.bottom
        disc = pose((0, 0, self.bottom / 2))
        parts = [Part("bottom", "cylinder", (self.radius, self.bottom), disc, self.rgba)]
        for k in range(n):
            phi = 2 * np.pi * k / n
            c = (r_mid * np.cos(phi), r_mid * np.sin(phi), self.bottom + h / 2)
            parts.append(
                Part(f"wall_{k}", "box", (self.wall, width, h), pose(c, (0, 0, phi)), self.rgba)
            )
        pts = self.handle_centreline()
        for k in range(len(pts) - 1):
            X, length = segment_pose(pts[k], pts[k + 1])
            parts.append(Part(f"handle_{k}", "capsule", (self.handle_bar, length), X, self.rgba))
        return parts

    def mass_elements(self) -> list[SpatialInertia]:
        """Wall boxes, bottom disc and handle cylinders (capsule overlaps left out)."""
        out = []
        for p in self.parts():
            if p.kind == "capsule":
                out.append(mass_element(Cylinder(p.dims[0], p.dims[1]), p.X_OP))
            elif p.kind == "box":
                out.append(mass_element(Box(*p.dims), p.X_OP))
            else:
                out.append(mass_element(p.shape(), p.X_OP))
        return out

    # -- semantic frames ----------------------------------------------------------------------
    @property
    def X_OH(self) -> np.ndarray:
        """Handle-hole frame H in O, 4x4.

        Origin at the centre of the hole (midway between the body's outer surface and the bar's
        inner edge, at the handle's centre height); +z_H is the hole axis (= +y_O, the direction a
        peg passes through), +x_H = +z_O (mug up), +y_H = +x_O (outward, from body to handle).
        """
        x_h = self.radius + self.hole_width / 2
        return frame_from_axes((x_h, 0.0, self.handle_z), x=(0, 0, 1), z=(0, 1, 0))

    def handle_clearance_angle(self) -> float:
        """Half-angle about +x_O around the handle in which rim grasps are not offered [rad]."""
        return float(np.arcsin(min(1.0, (0.012 + self.handle_bar + 0.01) / self.radius)))

    def rim_grasp(self, phi: float, depth: float = RIM_GRASP_DEPTH) -> np.ndarray:
        """Rim grasp X_OG at azimuth ``phi`` (0 is the handle side), top-down, squeezing the wall.

        G's origin lies in the wall's mid-surface ``depth`` below the rim top; z_G = -z_O (approach
        from above), x_G = the outward radial direction (closing across the wall).

        Args:
            phi: azimuth about z_O [rad].
            depth: distance of G below the rim top [m], in (0, height/2).

        Returns:
            X_OG, 4x4.
        """
        if not 0.0 < depth < self.height / 2:
            raise ValueError(f"rim_grasp depth must be in (0, {self.height / 2}), got {depth}")
        r_mid = self.radius - self.wall / 2
        radial = np.array([np.cos(phi), np.sin(phi), 0.0])
        return frame_from_axes(
            (r_mid * radial[0], r_mid * radial[1], self.height - depth), x=radial, z=(0, 0, -1)
        )

    def rim_grasp_poses(self, n: int = 16, depth: float = RIM_GRASP_DEPTH) -> np.ndarray:
        """``n`` rim grasps X_OG evenly spread over the azimuths away from the handle, ``[n, 4, 4]``."""
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        a = self.handle_clearance_angle()
        phis = np.linspace(a, 2 * np.pi - a, n + 2)[1:-1] if n > 1 else np.array([np.pi])
        return np.stack([self.rim_grasp(p, depth) for p in phis])

    @property
    def rim_grasp_opening(self) -> float:
        """Suggested finger separation before closing on the rim [m] (wall + 2 × 15 mm)."""
        return self.wall + 0.03

    def frames(self) -> dict[str, np.ndarray]:
        """``handle`` (X_OH) and ``rim_grasp`` (the grasp opposite the handle)."""
        return {"handle": self.X_OH, "rim_grasp": self.rim_grasp(np.pi)}

"""Clutter distractors: boxes, cans and spheres in random colours.

Object frame O: origin at the centre of the face (or point) the item rests on, +z up.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from pydrake.multibody.tree import SpatialInertia

from manip_system.sim.objects._base import ProceduralObject
from manip_system.sim.objects._geometry import Part, mass_element, pose
from manip_system.sim.objects._params import (
    ParamRange,
    as_rng,
    check_split,
    coerce_rgba,
    random_rgba,
)

KINDS = ("box", "can", "sphere")

#: Per kind, the ranges of each dimension (box: 3 sides; can: radius, height; sphere: radius).
DIM_RANGES: dict[str, tuple[ParamRange, ...]] = {
    "box": (ParamRange(((0.035, 0.06),), ((0.025, 0.033), (0.062, 0.075))),) * 3,
    "can": (
        ParamRange(((0.022, 0.035),), ((0.016, 0.020), (0.037, 0.042))),
        ParamRange(((0.05, 0.10),), ((0.04, 0.048), (0.102, 0.12))),
    ),
    "sphere": (ParamRange(((0.022, 0.035),), ((0.016, 0.020), (0.037, 0.045))),),
}
#: Density range [kg/m³]; the mass follows from the volume.
DENSITY_RANGE = ParamRange(((250.0, 500.0),), ((150.0, 240.0), (510.0, 700.0)))


@dataclasses.dataclass(frozen=True)
class ClutterItem(ProceduralObject):
    """A distractor, fixed by its parameters.

    Attributes:
        kind: ``"box"``, ``"can"`` or ``"sphere"``.
        dims: box (x, y, z) sizes; can (radius, height); sphere (radius,); metres.
        mass: kilograms.
        rgba: colour.
    """

    kind: str = "box"
    dims: tuple[float, ...] = (0.05, 0.04, 0.06)
    mass: float = 0.05
    rgba: tuple[float, float, float, float] = (0.8, 0.3, 0.3, 1.0)

    FAMILY = "clutter"
    LINK = "clutter"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"ClutterItem.kind must be one of {KINDS}, got {self.kind!r}")
        n = len(DIM_RANGES[self.kind])
        object.__setattr__(self, "dims", tuple(float(d) for d in self.dims))
        if len(self.dims) != n or not all(np.isfinite(d) and d > 0 for d in self.dims):
            raise ValueError(
                f"ClutterItem.dims for a {self.kind} must be {n} numbers > 0, got {self.dims}"
            )
        if not (np.isfinite(self.mass) and self.mass > 0):
            raise ValueError(f"ClutterItem.mass must be > 0, got {self.mass}")
        coerce_rgba(self)

    @classmethod
    def sample(
        cls, rng: np.random.Generator | int, split: str = "seen", kind: str | None = None
    ) -> ClutterItem:
        """Draw a distractor (``kind`` None draws the kind too)."""
        gen = as_rng(rng)
        check_split(split)
        k = str(gen.choice(KINDS)) if kind is None else kind
        if k not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {k!r}")
        dims = tuple(r.sample(gen, split) for r in DIM_RANGES[k])
        density = DENSITY_RANGE.sample(gen, split)
        item = cls(kind=k, dims=dims, mass=1.0, rgba=random_rgba(gen))
        return dataclasses.replace(item, mass=density * item._volume())

    def in_split(self, split: str) -> bool:
        """Whether dims and density lie in ``split``'s intervals."""
        check_split(split)
        ok = all(
            r.contains(d, split) for r, d in zip(DIM_RANGES[self.kind], self.dims, strict=True)
        )
        return ok and DENSITY_RANGE.contains(self.mass / self._volume(), split)

    def params(self) -> dict[str, Any]:
        """Parameters as a JSON-ready dict."""
        return {
            "family": self.FAMILY,
            "kind": self.kind,
            "dims": list(self.dims),
            "mass": self.mass,
            "rgba": list(self.rgba),
        }

    def _volume(self) -> float:
        return self.parts()[0].volume()

    @property
    def footprint_radius(self) -> float:
        """Radius [m] of the circle about O's origin that holds the item seen from above."""
        if self.kind == "box":
            return 0.5 * float(np.hypot(self.dims[0], self.dims[1]))
        return float(self.dims[0])  # can and sphere: the radius

    def parts(self) -> list[Part]:
        """The single primitive, resting on O's xy plane."""
        d = self.dims
        if self.kind == "box":
            return [Part("box", "box", d, pose((0, 0, d[2] / 2)), self.rgba)]
        if self.kind == "can":
            return [Part("can", "cylinder", d, pose((0, 0, d[1] / 2)), self.rgba)]
        return [Part("sphere", "sphere", d, pose((0, 0, d[0])), self.rgba)]

    def mass_elements(self) -> list[SpatialInertia]:
        """The single solid."""
        (p,) = self.parts()
        return [mass_element(p.shape(), p.X_OP)]

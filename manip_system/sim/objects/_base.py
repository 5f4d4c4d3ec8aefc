"""Common behaviour of the procedural object families: sampling, mass properties, SDF, plant."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, SpatialInertia

from manip_system.sim.objects._geometry import ContactSpec, Part, object_sdf, total_inertia
from manip_system.sim.objects._params import (
    ParamRange,
    as_rng,
    check_split,
    in_split,
    random_rgba,
    sample_fields,
)

T = TypeVar("T", bound="ProceduralObject")


class ProceduralObject:
    """Mixin for frozen-dataclass object families (one rigid link whose frame is the object frame O).

    Subclasses set ``FAMILY``, ``LINK`` and ``RANGES`` and implement :meth:`parts`,
    :meth:`mass_elements` and :meth:`frames`. Every instance is fixed by its parameters; the
    classmethod :meth:`sample` draws them from a seed and a split.
    """

    FAMILY: ClassVar[str] = ""
    LINK: ClassVar[str] = "body"
    RANGES: ClassVar[Mapping[str, ParamRange]] = {}

    # -- to implement -------------------------------------------------------------------------
    def parts(self) -> list[Part]:  # pragma: no cover - abstract
        """Visual and collision primitives, posed in O."""
        raise NotImplementedError

    def mass_elements(self) -> list[SpatialInertia]:  # pragma: no cover - abstract
        """Unit-density solids (about O, in O) whose union is the object's volume (no overlaps)."""
        raise NotImplementedError

    def frames(self) -> dict[str, np.ndarray]:
        """Named semantic frames (4x4 poses in O) written into the SDF as ``<frame>`` elements."""
        return {}

    # -- shared -------------------------------------------------------------------------------
    @classmethod
    def sample(cls: type[T], rng: np.random.Generator | int, split: str = "seen") -> T:
        """Draw an instance.

        Args:
            rng: a Generator or an integer seed (the same seed gives the same object).
            split: ``"seen"`` or ``"unseen"``; their parameter ranges are disjoint.

        Returns:
            The instance.
        """
        gen = as_rng(rng)
        values: dict[str, Any] = sample_fields(cls.RANGES, gen, check_split(split))
        values.update(cls._sample_extra(gen))
        return cls(**values)

    @classmethod
    def _sample_extra(cls, rng: np.random.Generator) -> dict[str, Any]:
        return {"rgba": random_rgba(rng)}

    def in_split(self, split: str) -> bool:
        """Whether every ranged parameter lies in ``split``'s intervals."""
        return in_split(self, self.RANGES, check_split(split))

    def params(self) -> dict[str, Any]:
        """The parameters as a JSON-ready dict (plus ``family``)."""
        d = dataclasses.asdict(self)  # type: ignore[call-overload]
        return {
            "family": self.FAMILY,
            **{k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()},
        }

    def spatial_inertia(self) -> SpatialInertia:
        """Mass properties M_OOo_O (uniform density over the volume, total mass ``self.mass``)."""
        return total_inertia(self.mass_elements(), float(self.mass))  # type: ignore[attr-defined]

    def sdf(self, model_name: str | None = None, *, contact: ContactSpec | None = None) -> str:
        """SDF text of this instance.

        Args:
            model_name: SDF model name; None uses the family name.
            contact: proximity properties; None is :class:`ContactSpec`'s default.
        """
        return object_sdf(
            model_name or self.FAMILY,
            self.LINK,
            self.parts(),
            self.spatial_inertia(),
            contact or ContactSpec(),
            self.frames(),
        )

    def write_sdf(
        self, path: str | Path, model_name: str | None = None, *, contact: ContactSpec | None = None
    ) -> Path:
        """Write :meth:`sdf` to ``path`` (folders created) and return the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.sdf(model_name, contact=contact))
        return path

    def add_to_plant(
        self,
        plant: MultibodyPlant,
        model_name: str | None = None,
        *,
        parser: Parser | None = None,
        contact: ContactSpec | None = None,
    ) -> ModelInstanceIndex:
        """Parse this object into ``plant`` as a free body (model instance ``model_name``).

        Returns:
            The new model instance; its body is named :attr:`LINK`.
        """
        parser = parser or Parser(plant)
        (instance,) = parser.AddModelsFromString(self.sdf(model_name, contact=contact), "sdf")
        return instance

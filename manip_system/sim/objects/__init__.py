"""Procedural task objects (mugs, hangers, bottles, trays, clutter) and user model files.

Each family is a frozen dataclass fixed by its parameters; ``Family.sample(seed_or_rng, split)``
draws one from the ``"seen"`` or ``"unseen"`` ranges (disjoint). Every instance writes an SDF
(``sdf()``, ``write_sdf()``, ``add_to_plant()``) and exposes its semantic frames in its object
frame O as 4x4 poses.
"""

from __future__ import annotations

import numpy as np

from manip_system.sim.objects._base import ProceduralObject
from manip_system.sim.objects._geometry import ContactSpec, Part
from manip_system.sim.objects._params import SPLITS, ParamRange
from manip_system.sim.objects.bottle import Bottle
from manip_system.sim.objects.clutter import ClutterItem
from manip_system.sim.objects.hanger import Hanger
from manip_system.sim.objects.model_file import ModelFileObject, resolve_model_path
from manip_system.sim.objects.mug import RIM_GRASP_DEPTH, Mug
from manip_system.sim.objects.tray import Tray

#: Family name -> class.
FAMILIES: dict[str, type[ProceduralObject]] = {
    "mug": Mug,
    "hanger": Hanger,
    "bottle": Bottle,
    "tray": Tray,
    "clutter": ClutterItem,
}


def sample_object(
    family: str, rng: np.random.Generator | int, split: str = "seen"
) -> ProceduralObject:
    """Draw an instance of ``family`` (a key of :data:`FAMILIES`) from a seed and a split."""
    if family not in FAMILIES:
        raise ValueError(f"unknown object family {family!r}; expected one of {sorted(FAMILIES)}")
    return FAMILIES[family].sample(rng, split)


__all__ = [
    "FAMILIES",
    "RIM_GRASP_DEPTH",
    "SPLITS",
    "Bottle",
    "ClutterItem",
    "ContactSpec",
    "Hanger",
    "ModelFileObject",
    "Mug",
    "ParamRange",
    "Part",
    "ProceduralObject",
    "Tray",
    "resolve_model_path",
    "sample_object",
]

"""Seen/unseen parameter ranges and seeded sampling shared by the object families."""

from __future__ import annotations

import colorsys
import dataclasses
from collections.abc import Mapping

import numpy as np

SPLITS = ("seen", "unseen")
Interval = tuple[float, float]


def as_rng(rng: np.random.Generator | int) -> np.random.Generator:
    """Return ``rng`` itself or a new Generator seeded with the integer ``rng``."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise ValueError(f"rng must be a numpy Generator or an int seed, got {type(rng).__name__}")


def check_split(split: str) -> str:
    """Return ``split`` if it is ``"seen"`` or ``"unseen"``, else raise ValueError."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    return split


@dataclasses.dataclass(frozen=True)
class ParamRange:
    """Closed intervals a parameter is drawn from, per split; the two splits never overlap.

    Attributes:
        seen: intervals of the "seen" (training) split.
        unseen: intervals of the "unseen" (evaluation) split, disjoint from ``seen``.
    """

    seen: tuple[Interval, ...]
    unseen: tuple[Interval, ...]

    def __post_init__(self) -> None:
        for split in SPLITS:
            ivs = getattr(self, split)
            if not ivs or any(not (lo < hi) for lo, hi in ivs):
                raise ValueError(f"ParamRange.{split} needs intervals with lo < hi, got {ivs}")
        for lo, hi in self.seen:
            for ulo, uhi in self.unseen:
                if lo <= uhi and ulo <= hi:
                    raise ValueError(f"ParamRange: seen {(lo, hi)} overlaps unseen {(ulo, uhi)}")

    def intervals(self, split: str) -> tuple[Interval, ...]:
        """The intervals of ``split``."""
        return getattr(self, check_split(split))

    def sample(self, rng: np.random.Generator, split: str) -> float:
        """Draw uniformly over the union of the split's intervals."""
        ivs = self.intervals(split)
        widths = np.array([hi - lo for lo, hi in ivs])
        k = int(rng.choice(len(ivs), p=widths / widths.sum())) if len(ivs) > 1 else 0
        lo, hi = ivs[k]
        return float(rng.uniform(lo, hi))

    def contains(self, value: float, split: str) -> bool:
        """Whether ``value`` lies in one of the split's intervals."""
        return any(lo <= value <= hi for lo, hi in self.intervals(split))


def sample_fields(
    ranges: Mapping[str, ParamRange], rng: np.random.Generator, split: str
) -> dict[str, float]:
    """Draw every field of ``ranges`` in order (so a seed fixes all of them)."""
    check_split(split)
    return {name: r.sample(rng, split) for name, r in ranges.items()}


def in_split(obj: object, ranges: Mapping[str, ParamRange], split: str) -> bool:
    """Whether every ranged field of the dataclass ``obj`` lies in ``split``'s intervals."""
    return all(r.contains(getattr(obj, name), split) for name, r in ranges.items())


def random_rgba(
    rng: np.random.Generator, *, saturation: tuple[float, float] = (0.45, 0.9)
) -> tuple[float, float, float, float]:
    """A random opaque colour (uniform hue, given saturation range, value in [0.55, 0.95])."""
    h = rng.uniform(0.0, 1.0)
    s = rng.uniform(*saturation)
    v = rng.uniform(0.55, 0.95)
    r, g, b = colorsys.hsv_to_rgb(h, s, v)
    return (round(r, 4), round(g, 4), round(b, 4), 1.0)


def coerce_rgba(obj: object, field: str = "rgba") -> None:
    """Store ``obj.field`` as a tuple of 4 floats in [0, 1] (YAML gives lists), else ValueError."""
    where = f"{type(obj).__name__}.{field}"
    value = getattr(obj, field)
    try:
        rgba = tuple(float(c) for c in value)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where} must be 4 numbers in [0, 1], got {value!r}") from e
    if len(rgba) != 4 or not all(0.0 <= c <= 1.0 for c in rgba):
        raise ValueError(f"{where} must be 4 numbers in [0, 1], got {value!r}")
    object.__setattr__(obj, field, rgba)


def check_positive(obj: object, names: tuple[str, ...]) -> None:
    """Raise ValueError naming the first field of ``obj`` in ``names`` that is not finite and > 0."""
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
            raise ValueError(f"{type(obj).__name__}.{name} must be a finite number > 0, got {v!r}")
